# @package _global_
# DRAIL baseline (Lai et al. 2024): class-conditional DDPM discriminator,
# D = σ(L(c=0) − L(c=1)), reward log D − log(1 − D) (Eq. 49); no regularizer.
algorithm: drail
discriminator:
  kind: drail
  fm_bc_coeff: 0.0
  fm_agent_coeff: 0.0
  pretrain_steps: 0
reward:
  type: airl
fm:
  coeff: 0.0
