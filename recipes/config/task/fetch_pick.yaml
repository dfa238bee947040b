name: fetch_pick
metric: success
num_envs: 8
frames_per_batch: 4000
total_frames: 1000000
eval_interval: 50000
max_episode_steps: 50
reference_code: {disc_lr: 1e-3, reward_type: airl, num_generated: 1024}
paper_scale: {total_frames: 10000000, num_envs: 32, frames_per_batch: 16000}   # the authors' code: 32 envs x 500 steps
paper_protocol:                  # protocol=paper: the authors' configs/pick/faopd.yaml
  demo_episodes: null            # traj-load-path pick_10000.pt: 10,000 transitions, as our 200 episodes
  fraction: 0.5                  # traj-frac 0.5: a random 5,000 of them, drawn with the run's seed
