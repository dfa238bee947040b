name: walker2d
metric: return
num_envs: 8
frames_per_batch: 2048
total_frames: 1000000
eval_interval: 50000
max_episode_steps: 1000
reference_code: {disc_lr: 1e-4, reward_type: airl_positive, num_generated: 1024}
paper_scale: {total_frames: 8000000, num_envs: 32, frames_per_batch: 4096}   # the authors' code: 32 envs x 128 steps
paper_protocol:                  # protocol=paper: the authors' configs/walker/faopd.yaml
  demos: walker2d_sampled        # their expert's actions are sampled (rlf's stochastic evaluation pass)
  demo_episodes: 1               # traj-load-path ppo_walker_1.pt (1 trajectory); traj-frac 1
