# @package _global_
# WAIL baseline (Xiao et al. 2019): MLP critic f(s,a) trained as a WGAN-GP critic,
# E_agent[f] − E_expert[f] + λ·GP (λ = 10); reward f(s,a), scale-normalized by the running
# std of the discounted return; same envs, PPO and budget, no regularizer.
defaults:
  - override /discriminator: wail
algorithm: wail
reward:
  type: wail
  normalize: true
fm:
  coeff: 0.0
