# @package _global_
# Paper scale: the authors' code's frames, 32 envs and rollout length per task
# (task.paper_scale). Combine with profile=reference_code (or paper),
# a device and a collector backend, e.g. on a Ray cluster (docs/scaling.md):
#   RAY_ADDRESS=auto python recipes/fmirl_ppo.py task=hopper scale=paper profile=reference_code \
#       device=auto collector.backend=ray collector.num_workers=8 env.num_envs=4
env:
  num_envs: ${task.paper_scale.num_envs}
collector:
  total_frames: ${task.paper_scale.total_frames}
  frames_per_batch: ${task.paper_scale.frames_per_batch}
eval:
  interval_frames: 500000
checkpoint:
  interval_batches: 20
