# @package _global_
# The authors' public code (configs/*/fmirl.yaml and its defaults). What differs from `paper`:
# the squared errors are averaged over the D inputs (MSE) and there is no temperature, so the
# logit is on a D / T = 10 D smaller scale; S = 1 with t on an antithetic 100-step grid,
# x0 ~ N(0, I), drawn independently for the two labels; + 1.0 x the FM loss on expert data;
# the task's reward (airl, or airl_positive = logit + 20 on Hopper/Walker2d) normalized by the
# running std of the discounted return; the regularizer is coef 1 x 0.5 MSE of the Gaussian
# mean against 1024 (maze 512) pairs generated afresh for every PPO minibatch with 40 Euler
# steps; student lr 1e-4 with linear decay, Adam eps 1e-12; update order discriminator ->
# relabel -> PPO.
update_order: authors
discriminator:               # every kind's training (GAIL, DRAIL, ... too); the FM teacher's own keys:
                             # discriminator_profile/fm_reference_code.yaml
  lr: ${task.reference_code.disc_lr}
reward:
  type: ${task.reference_code.reward_type}
  num_samples: 1
  offset: 20.0
  normalize: true
  logit_normalization: none
fm:
  coeff: 0.5                 # coef 1 x 0.5 * MSE
  steps: 40
  reduction: mean
  action: mean
  num_generated: ${task.reference_code.num_generated}
  pool_size: 0               # fresh pairs for every minibatch, as their code draws them
# the PPO student's values: student_profile/ppo_reference_code.yaml
