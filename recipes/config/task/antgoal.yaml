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
