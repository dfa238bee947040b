# The FM teacher of profile=reference_code (the authors' public code; see profile/reference_code.yaml).
# Selected by the recipe's defaults list when discriminator=fm (method=fmirl or survival).
hidden_dim: 1024
num_samples: 1
time_sampling: antithetic
noise_scale: 1.0
temperature: 1.0
dim_reduction: mean
common_random_numbers: false
fm_bc_coeff: 1.0
pretrain_steps: 0
