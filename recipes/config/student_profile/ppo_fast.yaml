# @package ppo
# The PPO student of profile=fast (its reasons are in profile/fast.yaml).
lr: 3e-4
anneal_lr: false
adam_eps: 1e-8
