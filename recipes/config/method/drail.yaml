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
  type: ${task.reference_code.reward_type}   # as FM-IRL: airl, airl_positive on Hopper/Walker2d
                                            # (DRAIL's own walker configs: reward-type airl-positive)
fm:
  coeff: 0.0
