# @package _global_
# GAIL baseline (Ho & Ermon 2016): MLP discriminator, BCE on logits, reward -log(1 - D);
# same envs, PPO student and budget as FM-IRL, no regularizer.
algorithm: gail
discriminator:
  kind: gail
  fm_bc_coeff: 0.0
  fm_agent_coeff: 0.0
  pretrain_steps: 0
reward:
  type: gail
fm:
  coeff: 0.0
