# The FM teacher of profile=fast (its reasons are in profile/fast.yaml).
# Selected by the recipe's defaults list when discriminator=fm (method=fmirl or survival).
hidden_dim: 128
num_samples: 1
time_sampling: antithetic
noise_scale: 0.5
temperature: 1.0
dim_reduction: mean
common_random_numbers: true
fm_bc_coeff: 1.0
pretrain_steps: 1000
