# @package _global_
# AIRL baseline (Fu et al. 2018): f(s,a,s') = g(s,a) + γ h(s') − h(s) (γ = ppo.gamma),
# D = exp f / (exp f + π(a|s)), BCE on the logit f − log π; reward log D − log(1 − D) = f − log π
# (reward.type=airl_f: f alone, airl_g: g alone); same envs, PPO and budget, no regularizer.
defaults:
  - override /discriminator: airl
algorithm: airl
# AIRL's loss reads log pi of the policy that collected the batch: the teacher must learn before
# PPO changes the policy, whatever the profile's order
update_order: authors
reward:
  type: airl
fm:
  coeff: 0.0
