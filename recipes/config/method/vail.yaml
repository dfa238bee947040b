# @package _global_
# VAIL baseline (Peng et al. 2019): GAIL with a variational bottleneck z ~ q(z|s,a) in the
# discriminator, BCE + β (KL − I_c) with the adaptive β; reward −log(1 − D) at z = μ;
# same envs, PPO and budget, no regularizer.
defaults:
  - override /discriminator: vail
algorithm: vail
reward:
  type: gail
fm:
  coeff: 0.0
