# FM-IRL with a PPO student (Algorithm 1). Every key can be overridden on the command line,
# e.g. `python recipes/fmirl_ppo.py task=fetch_pick profile=reference_code seed=3
#       collector.total_frames=100000 logger.backend=wandb fm.coeff=0`.
defaults:
  - common/demos             # the demos and logger sections every recipe shares
  - common/logger
  - _self_                   # first, so the task and profile presets below override it
  - task: hopper_200_pairs   # hopper_200_pairs (the embedded default) | pointmaze | hopper | walker2d
                             # | fetch_pick | hand_rotate | antgoal
  - protocol: ours           # ours (the task preset's demonstrations) | paper (the authors' amounts)
  - student: ppo             # the student's section (ppo: this recipe; recipes/fmirl_sac.py: sac)
  - optional student_profile: ${student}_${profile}  # the profile's values for that student
  - discriminator: fm        # fm | gail | drail | airl | wail | vail: one typed section per kind
                             # (torchrl_fmirl/training/discriminator_configs.py); set by the method group
  - optional discriminator_profile@discriminator: ${discriminator}_${profile}  # the profile's FM teacher
  - profile: fast            # paper | reference_code (the authors' public code) | fast
  - optional task_profile: ${task}_${profile}  # a profile's values for one task preset (task_profile/)
  - scale: laptop           # laptop (task presets) | paper (the authors' frames, envs, batches)
  - method: fmirl            # fmirl | gail | drail | airl | wail | vail (baselines: same envs, PPO and budget)
                             # | survival (control: constant reward = reward.offset, no discriminator)

algorithm: fmirl             # set by the method group
seed: 0
resume: never                # never: a run directory that already holds a run is refused (continue it with
                             # --resume RUN_DIR) | auto: continue the run there from its checkpoint, skip one
                             # that finished (metrics.json), else start: a sweep rerun after a kill
device: cpu                  # cpu | cuda | cuda:N | auto: student, critic, discriminator and
                             # generator (the FM distance and the ODE run batched there)
compile: false               # torch.compile the discriminator's vector field (slower on one CPU thread: docs/results.md,
                             # "FM passes", tried and not kept; the PPO's compile: speed.compile_ppo)
update_order: authors        # authors: discriminator -> relabel -> PPO (their code) | paper: relabel with the
                             # previous discriminator -> PPO -> discriminator (Algorithm 1's listing)
threads: 1                   # torch intra-op threads; 1 is as fast for these small networks and
                             # avoids 10x slow-downs when another process shares the cores; null: torch's default
# run directory: hydra.run.dir (default runs/<algorithm>_ppo/<task>/<date>_<time>_seed<seed>);
# continue a killed run with `--resume RUN_DIR`.

env:
  num_envs: ${task.num_envs}
  knobs: {}                  # task knobs, e.g. {noise_scale: 1.5}

collector:
  total_frames: ${task.total_frames}
  frames_per_batch: ${task.frames_per_batch}
  backend: direct            # direct (one process) | process (torchrl multi-process collector)
                             # | ray (RayCollector; RAY_ADDRESS selects a cluster)
  num_workers: 1             # collector workers of the process/ray backends, each with
                             # env.num_envs envs; frames_per_batch is the total over workers

reward:
  type: airl                 # airl | gail | airl_positive | raw | wail (critic value) | airl_f | airl_g (AIRL's f, g)
                             # | constant (= offset, no discriminator: the survival-bonus control, method=survival)
  num_samples: 100           # S of the reward's Dist estimate
  offset: 20.0               # airl_positive and constant only
  logit_normalization: none  # none: the logit as it is | rms: divided by its running root-mean-square
                             # (scale-free in D and T; the sign is kept), clipped to +-logit_clip
  logit_clip: 5.0            # rms only; with airl_positive an offset >= logit_clip keeps every reward >= 0
  logit_momentum: 0.1        # rms only: weight of each new batch in the running mean of logit^2
  normalize: false           # divide by the running std of the discounted return
  clip: null

fm:                          # the regularizer β‖π(s_G) − a_G‖² of Eq. 11
  coeff: 2.0                 # β; 0 turns FM-IRL into plain adversarial IL with an FM discriminator
  num_generated: 1024        # generated pairs per PPO minibatch (the paper's profile and the authors'
                             # code: 1024, maze 512, i.e. 8x their 128-transition Hopper minibatch);
                             # `minibatch`: as many as the PPO minibatch has transitions (the fast
                             # profile: 64 on Hopper, 16x less actor work; same expectation, a
                             # noisier regularizer gradient per step)
  steps: 100                 # Euler steps of the generator ODE
  solver: euler              # euler | midpoint
  reduction: sum             # sum (paper's norm) | mean (authors' MSE)
  action: mean               # the student's action in the regularizer: mean (authors' code: the Gaussian mean,
                             # the log-std gets no regularizer gradient) | sample (Eq. 11: a ~ pi(.|s_G), reparameterized)
  allow_unfitted_generator: false  # coeff > 0 needs a c = 1 branch fitted to the demonstrations
                             # (discriminator.fm_bc_coeff > 0 or pretrain_steps > 0); true: run anyway
  pool_size: 16384           # >0: minibatches draw from a pool generated once per iteration;
                             # 0: a fresh ODE solve per minibatch (the authors' code, slow on CPU);
                             # `epoch`: num_generated x ppo.num_minibatches, one epoch's draws, so a
                             # pair is reused about as often as a rollout transition (10x at 10
                             # epochs) and the ODE solve scales with what is drawn (its cost per
                             # iteration: benchmarks/fm_passes.py)
  pool_refresh: 1.0          # the share of the pool regenerated per iteration, its oldest rows: 1 a new pool
                             # each iteration; 0.25 a quarter (each pair serves 4 iterations, a quarter of
                             # the solve; pairs from the last 4 teachers, so a setting, not a speed switch)

eval:
  interval_frames: ${task.eval_interval}
  episodes: 10
  final_episodes: 20

logger:                      # the rest: common/logger.yaml
  exp_name: ${algorithm}_ppo_${task.name}_s${seed}

checkpoint:
  interval_batches: 5

hydra:
  run:
    dir: runs/${algorithm}_ppo/${task.name}/${now:%Y%m%d_%H%M%S}_seed${seed}
  sweep:                     # -m / --multirun: one sub-directory per job of the sweep
    dir: runs/multirun/${algorithm}_ppo/${task.name}/${now:%Y%m%d_%H%M%S}
    subdir: ${hydra.job.num}_seed${seed}
  output_subdir: hydra
  job:
    chdir: false

speed:                       # throughput switches (benchmarks/speed.py); each computes what its plain path does
                             # (tests/training/test_speed_equivalence.py)
  env_backend: lean          # how the env.num_envs copies are batched, all with the same transitions for the same seed:
                             # serial (a SerialEnv of GymEnvs + torchrl transforms) | vector (gymnasium's SyncVectorEnv
                             # under one GymWrapper) | lean (one EnvBase doing the transforms' work inline, envs/lean.py;
                             # the fastest of the three, benchmarks/speed.py)
  lean_policy: true          # the collector runs the student's Gaussian on tensors (the same actions; no tensordict
                             # modules or distribution object per step); false: the ProbabilisticActor
  fused_ppo: true            # PPO epochs on plain tensors (ppo.minibatch_sampler: slice): one actor pass for the minibatch
                             # and the regularizer's generated states, no tensordict per minibatch; false: the loss module
  fused_adam: true           # the PPO optimizer as torch's fused Adam kernel (one kernel for all tensors); false: per tensor
  flush_denormal: true       # torch.set_flush_denormal: float32 below 1.2e-38 counts as 0 (a saturated discriminator's
                             # backward runs on denormals, several times slower at T = 0.1); false: IEEE denormals
  compile_ppo: auto          # torch.compile the fused PPO loss and its backward, static minibatch shapes: true | false |
                             # auto (on from 500k collector frames, where the time it saves exceeds the compile's:
                             # docs/results.md, "Speed")
  # the FM discriminator's passes (FastPath in torchrl_fmirl/modules/discriminator.py; tests/modules/test_fm_fast_path.py;
  # their gains: benchmarks/fm_passes.py, docs/results.md "FM passes")
  fm_time_grid: true         # antithetic t: embed the fm_num_steps-point time grid once and gather, not one MLP pass per row
  fm_shared_first_linear: true  # common random numbers: the first block's Linear once for both labels (W e_c per label)
  fm_inference_kernels: true # reward and generator (no autograd): residual stream updated in place; the ODE's input bias,
                             # time and label embedding of every step precomputed in one batch
  fm_chunk_rows: 4096        # reward: network rows per pass inside a chunk of draws (the draws stay per
                             # discriminator.max_chunk_rows, so values do not change); 0: one pass per chunk of draws
  fused_adam_discriminator: true  # the discriminator's Adam as torch's fused kernel (docs/results.md "FM passes")
