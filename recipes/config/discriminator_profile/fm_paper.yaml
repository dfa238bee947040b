# The FM teacher of profile=paper (the paper's Table 2; the pre-training and expert FM term
# are this library's additions, see profile/paper.yaml).
# Selected by the recipe's defaults list when discriminator=fm (method=fmirl or survival).
hidden_dim: 128
num_samples: 1
time_sampling: stratified
noise_scale: 0.5
temperature: 0.1
dim_reduction: sum
common_random_numbers: true
fm_bc_coeff: 10.0
pretrain_steps: 1000
