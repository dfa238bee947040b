# FM-IRL with an off-policy SAC student (recipes/fmirl_sac.py). Everything of the PPO recipe's
# config (task/profile/method groups; discriminator, reward, fm, env, eval, logger sections)
# applies unchanged, except that `ppo.*` is unused and the collector collects smaller batches.
defaults:
  - fmirl_ppo
  - _self_

collector:
  frames_per_batch: 1000     # frames per iteration; sac.utd × this many SAC steps follow
env:
  num_envs: 1
fm:
  pool_size: 16384           # pairs per iteration's pool (0: batch_size x 16); the PPO recipe's
                             # `epoch` (its fast profile) counts PPO minibatches, so SAC sets a number

sac:
  lr: 3e-4
  gamma: 0.99
  tau: 0.005
  batch_size: 256
  buffer_size: 1000000
  utd: 1.0                   # gradient steps per collected frame
  init_random_frames: 5000   # uniform random actions first (fresh runs only)
  alpha_init: 1.0
  hidden_sizes: [256, 256]

checkpoint:
  interval_batches: 10

logger:
  exp_name: ${algorithm}_sac_${task.name}_s${seed}

hydra:
  run:
    dir: runs/${algorithm}_sac/${task.name}/${now:%Y%m%d_%H%M%S}_seed${seed}
