# @package ppo
# The PPO student of profile=paper (its reasons are in profile/paper.yaml).
lr: 1e-4
anneal_lr: false
adam_eps: 1e-8
