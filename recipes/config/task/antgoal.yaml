name: antgoal
metric: success
num_envs: 8
frames_per_batch: 4000
total_frames: 1000000
eval_interval: 50000
max_episode_steps: 50
demo_episodes: 50                # the authors' 50 episodes, the first 50 of the 92 shipped; null: all
reference_code: {disc_lr: 1e-3, reward_type: airl, num_generated: 1024}
paper_scale: {total_frames: 5000000, num_envs: 32, frames_per_batch: 16000}   # the authors' code: 32 envs x 500 steps
paper_protocol:                  # protocol=paper: the authors' configs/ant/faopd.yaml
  demos: antgoal_sampled         # their expert's actions are sampled (rlf's stochastic evaluation pass)
  demo_episodes: 50              # traj-load-path ant_50.pt: 50 episodes
  fraction: 0.5                  # traj-frac 0.5: a random half of their transitions, drawn with the run's seed
