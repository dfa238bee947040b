name: walker2d
metric: return
num_envs: 8
frames_per_batch: 2048
total_frames: 1000000
eval_interval: 50000
max_episode_steps: 1000
reference_code: {disc_lr: 1e-4, reward_type: airl_positive, num_generated: 1024}
paper_scale: {total_frames: 8000000, num_envs: 32, frames_per_batch: 4096}   # the authors' code: 32 envs x 128 steps
