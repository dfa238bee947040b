# @package _global_
# The embedded default: the paper's method adapted to a 2-core CPU budget (a few hundred
# thousand frames instead of millions). Differences from `paper`, and why (measurements in
# docs/results.md, "Reward scale"):
#  - the logit on the authors' scale: squared errors averaged over the D inputs and no
#    temperature (T = 1). At the paper's sum and T = 0.1 the logit is 10 D times larger, the
#    BCE saturates and outweighs the FM term tenfold, and the c = 1 generator drifts away from
#    the demonstrations (tests/training/test_reward_scale.py);
#  - the reward is the logit divided by its running root-mean-square, clipped to +-5
#    (reward.logit_normalization=rms): the same for any D and T, sign kept; on Hopper/Walker2d
#    (airl_positive) the offset equals the clip, so no step is ever paid below 0 (a negative
#    reward pays the student to fall). Offset and clip are 5 unless task_profile/<task>_fast.yaml
#    sets them: once the discriminator separates well, the normalized logit of every agent step
#    sits near -1, so at 5 the reward is mostly survival bonus (task_profile/hopper_200_pairs_fast
#    sets 2, where that decided the comparison; on the full-demonstration tasks 2 is not yet
#    measured to be better, docs/results.md, "the size of the survival offset");
#  - t on the authors' antithetic 100-step grid (its generator's mean ends closer to the expert's
#    than with stratified t: tests/training/test_reward_scale.py's `generator_mean_error`);
#  - the teacher is pre-trained on the demonstrations (FM loss, c = 1) and keeps the authors'
#    expert FM term, so the generator of the regularizer is expert-like from the first update;
#  - discriminator lr 1e-3 (the authors' value for maze/pick/hand/ant) and 16 updates per batch;
#  - S = 10 for the reward (S = 100 costs ten times the reward's passes on a CPU); with
#    common random numbers the S = 10 estimate is far less noisy than independent draws;
#  - 40 generator ODE steps (the authors' value) and student lr 3e-4;
#  - the regularizer on the Gaussian mean (the authors') and as many generated pairs per PPO
#    minibatch as the minibatch has transitions, from a pool of one epoch's draws;
#  - the teacher updates before the relabelling (the authors' order).
update_order: authors
discriminator:               # every kind's training (GAIL, DRAIL, ... too); the FM teacher's own keys:
                             # discriminator_profile/fm_fast.yaml
  lr: 1e-3
  updates_per_batch: 16
reward:
  type: ${task.reference_code.reward_type}
  num_samples: 10
  normalize: false
  logit_normalization: rms
  logit_clip: 5.0            # a task's own values: task_profile/<task>_fast.yaml
  offset: 5.0                # (hopper_200_pairs_fast.yaml: 2 and 2)
fm:
  coeff: 2.0
  steps: 40
  reduction: sum
  action: mean
  num_generated: minibatch
  pool_size: epoch
# the PPO student's values: student_profile/ppo_fast.yaml
