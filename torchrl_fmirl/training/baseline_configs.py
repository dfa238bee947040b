"""The config sections of the baselines' recipes: behaviour cloning (``recipes/bc.py``: FP, DP)
and FM policies trained by RL (``recipes/fm_policy_rl.py``: FM-PPO, FM-A2C, FPO), with each
recipe's whole config class. One typed definition per key
(:mod:`~torchrl_fmirl.training.config_sections`).

Examples:
    >>> from torchrl_fmirl.training.baseline_configs import BCTrainConfig
    >>> from torchrl_fmirl.training.config_sections import section_specs
    >>> section_specs(BCTrainConfig, "train.")["train.lr_schedule"].describe()
    "one of 'cosine', 'linear', 'constant'"
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from omegaconf import MISSING

from torchrl_fmirl.training.config_sections import CollectingRunConfig, RunConfig, section
from torchrl_fmirl.training.config_specs import (
    ADAM_EPS,
    BATCH_FRAMES,
    BOOL_OR_AUTO,
    COEFF,
    ENVS,
    EPISODES,
    EPOCHS,
    GRAD_NORM,
    GRAD_STEPS,
    LAYERS,
    LR,
    MINIBATCH,
    ODE_STEPS,
    OFFSET,
    SAMPLES,
    SIZES,
    UNIT,
    WIDTH,
    Bool,
    Choice,
    Float,
    Nullable,
    OneOf,
    spec_field,
)

__all__ = ["BCNetworkConfig", "BCTrainConfig", "BCEvalConfig", "BCSpeedConfig", "BCConfig", "FMPolicyConfig",
           "OptimConfig", "FMPPOConfig", "FPOConfig", "LearnedRewardConfig", "FMPolicyRLConfig"]

@dataclass
class BCEnvConfig:
    """``env`` of the BC recipe: the evaluation env."""

    knobs: dict[str, Any] = section(dict, free=True)
    """Task knobs of the evaluation env (the demonstrations keep theirs)."""


@dataclass
class BCNetworkConfig:
    """``network``: the field f(a_t, t, s), a residual MLP with a time embedding."""

    hidden_dim: int = spec_field(MISSING, WIDTH)
    """Width of the residual blocks."""
    num_layers: int = spec_field(MISSING, LAYERS)
    """Residual blocks."""
    num_time_frequencies: int = spec_field(MISSING, WIDTH)
    """Frequencies of the sinusoidal embedding (its first Linear is 2 x this wide)."""
    time_embedding: str = spec_field(MISSING, Choice(("sinusoidal", "two_feature")))
    """sinusoidal | two_feature (the authors' FP: an MLP of t to 2 features)."""


@dataclass
class BCFPConfig:
    """``fp``: the flow-matching policy."""

    steps: int = spec_field(MISSING, ODE_STEPS)
    """Euler steps of the action ODE."""


@dataclass
class BCDPConfig:
    """``dp``: the diffusion policy (DDPM ε-prediction)."""

    num_steps: int = spec_field(MISSING, ODE_STEPS)
    """T of the DDPM."""
    schedule: str = spec_field(MISSING, Choice(("cosine", "linear")))
    """The noise schedule."""
    clip_sample: bool = spec_field(MISSING, Bool())
    """Clip the predicted clean action to the env bounds at every reverse step."""


@dataclass
class BCTrainConfig:
    """``train``: the cloning's optimization, counted in gradient steps."""

    steps: int = spec_field(MISSING, GRAD_STEPS, resume_mutable=True)
    """Gradient steps (a larger one on ``--resume`` extends the run)."""
    batch_size: int = spec_field(MISSING, MINIBATCH)
    """Minibatch of demonstration pairs."""
    lr: float = spec_field(MISSING, LR)
    """Adam learning rate."""
    lr_schedule: str = spec_field(MISSING, Choice(("cosine", "linear", "constant")))
    """cosine (to 0 at train.steps) | linear (to 0: the authors' FP/DP) | constant."""
    weight_decay: float = spec_field(MISSING, COEFF)
    """Adam's L2 weight (coupled)."""
    max_grad_norm: float | None = spec_field(MISSING, Nullable(GRAD_NORM))
    """Gradient-norm clip; null: none."""


@dataclass
class BCEvalConfig:
    """``eval`` of the BC recipe: evaluations counted in gradient steps."""

    interval_steps: int = spec_field(MISSING, GRAD_STEPS, resume_mutable=True)
    """Evaluate every N gradient steps, and at the end."""
    episodes: int = spec_field(MISSING, EPISODES, resume_mutable=True)
    """Episodes of each evaluation."""
    final_episodes: int = spec_field(MISSING, EPISODES, resume_mutable=True)
    """Episodes of the final evaluation."""
    num_envs: int = spec_field(MISSING, ENVS)
    """Episodes run side by side."""
    deterministic: bool = spec_field(MISSING, Bool())
    """true: the initial noise fixed to zeros | false: sampled."""


@dataclass
class BCCheckpointConfig:
    """``checkpoint`` of the BC recipe."""

    interval_steps: int = spec_field(MISSING, GRAD_STEPS, resume_mutable=True)
    """Gradient steps between checkpoints."""


@dataclass
class BCSpeedConfig:
    """``speed`` of the BC recipe: throughput switches, each computing what its plain path does
    (tests/training/test_bc_update.py)."""

    fused_bc: bool = spec_field(MISSING, Bool())
    """Demonstrations normalized once into plain tensors, rows gathered by index; false: the loss module."""
    fused_adam: bool = spec_field(MISSING, Bool())
    """torch's fused Adam kernel."""
    compile_bc: Any = spec_field(MISSING, BOOL_OR_AUTO)
    """torch.compile the fast path's loss and backward: true | false | auto (on from 10,000 train.steps)."""
    inference_kernels: bool = spec_field(MISSING, Bool())
    """Acting: the field conditioned once per action on the states and the time grid."""


@dataclass
class BCConfig(RunConfig):
    """``recipes/bc.py``: the FP and DP cloning baselines."""

    policy: str = spec_field(MISSING, Choice(("fp", "dp")))
    """fp (flow-matching policy) | dp (diffusion policy)."""
    export: bool = spec_field(MISSING, Bool())
    """Write policy.pt2 (torch.export of the deterministic policy)."""
    env: BCEnvConfig = section(BCEnvConfig)
    network: BCNetworkConfig = section(BCNetworkConfig)
    fp: BCFPConfig = section(BCFPConfig)
    dp: BCDPConfig = section(BCDPConfig)
    train: BCTrainConfig = section(BCTrainConfig)
    eval: BCEvalConfig = section(BCEvalConfig)
    checkpoint: BCCheckpointConfig = section(BCCheckpointConfig)
    speed: BCSpeedConfig = section(BCSpeedConfig)


# ---------------------------------------------------------------- FM policies trained by RL
@dataclass
class FMPolicyConfig:
    """``policy``: the FM policy (FP's residual field, Euler sampler)."""

    steps: int = spec_field(MISSING, ODE_STEPS)
    """K Euler steps per action (also FM-PPO's density integral)."""
    hidden_dim: int = spec_field(MISSING, WIDTH)
    """Width of the residual blocks."""
    num_layers: int = spec_field(MISSING, LAYERS)
    """Residual blocks."""
    num_time_frequencies: int = spec_field(MISSING, WIDTH)
    """Frequencies of the time embedding."""


@dataclass
class CriticConfig:
    """``critic``: V(s) (and fm_a2c's Q(s, a)), tanh MLPs."""

    hidden_sizes: list[int] = spec_field(MISSING, SIZES)
    """Hidden widths."""


@dataclass
class OptimConfig:
    """``optim``: Adam on the policy and the critic(s); GAE for the targets."""

    lr: float = spec_field(MISSING, LR, resume_mutable=True)
    """Adam learning rate."""
    adam_eps: float = spec_field(MISSING, ADAM_EPS)
    """Adam's epsilon."""
    epochs: int = spec_field(MISSING, EPOCHS, resume_mutable=True)
    """Passes over each batch."""
    num_minibatches: int = spec_field(MISSING, BATCH_FRAMES)
    """Minibatches per epoch (at most ``collector.frames_per_batch``)."""
    max_grad_norm: float = spec_field(MISSING, GRAD_NORM, resume_mutable=True)
    """Gradient-norm clip."""
    gamma: float = spec_field(MISSING, UNIT)
    """Discount."""
    lmbda: float = spec_field(MISSING, UNIT)
    """GAE λ."""
    critic_coeff: float = spec_field(MISSING, COEFF)
    """Weight of the value loss."""


@dataclass
class FMPPOConfig:
    """``fm_ppo``: PPO on the FM policy's likelihood."""

    clip_epsilon: float = spec_field(MISSING, Float(0, 1, lo_open=True, hi_open=True))
    """The ratio clip."""
    entropy_coeff: float = spec_field(MISSING, COEFF)
    """Weight of E[log π(a|s)]; 0: none."""
    trace_estimator: str = spec_field(MISSING, Choice(("hutchinson", "exact")))
    """hutchinson (the paper) | exact (da VJPs per Euler step)."""
    num_probes: int = spec_field(MISSING, SAMPLES)
    """Hutchinson probes per sample."""


@dataclass
class FPOConfig:
    """``fpo``: flow policy optimization."""

    clip_epsilon: float = spec_field(MISSING, Float(0, 1, lo_open=True, hi_open=True))
    """The ratio clip."""
    num_samples: int = spec_field(MISSING, SAMPLES)
    """(ε, t) draws per action, shared by the old and the new policy."""
    cfm_reduction: str = spec_field(MISSING, Choice(("mean", "sum")))
    """Over action dimensions."""


@dataclass
class LearnedRewardConfig:
    """``learned_reward``: the FM-IRL reward when ``reward=learned``."""

    type: str = spec_field(MISSING, Choice(("airl", "gail", "airl_positive", "raw")))
    """The reward of the logit."""
    num_samples: int = spec_field(MISSING, SAMPLES)
    """S of the Dist estimate."""
    offset: float = spec_field(MISSING, OFFSET)
    """airl_positive only."""


@dataclass
class FMPolicyRLConfig(CollectingRunConfig):
    """``recipes/fm_policy_rl.py``: FM policies trained by RL (FM-PPO, FM-A2C, FPO)."""

    algorithm: str = spec_field(MISSING, Choice(("fm_ppo", "fm_a2c", "fpo")))
    """Set by the algo group."""
    reward: Any = spec_field(MISSING, OneOf((Choice((True,)), Choice(("true", "learned", "True", "Learned")))))
    """true: the env's reward | learned: the FM-IRL discriminator's."""
    normalization: str = spec_field(MISSING, Choice(("demos", "none")))
    """demos: observations normalized with the demonstrations' statistics | none."""
    policy: FMPolicyConfig = section(FMPolicyConfig)
    critic: CriticConfig = section(CriticConfig)
    optim: OptimConfig = section(OptimConfig)
    fm_ppo: FMPPOConfig = section(FMPPOConfig)
    fpo: FPOConfig = section(FPOConfig)
    fm_a2c: dict[str, Any] = section(dict, free=True)
    """FM-A2C has no settings of its own ({})."""
    learned_reward: LearnedRewardConfig = section(LearnedRewardConfig)


