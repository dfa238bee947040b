# @package _global_
# The paper's Table 2.
discriminator:
  hidden_dim: 128
  lr: 1e-4
  num_samples: 1
  time_sampling: stratified
  noise_scale: 0.5
  temperature: 0.1
  fm_bc_coeff: 0.0
reward:
  type: airl
  num_samples: 100
  normalize: false
fm:
  coeff: 2.0
  steps: 100
  reduction: sum
  num_generated: 1024
ppo:
  lr: 1e-4
  anneal_lr: false
  adam_eps: 1e-8
