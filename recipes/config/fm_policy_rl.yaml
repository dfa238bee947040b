# Online-updated flow-matching policies: the paper's case study (Section 4.4, Figure 6, Table 5).
#   python recipes/fm_policy_rl.py algo=fm_ppo                 # true env reward (Figure 6a)
#   python recipes/fm_policy_rl.py algo=fpo reward=learned     # FM-IRL discriminator reward (Table 5)
#   python recipes/fm_policy_rl.py algo=fm_a2c policy.steps=20 collector.total_frames=100000 seed=1
defaults:
  - common/demos             # the demos and logger sections every recipe shares
  - common/logger
  - discriminator: fm        # reward=learned only: the FM-IRL discriminator (its typed section,
                             # torchrl_fmirl/training/discriminator_configs.py), with the values below
  - _self_                   # then this file, so the task and algo presets below override it
  - task: pointmaze          # the SAME presets as fmirl_ppo (pointmaze | hopper | walker2d | fetch_pick | ...)
  - protocol: ours           # ours | paper (the authors' demonstration amounts): as in fmirl_ppo
  - algo: fm_ppo             # fm_ppo | fm_a2c | fpo

algorithm: fm_ppo            # set by the algo group
reward: true                 # true: the env's reward (Section 4.4) | learned: the FM-IRL
                             # discriminator's reward, trained on the demonstrations (Appendix F.4)
seed: 0
resume: never                # never: a run directory that already holds a run is refused (continue it with
                             # --resume RUN_DIR) | auto: continue the run there from its checkpoint, skip one
                             # that finished (metrics.json), else start: a sweep rerun after a kill
device: cpu                  # cpu | cuda | cuda:N | auto
threads: 1                   # torch intra-op threads (small networks: 1 is fastest on a busy CPU)
normalization: demos         # demos: observations normalized with the demonstrations' mean/std (as
                             # FM-IRL's student); none: raw observations (tasks without demos, reward=true)
# run directory: hydra.run.dir (default runs/fm_policy_rl/<algorithm>_<reward>/<task>/<time>_seed<seed>);
# continue a killed run with `--resume RUN_DIR`.

env:
  num_envs: ${task.num_envs}
  knobs: {}

collector:
  total_frames: ${task.total_frames}
  frames_per_batch: ${task.frames_per_batch}
  backend: direct            # direct | process | ray (torchrl_fmirl.training.collectors.make_collector)
  num_workers: 1

policy:                      # the FM policy: FP's residual field v(a_t, t, s), Euler sampler
  steps: 10                  # K Euler steps per action (also FM-PPO's density integral)
  hidden_dim: 128
  num_layers: 2
  num_time_frequencies: 16

critic:
  hidden_sizes: [256, 256]   # V(s) (all three) and Q(s, a) (fm_a2c): tanh MLPs, as FM-IRL's student critic

optim:                       # Adam on the policy and the critic(s); GAE for the targets
  lr: 3e-4
  adam_eps: 1e-8
  epochs: 10
  num_minibatches: 32
  max_grad_norm: 0.5
  gamma: 0.99
  lmbda: 0.95
  critic_coeff: 0.5

fm_ppo:
  clip_epsilon: 0.2
  entropy_coeff: 0.0         # × E[log π(a|s)] (Eq. 21 estimate); 0: none
  trace_estimator: hutchinson   # hutchinson (the paper) | exact (da VJPs per Euler step)
  num_probes: 1              # Hutchinson probes per sample

fpo:
  clip_epsilon: 0.05         # FPO's reference setting
  num_samples: 8             # (ε, t) draws per action, shared by old and new policy
  cfm_reduction: mean        # mean | sum over action dimensions

fm_a2c: {}                   # no extra settings: pathwise objective -Q(s, Φθ(ξ; s)), Q on the λ-returns

# reward=learned only: the FM-IRL discriminator (Appendix F.4's settings; keys not set here keep
# the FM discriminator's defaults)
discriminator:
  lr: 1e-3
  updates_per_batch: 16
  fm_bc_coeff: 1.0
  pretrain_steps: 1000

learned_reward:
  type: airl                 # airl | gail | airl_positive | raw
  num_samples: 10
  offset: 20.0

eval:
  interval_frames: ${task.eval_interval}
  episodes: 10
  final_episodes: 20         # deterministic: the ODE from zero noise

logger:                      # the rest: common/logger.yaml
  exp_name: ${algorithm}_${lower:${reward}}_${task.name}_s${seed}

checkpoint:
  interval_batches: 5

hydra:
  run:
    dir: runs/fm_policy_rl/${algorithm}_${lower:${reward}}/${task.name}/${now:%Y%m%d_%H%M%S}_seed${seed}
  sweep:                     # -m / --multirun: one sub-directory per job of the sweep
    dir: runs/multirun/fm_policy_rl/${algorithm}_${lower:${reward}}/${task.name}/${now:%Y%m%d_%H%M%S}
    subdir: ${hydra.job.num}_seed${seed}
  output_subdir: hydra
  job:
    chdir: false
