# PointMaze_Medium-v3 (maze2d-medium), success rate. 204,800 frames: about 7 minutes on 2 CPU cores.
name: pointmaze
metric: success
num_envs: 8
frames_per_batch: 4096
total_frames: 204800             # 50 batches of 4096
eval_interval: 40960
max_episode_steps: 400
demo_episodes: 10                # the first 10 of the 100 shipped planner episodes: few enough that
                                 # behaviour cloning's compounding errors show (docs/results.md); null: all
reference_code: {disc_lr: 1e-3, reward_type: airl, num_generated: 512}
paper_scale: {total_frames: 5000000, num_envs: 32, frames_per_batch: 16000}   # the authors' code: 32 envs x 500 steps
paper_protocol:                  # protocol=paper: the authors' configs/maze/faopd.yaml
  demo_episodes: null
  coverage: 0.25                 # traj-load-path maze2d_25.pt: the 25 %-coverage set (21 of our 100 episodes)
  fraction: 0.5                  # traj-frac 0.5: a random half of its transitions, drawn with the run's seed
