# @package _global_
# WAIL baseline (Xiao et al. 2019): MLP critic f(s,a) trained as a WGAN-GP critic,
# E_agent[f] − E_expert[f] + λ·GP (λ = 10); reward f(s,a), scale-normalized by the running
# std of the discounted return; same envs, PPO and budget, no regularizer.
algorithm: wail
discriminator:
  kind: wail
  gp_coeff: 10.0
  adam_betas: [0.5, 0.9]     # the WGAN-GP Adam setting (Gulrajani et al.)
  fm_bc_coeff: 0.0
  fm_agent_coeff: 0.0
  pretrain_steps: 0
reward:
  type: wail
  normalize: true
fm:
  coeff: 0.0
