# @package _global_
# DRAIL baseline (Lai et al. 2024): class-conditional DDPM discriminator,
# D = σ(L(c=0) − L(c=1)), reward log D − log(1 − D) (Eq. 49); no regularizer.
# Its diffusion settings are its own, whatever the FM profile says: DDPM's unit-variance noise
# ε ~ N(0, I), the denoising MSE averaged over the input dimensions, no temperature. The
# reward's post-processing (type, offset, logit normalization) is the profile's, as for every
# adversarial method.
defaults:
  - override /discriminator: drail
algorithm: drail
reward:
  type: ${task.reference_code.reward_type}   # as FM-IRL: airl, airl_positive on Hopper/Walker2d
                                            # (DRAIL's own walker configs: reward-type airl-positive)
fm:
  coeff: 0.0
