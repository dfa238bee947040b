# @package _global_
# The paper's Table 2 and text: squared norms summed over the D inputs, T = 0.1, S = 100 for the
# reward, noise scale 0.5, the AIRL reward log D - log(1 - D) (= the logit), beta = 2, the
# regularizer on a ~ pi(.|s_G) (Eq. 11), Algorithm 1's order (relabel -> PPO -> teacher).
# Two additions of this library, not in the paper, without which Eq. 11's generator is not
# expert-like (docs/equations.md): the BCE of Eq. 5 cannot fit the c = 1 field to the
# demonstrations (adding any f(x) to both distances leaves every logit unchanged), so the
# teacher is pre-trained on them with the FM loss (Eq. 27, c = 1) and keeps that term in every
# update with weight 1 / T = 10, which balances the BCE's 1 / T gain on the same errors (on the
# 5-D toy of tests/training/test_reward_scale.py, `generator_mean_error(cfg, updates=400)`: weight 1 leaves
# the generator's mean 0.62 expert std off, weight 10 0.17). The BCE-only reading: discriminator.fm_bc_coeff=0
# discriminator.pretrain_steps=0 fm.allow_unfitted_generator=true.
update_order: paper
discriminator:               # every kind's training (GAIL, DRAIL, ... too); the FM teacher's own keys:
                             # discriminator_profile/fm_paper.yaml
  lr: 1e-4
reward:
  type: airl
  num_samples: 100
  normalize: false
  logit_normalization: none
fm:
  coeff: 2.0
  steps: 100
  reduction: sum
  action: sample
  num_generated: 1024
# the PPO student's values: student_profile/ppo_paper.yaml
