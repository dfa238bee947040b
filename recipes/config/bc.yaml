# Behaviour-cloning baselines of the paper (Appendix G): FP (flow-matching policy, Eq. 38) and
# DP (diffusion policy, DDPM ε-prediction, Eq. 34–36), trained on the demonstrations only.
#   python recipes/bc.py policy=fp                        # the embedded default's 200 Hopper pairs
#   python recipes/bc.py policy=dp task=fetch_pick train.steps=50000 seed=1 logger.backend=wandb
defaults:
  - common/demos             # the demos and logger sections every recipe shares
  - common/logger
  - _self_                   # first, so the task preset below overrides it
  - task: hopper_200_pairs   # the SAME presets as fmirl_ppo (name, metric, max_episode_steps, demo_* are
                             # read): the embedded default's demonstrations
  - protocol: ours           # ours | paper (the authors' demonstration amounts): as in fmirl_ppo

policy: fp                   # fp | dp
seed: 0
resume: never                # never: a run directory that already holds a run is refused (continue it with
                             # --resume RUN_DIR) | auto: continue the run there from its checkpoint, skip one
                             # that finished (metrics.json), else start: a sweep rerun after a kill
threads: 1                   # torch intra-op threads (small MLPs: 1 is fastest on a busy CPU; null: torch's default)

env:
  knobs: {}                  # task knobs of the evaluation env, e.g. {noise_scale: 2.0}: the demonstrations keep
                             # their own (the paper's generalisation study evaluates beyond the demonstrated noise)

network:                     # f(a_t, t, s): residual MLP with a sinusoidal time embedding
  hidden_dim: 256
  num_layers: 4
  num_time_frequencies: 32
  time_embedding: sinusoidal # sinusoidal | two_feature (the authors' FP: an MLP of t to 2 features and a
                             # LayerNorm over them, about one saturating feature; docs/equations.md)

fp:
  steps: 100                 # Euler steps of the action ODE (paper: 100)

dp:
  num_steps: 100             # T of the DDPM
  schedule: cosine           # cosine | linear (linear: DDPM's 1e-4..0.02 scaled by 1000/T)
  clip_sample: true          # clip the predicted clean action to the env bounds at every reverse step

train:
  steps: 15000               # gradient steps (pointmaze: about 3-4 min on 1 busy CPU core)
  batch_size: 256
  lr: 1e-3
  lr_schedule: cosine        # cosine (to 0 at train.steps) | linear (to 0: the authors' FP/DP) | constant
  weight_decay: 0.0
  max_grad_norm: 1.0         # null: no clipping

eval:
  interval_steps: 5000       # evaluate every N gradient steps, and at the end
  episodes: 10
  final_episodes: 20
  num_envs: 10               # episodes run side by side (the policy acts on all at once: its ODE costs
                             # about the same for 10 states as for 1)
  deterministic: true        # true: initial noise fixed to zeros (FP ODE from 0; DP DDIM from 0); false: sample

speed:                       # throughput switches (benchmarks/speed.py --sections bc); each computes what its plain
                             # path does (tests/training/test_bc_update.py)
  fused_bc: true             # the demonstrations normalized once into plain tensors, minibatch rows gathered by index,
                             # the same draws and loss (training/bc_update.py); false: the loss module on TensorDict rows
  fused_adam: true           # torch's fused Adam kernel (one kernel for all tensors); false: per tensor
  compile_bc: auto           # torch.compile the fast path's loss and its backward: true | false | auto (on from
                             # 10,000 train.steps: the compile takes 20-40 s on one core, each step gains ~1 ms)
  inference_kernels: true    # acting (evaluation, the exported policy): the field conditioned once per action on the
                             # states and the time grid (the state's share of the input projection, the K time
                             # embeddings), the same actions up to float rounding; FP ~1.45x, DP ~1.25x per action

export: true                 # write policy.pt2 (torch.export of the deterministic policy)

logger:                      # the rest: common/logger.yaml
  exp_name: bc_${policy}_${task.name}_s${seed}

checkpoint:
  interval_steps: 5000

hydra:
  run:
    dir: runs/bc/${policy}/${task.name}/${now:%Y%m%d_%H%M%S}_seed${seed}
  sweep:                     # -m / --multirun: one sub-directory per job of the sweep
    dir: runs/multirun/bc/${policy}/${task.name}/${now:%Y%m%d_%H%M%S}
    subdir: ${hydra.job.num}_seed${seed}
  output_subdir: hydra
  job:
    chdir: false
