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
fast:                            # profile fast's reward for this preset: at its default offset and clip
  reward_offset: 2.0             # of 5 the rms-normalized logit of every agent step sits near -1 and
  logit_clip: 2.0                # the reward is ~93 % survival bonus (per-step std 7.5 % of the mean);
                                 # at 2 the std is ~40 % of the mean (clip = offset: no reward below 0)
