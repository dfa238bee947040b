# @package ppo
# The PPO student of profile=reference_code (its reasons are in profile/reference_code.yaml).
lr: 1e-4
anneal_lr: true
adam_eps: 1e-12
hidden_sizes: [256, 256]
