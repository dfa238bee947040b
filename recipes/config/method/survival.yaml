# @package _global_
# Control for tasks that end when the robot falls: the same recipe, PPO and budget, with a constant
# reward equal to reward.offset and no discriminator training (a pure survival bonus). An
# adversarial method that does not beat it on Hopper/Walker2d learns nothing from its
# discriminator beyond "don't fall".
defaults:
  - override /discriminator: fm
algorithm: survival
discriminator:
  updates_per_batch: 0
  pretrain_steps: 0
  fm_bc_coeff: 0.0
  fm_agent_coeff: 0.0
reward:
  type: constant
fm:
  coeff: 0.0
