# @package _global_
# GAIL baseline (Ho & Ermon 2016): MLP discriminator, BCE on logits, reward -log(1 - D);
# same envs, PPO student and budget as FM-IRL, no regularizer.
defaults:
  - override /discriminator: gail
algorithm: gail
reward:
  type: gail
fm:
  coeff: 0.0
