# @package ppo
# The PPO student of recipes/fmirl_ppo.py (the recipe selects it; the profile's values for it:
# student_profile/ppo_<profile>.yaml).
lr: 1e-4
anneal_lr: false
adam_eps: 1e-8
epochs: 10
num_minibatches: 32
gamma: 0.99
lmbda: 0.95
clip_epsilon: 0.2
entropy_coeff: 1e-3
critic_coeff: 0.5
max_grad_norm: 0.5
hidden_sizes: [256, 256]
log_std_init: 0.0
minibatch_sampler: slice   # slice: a random permutation of the batch cut into num_minibatches
                           # slices per epoch | replay_buffer: torchrl ReplayBuffer with
                           # SamplerWithoutReplacement (the same draws, slower per minibatch)
