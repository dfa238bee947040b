# @package _global_
# Profile fast's reward for task=hopper_200_pairs (the embedded default). At the profile's offset and
# clip of 5 the rms-normalized logit of every agent step sits near -1 and the reward is ~93 % survival
# bonus (per-step std 7.5 % of the mean); at 2 the std is ~40 % of the mean (clip = offset: no reward
# below 0). Selected by `task_profile: ${task}_${profile}` in the recipes' defaults.
reward:
  offset: 2.0
  logit_clip: 2.0
