# @package _global_
# The embedded default: the paper's settings adapted to a 2-core CPU budget (a few hundred
# thousand frames instead of millions). Differences from `paper`, and why:
#  - the teacher is pre-trained on the demonstrations (FM loss, c = 1) and keeps the authors'
#    expert FM term, so the generator of the regularizer is expert-like from the first update;
#  - discriminator lr 1e-3 (the authors' value for maze/pick/hand/ant) and 16 updates per batch;
#  - S = 10 for the reward (S = 100 costs ~3.5 s per 4096-frame batch on one thread, `benchmarks/speed.py`'s reward_crn; with common
#    random numbers the S = 10 estimate is far less noisy than independent draws);
#  - 40 generator ODE steps (the authors' value) and student lr 3e-4;
#  - the regularizer draws as many generated pairs per PPO minibatch as the minibatch has
#    transitions (64 on Hopper; the paper profile and the authors' code: 1024) from a pool of
#    one epoch's draws (num_generated x num_minibatches = 2048 on Hopper instead of 16384):
#    same objective, a noisier regularizer gradient per step, ~4x less time per iteration
#    (`fm.num_generated=1024 fm.pool_size=16384` restores the previous fast profile);
#  - the reward type is the task's, as in the authors' code: `airl_positive` (logit + 20) on
#    Hopper/Walker2d, whose episodes end when the robot falls: the plain logit is negative while
#    D < 1/2, so it pays the student to fall early (measured: Hopper did not learn with `airl`).
discriminator:
  hidden_dim: 128
  lr: 1e-3
  updates_per_batch: 16
  num_samples: 1
  time_sampling: stratified
  noise_scale: 0.5
  temperature: 0.1
  fm_bc_coeff: 1.0
  pretrain_steps: 1000
reward:
  type: ${task.reference_code.reward_type}
  num_samples: 10
  normalize: false
fm:
  coeff: 2.0
  steps: 40
  reduction: sum
  num_generated: minibatch
  pool_size: epoch
ppo:
  lr: 3e-4
  anneal_lr: false
  adam_eps: 1e-8
