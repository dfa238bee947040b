# @package sac
# The SAC student of recipes/fmirl_sac.py (the recipe selects it).
lr: 3e-4
gamma: 0.99
tau: 0.005
batch_size: 256
buffer_size: 1000000
utd: 1.0                   # gradient steps per collected frame
init_random_frames: 5000   # uniform random actions first (fresh runs only)
alpha_init: 1.0
hidden_sizes: [256, 256]
