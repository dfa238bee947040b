# Hopper-v5 from 200 expert (s, a) pairs, return. The embedded default: FM-IRL against behaviour
# cloning and the adversarial baselines where cloning is starved (docs/results.md, "The embedded
# default").
defaults:
  - hopper
  - _self_

demo_episodes: 4                 # the first 4 of the 25 shipped expert episodes ...
demo_subsample: 20               # ... one transition kept in every 20 of each (GAIL's protocol: the
                                 # expert's state-action distribution, too few pairs to clone from)
total_frames: 204800             # 100 batches of 2048
# profile fast's reward for this preset (offset and clip 2): task_profile/hopper_200_pairs_fast.yaml
