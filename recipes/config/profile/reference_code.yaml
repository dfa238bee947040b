# @package _global_
# The authors' public code (configs/*/fmirl.yaml and defaults), see fmirl-reference.md §2.
discriminator:
  hidden_dim: 1024
  lr: ${task.reference_code.disc_lr}
  num_samples: 1
  time_sampling: antithetic
  noise_scale: 1.0
  temperature: 1.0
  fm_bc_coeff: 1.0
reward:
  type: ${task.reference_code.reward_type}
  num_samples: 1
  normalize: true
fm:
  coeff: 0.5                 # coef 1 × 0.5 · MSE
  steps: 40
  reduction: mean
  num_generated: ${task.reference_code.num_generated}
ppo:
  lr: 1e-4
  anneal_lr: true
  adam_eps: 1e-12
  hidden_sizes: [256, 256]
