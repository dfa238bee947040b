# FM-IRL with an off-policy SAC student (recipes/fmirl_sac.py). Everything of the PPO recipe's
# config (task/profile/method groups; discriminator, reward, fm, env, eval, logger sections)
# applies unchanged, except that the student is SAC (`sac.*`, student/sac.yaml; there is no
# `ppo.*`), the collector collects smaller batches and the reward of a replay sample is one draw
# (S = 1, see below).
defaults:
  - fmirl_ppo
  - override student: sac    # the sac section instead of ppo
  - _self_

collector:
  frames_per_batch: 1000     # frames per iteration; sac.utd × this many SAC steps follow
env:
  num_envs: 1
reward:
  num_samples: 1             # S of the reward: a replay transition is relabelled afresh each time it is
                             # drawn (~batch_size x utd draws over a run), so its reward is averaged over
                             # draws anyway; S = 1 is unbiased for the airl rewards (linear in the logit),
                             # and S = 10 costs a large share of a SAC step (docs/results.md, "Off-policy student")
fm:
  pool_size: 16384           # pairs per iteration's pool (0: batch_size x 16); the PPO recipe's
                             # `epoch` (its fast profile) counts PPO minibatches, so SAC sets a number

checkpoint:
  interval_batches: 10

logger:
  exp_name: ${algorithm}_sac_${task.name}_s${seed}

hydra:
  run:
    dir: runs/${algorithm}_sac/${task.name}/${now:%Y%m%d_%H%M%S}_seed${seed}
  sweep:
    dir: runs/multirun/${algorithm}_sac/${task.name}/${now:%Y%m%d_%H%M%S}
