"""The config sections of the FM-IRL recipes (``recipes/fmirl_ppo.py``, ``recipes/fmirl_sac.py``):
the reward, the regularizer, the PPO and SAC students, the speed switches, and each recipe's whole
config class. One typed definition per key (:mod:`~torchrl_fmirl.training.config_sections`).

Examples:
    >>> from torchrl_fmirl.training.config_sections import section_specs
    >>> from torchrl_fmirl.training.fmirl_configs import PPOConfig
    >>> section_specs(PPOConfig, "ppo.")["ppo.epochs"].describe()
    'an integer in [1, 10000]'
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from omegaconf import MISSING

from torchrl_fmirl.training.config_sections import CollectingRunConfig, section
from torchrl_fmirl.training.config_specs import (
    ADAM_EPS,
    BATCH_FRAMES,
    BOOL_OR_AUTO,
    BUFFER,
    CLIP_EPSILON,
    COEFF,
    EPOCHS,
    GRAD_NORM,
    LOG_STD,
    LR,
    MAGNITUDE,
    MAX_FRAMES,
    MINIBATCH,
    NONNEG_POOL,
    ODE_STEPS,
    OFFSET,
    POOL,
    SAMPLES,
    SIZES,
    UNIT,
    UTD,
    Bool,
    Choice,
    Float,
    Int,
    Label,
    Nullable,
    OneOf,
    spec_field,
)

__all__ = ["RewardConfig", "FMConfig", "SACFMConfig", "PPOConfig", "SACConfig", "PPOSpeedConfig",
           "FMIRLPPOConfig", "FMIRLSACConfig"]

@dataclass
class RewardConfig:
    """``reward``: how the discriminator's logit relabels the agent's transitions."""

    type: str = spec_field(MISSING, Choice(("airl", "gail", "airl_positive", "raw", "wail", "airl_f", "airl_g",
                                            "constant")))
    """airl | gail | airl_positive | raw | wail (critic value) | airl_f | airl_g (AIRL's f, g) | constant
    (= offset, no discriminator: the survival-bonus control)."""
    num_samples: int = spec_field(MISSING, SAMPLES)
    """S of the reward's Dist estimate."""
    offset: float = spec_field(MISSING, OFFSET)
    """airl_positive and constant only."""
    logit_normalization: str = spec_field(MISSING, Choice(("none", "rms")))
    """none: the logit as it is | rms: divided by its running root-mean-square, clipped to ±logit_clip."""
    logit_clip: float = spec_field(MISSING, MAGNITUDE)
    """rms only; with airl_positive an offset >= logit_clip keeps every reward >= 0."""
    logit_momentum: float = spec_field(MISSING, Float(0, 1, lo_open=True))
    """rms only: weight of each new batch in the running mean of logit²."""
    normalize: bool = spec_field(MISSING, Bool())
    """Divide by the running std of the discounted return."""
    clip: float | None = spec_field(MISSING, Nullable(MAGNITUDE))
    """Clip the reward to ±clip; null: no clipping."""


@dataclass
class FMConfig:
    """``fm``: the regularizer β‖π(s_G) − a_G‖² on the generator's pairs."""

    coeff: float = spec_field(MISSING, COEFF)
    """β; 0 turns FM-IRL into plain adversarial IL with an FM discriminator."""
    num_generated: Any = spec_field(MISSING, OneOf((Choice(("minibatch",)), POOL)))
    """Generated pairs per PPO minibatch; ``minibatch``: as many as the minibatch has transitions."""
    steps: int = spec_field(MISSING, ODE_STEPS)
    """Steps of the generator ODE."""
    solver: str = spec_field(MISSING, Choice(("euler", "midpoint")))
    """The generator's ODE integrator."""
    reduction: str = spec_field(MISSING, Choice(("sum", "mean")))
    """sum (the paper's norm) | mean (the authors' MSE) over action dimensions."""
    action: str = spec_field(MISSING, Choice(("mean", "sample")))
    """The student's action in the regularizer: mean (the authors' code) | sample (Eq. 11, reparameterized)."""
    allow_unfitted_generator: bool = spec_field(MISSING, Bool())
    """coeff > 0 needs a c = 1 branch fitted to the demonstrations; true: run anyway."""
    pool_size: Any = spec_field(MISSING, OneOf((Choice(("epoch",)), NONNEG_POOL)))
    """> 0: minibatches draw from a pool generated once per iteration | 0: a fresh solve per minibatch |
    ``epoch``: one epoch's draws."""
    pool_refresh: float = spec_field(MISSING, Float(0.0, 1.0, lo_open=True))
    """The share of the pool regenerated per iteration, oldest rows first: 1 a new pool each iteration;
    0.25 a quarter, each pair serving four iterations at a quarter of the solve."""


@dataclass
class SACFMConfig(FMConfig):
    """``fm`` of the SAC recipe: the pool is a number of pairs (there are no PPO epochs)."""

    pool_size: Any = spec_field(MISSING, NONNEG_POOL)
    """Pairs per iteration's pool; 0: ``sac.batch_size`` x 16."""


@dataclass
class PPOConfig:
    """``ppo``: the Gaussian student's PPO (``recipes/config/student/ppo.yaml``)."""

    lr: float = spec_field(MISSING, LR, resume_mutable=True)
    """Adam learning rate of the actor and the critic."""
    anneal_lr: bool = spec_field(MISSING, Bool())
    """Anneal the learning rate linearly to 0 over the run."""
    adam_eps: float = spec_field(MISSING, ADAM_EPS)
    """Adam's epsilon."""
    epochs: int = spec_field(MISSING, EPOCHS, resume_mutable=True)
    """Passes over each collected batch."""
    num_minibatches: int = spec_field(MISSING, BATCH_FRAMES)
    """Minibatches per epoch (at most ``collector.frames_per_batch``)."""
    gamma: float = spec_field(MISSING, UNIT)
    """Discount."""
    lmbda: float = spec_field(MISSING, UNIT)
    """GAE λ."""
    clip_epsilon: float = spec_field(MISSING, CLIP_EPSILON)
    """The ratio clip."""
    entropy_coeff: float = spec_field(MISSING, COEFF)
    """Weight of the entropy bonus."""
    critic_coeff: float = spec_field(MISSING, COEFF)
    """Weight of the value loss."""
    max_grad_norm: float = spec_field(MISSING, GRAD_NORM, resume_mutable=True)
    """Gradient-norm clip."""
    hidden_sizes: list[int] = spec_field(MISSING, SIZES)
    """Hidden widths of the actor and critic MLPs."""
    log_std_init: float = spec_field(MISSING, LOG_STD)
    """The student's initial log-std."""
    minibatch_sampler: str = spec_field(MISSING, Choice(("slice", "replay_buffer")))
    """slice: a permutation cut into slices | replay_buffer: torchrl's ReplayBuffer (the same draws)."""


@dataclass
class SACConfig:
    """``sac``: the SAC student (``recipes/config/student/sac.yaml``)."""

    lr: float = spec_field(MISSING, LR, resume_mutable=True)
    """Adam learning rate."""
    gamma: float = spec_field(MISSING, UNIT)
    """Discount."""
    tau: float = spec_field(MISSING, Float(0, 1, lo_open=True))
    """Polyak weight of the target critics."""
    batch_size: int = spec_field(MISSING, MINIBATCH)
    """Replay minibatch (at most ``sac.buffer_size`` and ``fm.pool_size``)."""
    buffer_size: int = spec_field(MISSING, BUFFER)
    """Replay-buffer transitions."""
    utd: float = spec_field(MISSING, UTD)
    """Gradient steps per collected frame."""
    init_random_frames: int = spec_field(MISSING, Int(0, MAX_FRAMES))
    """Uniform random actions first (fresh runs only)."""
    alpha_init: float = spec_field(MISSING, MAGNITUDE)
    """Initial entropy temperature."""
    hidden_sizes: list[int] = spec_field(MISSING, SIZES)
    """Hidden widths of the actor and the critics."""



@dataclass
class PPOSpeedConfig:
    """``speed`` of the RL recipes: throughput switches, each computing what its plain path does
    (tests/training/test_speed_equivalence.py, tests/modules/test_fm_fast_path.py)."""

    env_backend: str = spec_field(MISSING, Choice(("serial", "vector", "lean")))
    """How the env copies are batched (the same transitions): serial | vector | lean (envs/lean.py)."""
    lean_policy: bool = spec_field(MISSING, Bool())
    """The collector runs the student's Gaussian on tensors; false: the ProbabilisticActor."""
    fused_ppo: bool = spec_field(MISSING, Bool())
    """PPO epochs on plain tensors (ppo.minibatch_sampler: slice); false: the loss module."""
    fused_adam: bool = spec_field(MISSING, Bool())
    """The PPO optimizer as torch's fused Adam kernel."""
    flush_denormal: bool = spec_field(MISSING, Bool())
    """torch.set_flush_denormal: float32 below 1.2e-38 counts as 0."""
    compile_ppo: Any = spec_field(MISSING, BOOL_OR_AUTO)
    """torch.compile the fused PPO loss and its backward: true | false | auto (on from 500k frames)."""
    fm_time_grid: bool = spec_field(MISSING, Bool())
    """Antithetic t: the time grid embedded once and gathered."""
    fm_shared_first_linear: bool = spec_field(MISSING, Bool())
    """Common random numbers: the first block's Linear once for both labels."""
    fm_inference_kernels: bool = spec_field(MISSING, Bool())
    """Reward and generator without autograd: in-place residual stream, precomputed step embeddings."""
    fm_chunk_rows: int = spec_field(MISSING, Int(0, 10**7))
    """Reward: network rows per pass inside a chunk of draws; 0: one pass per chunk of draws."""
    fused_adam_discriminator: bool = spec_field(MISSING, Bool())
    """The discriminator's Adam as torch's fused kernel."""


@dataclass
class FMIRLPPOConfig(CollectingRunConfig):
    """``recipes/fmirl_ppo.py``: FM-IRL (or an adversarial baseline) with a PPO student."""

    algorithm: str = spec_field(MISSING, Label())
    """The method's label in run names and results (set by the method group; the grid labels ablations)."""
    compile: bool = spec_field(MISSING, Bool(), resume_mutable=True)
    """torch.compile the discriminator's vector field."""
    update_order: str = spec_field(MISSING, Choice(("authors", "paper")))
    """authors: discriminator -> relabel -> PPO | paper: relabel with the previous discriminator -> PPO ->
    discriminator."""
    reward: RewardConfig = section(RewardConfig)
    fm: FMConfig = section(FMConfig)
    ppo: PPOConfig = section(PPOConfig)
    speed: PPOSpeedConfig = section(PPOSpeedConfig)


@dataclass
class FMIRLSACConfig(CollectingRunConfig):
    """``recipes/fmirl_sac.py``: FM-IRL with an off-policy SAC student."""

    algorithm: str = spec_field(MISSING, Label())
    """The method's label (set by the method group)."""
    compile: bool = spec_field(MISSING, Bool(), resume_mutable=True)
    """torch.compile the discriminator's vector field."""
    update_order: str = spec_field(MISSING, Choice(("authors", "paper")))
    """As the PPO recipe's."""
    reward: RewardConfig = section(RewardConfig)
    fm: SACFMConfig = section(SACFMConfig)
    sac: SACConfig = section(SACConfig)
    speed: PPOSpeedConfig = section(PPOSpeedConfig)


