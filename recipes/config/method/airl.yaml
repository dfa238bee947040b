# @package _global_
# AIRL baseline (Fu et al. 2018): f(s,a,s') = g(s,a) + γ h(s') − h(s) (γ = ppo.gamma),
# D = exp f / (exp f + π(a|s)), BCE on the logit f − log π; reward log D − log(1 − D) = f − log π
# (reward.type=airl_f: f alone, airl_g: g alone); same envs, PPO and budget, no regularizer.
algorithm: airl
# AIRL's loss reads log pi of the policy that collected the batch: the teacher must learn before
# PPO changes the policy, whatever the profile's order
update_order: authors
discriminator:
  kind: airl
  fm_bc_coeff: 0.0
  fm_agent_coeff: 0.0
  pretrain_steps: 0
reward:
  type: airl
fm:
  coeff: 0.0
