"""``FMRewardTransform``: relabels transitions with the FM-IRL reward (Eq. 6/33), or the reward
of any adversarial baseline's discriminator (GAIL, DRAIL, AIRL, WAIL, VAIL)."""
from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch.nn import functional as F
from torchrl.data.tensor_specs import Unbounded
from torchrl.envs.transforms import Transform

from torchrl_fmirl._validation import get_key
from torchrl_fmirl.modules.base import StateActionDiscriminator
from torchrl_fmirl.modules.discriminator import FlowMatchingDiscriminator  # noqa: F401

RewardType = Literal["airl", "gail", "airl_positive", "raw", "wail", "airl_f", "airl_g", "constant"]
LogitNormalization = Literal["none", "rms"]
LOGIT_NORMALIZATIONS = ("none", "rms")


def airl_reward(logit: torch.Tensor) -> torch.Tensor:
    """Eq. 6/33: ``log D − log(1 − D)`` with ``D = σ(logit)`` is exactly the logit."""
    return logit


def rms_normalized_logit(logit: torch.Tensor, mean_square: torch.Tensor | float, clip: float) -> torch.Tensor:
    """``clip(logit / sqrt(E[logit²]), −clip, clip)``: the logit in units of its root-mean-square.

    Dividing by the RMS (not the std: the logit is not centred) keeps its sign, so ``> 0`` still
    means "more expert-like than agent-like", while the result no longer depends on the
    temperature or on how many input dimensions the distances sum over. Bounded to
    ``[−clip, clip]``, an offset ``>= clip`` makes every reward non-negative."""
    rms = torch.as_tensor(mean_square, dtype=logit.dtype, device=logit.device).clamp_min(1e-12).sqrt()
    return (logit / rms).clamp(-clip, clip)


class RunningMeanSquare(torch.nn.Module):
    """Running mean of ``x²`` over batches (an exponential moving average with weight
    ``momentum`` per batch; the first batch sets it), as buffers ``mean_square`` and ``batches``
    so that a checkpoint of this module alone restores it."""

    # buffers (registered in __init__), declared for the type checker
    mean_square: torch.Tensor
    batches: torch.Tensor

    def __init__(self, momentum: float = 0.1):
        super().__init__()
        if not 0 < momentum <= 1:
            raise ValueError(f"momentum must lie in (0, 1], got {momentum}.")
        self.momentum = float(momentum)
        self.register_buffer("mean_square", torch.zeros(()))
        self.register_buffer("batches", torch.zeros((), dtype=torch.long))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> torch.Tensor:
        batch_ms = x.detach().float().pow(2).mean()
        if int(self.batches) == 0:
            self.mean_square.copy_(batch_ms)
        else:
            self.mean_square.lerp_(batch_ms, self.momentum)
        self.batches += 1
        return self.mean_square


def gail_reward(logit: torch.Tensor) -> torch.Tensor:
    """``−log(1 − D) = softplus(logit)``: the positive GAIL reward, computed from the logit."""
    return F.softplus(logit)


def raw_reward(logit: torch.Tensor) -> torch.Tensor:
    """``D = σ(logit)`` itself, bounded in (0, 1)."""
    return torch.sigmoid(logit)


def wail_reward(critic: torch.Tensor) -> torch.Tensor:
    """WAIL (Eq. 43): the critic value ``f(s, a)`` itself."""
    return critic


REWARD_FUNCTIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "airl": airl_reward,
    "gail": gail_reward,
    "raw": raw_reward,
    "wail": wail_reward,
}
# rewards that need D = σ(logit) to be a probability (refused for WAIL's critic)
PROBABILITY_REWARDS = ("gail", "raw")
# AIRL rewards from a component of f instead of the logit: (method, inputs it needs besides (s, a))
COMPONENT_REWARDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "airl_f": ("f", ("next_observation", "done")),  # f(s, a, s′), no log π needed
    "airl_g": ("g", ()),  # g(s, a), the recovered reward (Eq. 45)
}


class FMRewardTransform(Transform):
    """Writes the FM-IRL reward ``r(s, a)`` computed by a live :class:`FlowMatchingDiscriminator`
    (or any :class:`~torchrl_fmirl.modules.base.StateActionDiscriminator`: DRAIL, GAIL, AIRL,
    WAIL, VAIL).

    It shares the discriminator object with :class:`FlowMatchingDiscriminatorLoss` (as torchrl's
    ``RNDTransform`` shares its predictor with ``RNDLoss``), so every discriminator update is
    seen by the next reward computation. It always runs under ``torch.no_grad()``.

    - In a ``TransformedEnv`` (``_step``): reads ``observation`` and ``action`` at time ``t``
      from the step's input and writes ``reward`` (shape ``(*batch, 1)``) into the step output.
    - On batches (``forward``: a Collector ``postproc``, a replay-buffer transform, or a direct
      call): reads ``observation``/``action`` and writes ``("next", reward)``.

    Rewards (``reward_type``), from the logit (FM: ``(Dist₀ − Dist₁) / T``) and never from the
    log of a probability: ``"airl"`` (Eq. 6, the paper) = logit; ``"gail"`` = ``−log(1 − D)``
    (GAIL, VAIL); ``"airl_positive"`` = logit + ``offset`` (the authors' Hopper/Walker setting,
    offset 20); ``"raw"`` = ``D``; ``"wail"`` = WAIL's critic value ``f(s, a)`` (the
    probability rewards ``"gail"``/``"raw"`` are refused for it); AIRL only: ``"airl_f"`` =
    ``f(s, a, s′)`` and ``"airl_g"`` = ``g(s, a)``. The reward is finite for any network output.

    Discriminators whose logit needs more than ``(s, a)`` (``transition_inputs``; AIRL:
    ``log D − log(1 − D) = f(s, a, s′) − log π(a | s)``) get them from ``next_observation_key``,
    ``done_key`` and ``log_prob_key``. On batches all three are read from the batch. In an env's
    ``_step``, keys under ``"next"`` are read from the step's output (without the prefix) and
    the log-prob from the step's input, where a ``ProbabilisticActor(return_log_prob=True)``
    writes it; when it is missing a ``ValueError`` says so (``"airl_f"``/``"airl_g"`` need no
    log-prob). ``"constant"`` = ``offset`` for every transition, without the discriminator (a
    control: what a survival bonus alone teaches on tasks that end when the robot falls).

    Logit normalization (``logit_normalization="rms"``, the logit-based rewards only): the logit
    is divided by its running root-mean-square and clipped to ``±logit_clip``
    (:func:`rms_normalized_logit`) before the reward function and the offset apply, so
    ``"airl_positive"`` with ``offset >= logit_clip`` never pays the student to end an episode.
    The running mean of ``logit²`` lives in ``logit_stats`` (a :class:`RunningMeanSquare`:
    checkpoint ``transform.logit_stats.state_dict()``), updated with weight ``logit_momentum`` by every batch the
    transform scores in training mode (call ``.eval()`` to freeze it); the first batch sets it.

    Args:
        discriminator: the shared discriminator.
        reward_type: see above.
        num_samples: Monte Carlo samples ``S`` (paper 100); ``None`` passes nothing (for
            discriminators without a Monte Carlo estimate, e.g. GAIL's MLP).
        temperature: overrides the discriminator's ``T`` if given.
        offset: constant added by ``"airl_positive"``, the whole reward of ``"constant"``.
        logit_normalization: ``"none"`` (the logit as it is) or ``"rms"`` (see above).
        logit_clip, logit_momentum: the ``"rms"`` bound and the running mean's update weight.
        observation_key, action_key: input keys (at time ``t``).
        reward_key: output key, written under ``"next"`` in batches (default ``"reward"``:
            the env reward is overwritten, so value estimators need no key change). Appended to an
            env (``TransformedEnv``) the default replaces the env's reward in every step too; to
            keep both, pass another key (e.g. ``"fm_reward"``) and point the value estimator's
            ``reward`` key at it (``gae.set_keys(reward="fm_reward")``).
        next_observation_key, done_key, log_prob_key: AIRL's extra inputs (defaults
            ``("next", "observation")``, ``("next", "terminated")`` and ``"action_log_prob"``,
            torchrl's ``ProbabilisticActor`` default); read only when needed.
        **distance_kwargs: forwarded to :meth:`FlowMatchingDiscriminator.distance`
            (``time_sampling``, ``noise_scale``, ``common_random_numbers``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl import FlowMatchingDiscriminator, FMRewardTransform
        >>> disc = FlowMatchingDiscriminator(4, 2, hidden_dim=32, num_layers=2)
        >>> relabel = FMRewardTransform(disc, num_samples=10)
        >>> rollout = TensorDict({"observation": torch.randn(5, 4), "action": torch.rand(5, 2)}, batch_size=[5])
        >>> relabel(rollout)["next", "reward"].shape  # on a batch: written under "next"
        torch.Size([5, 1])
        >>> beside = FMRewardTransform(disc, num_samples=10, reward_key="fm_reward")  # keep the env's reward
        >>> "fm_reward" in beside(rollout)["next"].keys()
        True
    """

    def __init__(
        self,
        discriminator: StateActionDiscriminator,
        *,
        reward_type: RewardType = "airl",
        num_samples: int | None = 100,
        temperature: float | None = None,
        offset: float = 20.0,
        logit_normalization: LogitNormalization = "none",
        logit_clip: float = 5.0,
        logit_momentum: float = 0.1,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        reward_key: NestedKey = "reward",
        next_observation_key: NestedKey = ("next", "observation"),
        done_key: NestedKey = ("next", "terminated"),
        log_prob_key: NestedKey = "action_log_prob",
        **distance_kwargs,
    ):
        known = (*REWARD_FUNCTIONS, "airl_positive", "constant", *COMPONENT_REWARDS)
        if reward_type not in known:
            raise ValueError(f"Unknown reward_type {reward_type!r}; expected one of {known}.")
        if reward_type in PROBABILITY_REWARDS and not discriminator.logit_is_probability:
            raise ValueError(
                f"reward_type {reward_type!r} needs D = σ(logit), but {type(discriminator).__name__}'s "
                "score is not a logit; use reward_type='wail' (the critic value)."
            )
        if reward_type in COMPONENT_REWARDS and not hasattr(discriminator, COMPONENT_REWARDS[reward_type][0]):
            raise ValueError(f"reward_type {reward_type!r} is AIRL's; {type(discriminator).__name__} has no f/g.")
        if num_samples is not None and int(num_samples) < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples}.")
        if temperature is not None and not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}.")
        if logit_normalization not in LOGIT_NORMALIZATIONS:
            raise ValueError(f"logit_normalization must be one of {LOGIT_NORMALIZATIONS}, got {logit_normalization!r}.")
        if not (0 < logit_clip < float("inf")):
            raise ValueError(f"logit_clip must be a finite number > 0, got {logit_clip}.")
        if not abs(float(offset)) < float("inf"):
            raise ValueError(f"offset must be finite, got {offset}.")
        unknown = set(distance_kwargs) - {"time_sampling", "noise_scale", "common_random_numbers"}
        if unknown & {"in_keys", "out_keys"}:  # torchrl's usual Transform keywords: say what this one takes
            raise ValueError(
                "FMRewardTransform reads (observation_key, action_key) and writes reward_key; pass those instead of "
                f"in_keys/out_keys, e.g. FMRewardTransform(disc, observation_key='obs', action_key='action', "
                f"reward_key='reward') (got {', '.join(f'{k}={distance_kwargs[k]!r}' for k in sorted(unknown))}).")
        if unknown:
            raise ValueError(f"Unknown FMRewardTransform arguments: {sorted(unknown)}; it takes observation_key, "
                             "action_key, reward_key and the distance options time_sampling, noise_scale, "
                             "common_random_numbers.")
        super().__init__(in_keys=[observation_key, action_key], out_keys=[reward_key])
        self.discriminator = discriminator
        self.reward_type = reward_type
        self.num_samples = None if num_samples is None else int(num_samples)
        self.temperature = temperature
        self.offset = float(offset)
        self.logit_normalization = logit_normalization
        self.logit_clip = float(logit_clip)
        self.logit_stats = RunningMeanSquare(logit_momentum)
        self.distance_kwargs = distance_kwargs
        names: tuple[str, ...]
        if reward_type == "constant":
            names = ()
        elif reward_type in COMPONENT_REWARDS:
            names = COMPONENT_REWARDS[reward_type][1]
        else:
            names = discriminator.transition_inputs
        keys = {"next_observation": next_observation_key, "done": done_key, "log_prob": log_prob_key}
        self.transition_keys: dict[str, NestedKey] = {name: keys[name] for name in names}

    @property
    def reward_key(self) -> NestedKey:
        return self.out_keys[0]

    @torch.no_grad()
    def reward(self, observation: torch.Tensor, action: torch.Tensor, **transition: torch.Tensor) -> torch.Tensor:
        """``r(s, a)`` of shape ``(*batch,)`` for raw observations/actions ``(*batch, d)``;
        ``transition``: the inputs named in ``transition_keys`` (AIRL: ``next_observation``
        ``(*batch, ds)``, ``done`` and ``log_prob`` ``(*batch[, 1])``)."""
        if self.reward_type == "constant":
            return torch.full(observation.shape[:-1], self.offset, dtype=torch.float32, device=observation.device)
        if self.reward_type in COMPONENT_REWARDS:
            component = getattr(self.discriminator, COMPONENT_REWARDS[self.reward_type][0])
            return component(observation, action, **transition)
        options = dict(self.distance_kwargs, **transition)
        if self.num_samples is not None:
            options["num_samples"] = self.num_samples
        if self.temperature is not None:
            options["temperature"] = self.temperature
        logit = self.normalize_logit(self.discriminator.logit(observation, action, **options))
        if self.reward_type == "airl_positive":
            return airl_reward(logit) + self.offset
        return REWARD_FUNCTIONS[self.reward_type](logit)

    @torch.no_grad()
    def normalize_logit(self, logit: torch.Tensor) -> torch.Tensor:
        """The logit per ``logit_normalization``; in training mode ``"rms"`` first folds this
        batch's mean of ``logit²`` into the running mean (the first batch sets it)."""
        if self.logit_normalization == "none" or logit.numel() == 0:
            return logit
        stats = self.logit_stats
        if self.training:
            stats.update(logit)
        mean_square = stats.mean_square if int(stats.batches) > 0 else logit.float().pow(2).mean()
        return rms_normalized_logit(logit, mean_square, self.logit_clip)

    def _reward_from(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase | None = None) -> torch.Tensor:
        """Reward ``(*batch, 1)``. ``next_tensordict`` (env steps): keys under ``"next"`` are
        read from it without the prefix; otherwise everything comes from ``tensordict``."""
        obs = get_key(tensordict, self.in_keys[0], "FMRewardTransform")
        act = get_key(tensordict, self.in_keys[1], "FMRewardTransform")
        transition = {}
        for name, key in self.transition_keys.items():
            source, inner = tensordict, key
            if next_tensordict is not None and isinstance(key, tuple) and key[0] == "next":
                source, inner = next_tensordict, key[1:] if len(key) > 2 else key[1]
            value = source.get(inner, None)
            if value is None:
                where = "the step's output" if source is next_tensordict else "the input tensordict"
                hint = (" In an env, the policy writes it before env.step: use a ProbabilisticActor with "
                        "return_log_prob=True, or reward_type='airl_f' / 'airl_g', which need no log-prob."
                        if name == "log_prob" else "")
                raise ValueError(
                    f"FMRewardTransform: {type(self.discriminator).__name__}'s reward {self.reward_type!r} needs "
                    f"{name} at key {inner!r}, not found in {where}.{hint} Change the key with "
                    f"{name}_key=... ."
                )
            transition[name] = value
        return self.reward(obs, act, **transition).unsqueeze(-1)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.reward_key, self._reward_from(tensordict, next_tensordict))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward_key = self.reward_key
        key = ("next", *reward_key) if isinstance(reward_key, tuple) else ("next", reward_key)
        tensordict.set(key, self._reward_from(tensordict))
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # the reward needs (s_t, a_t): everything happens in _step
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset

    def transform_reward_spec(self, reward_spec):
        parent = self.parent
        shape = (*parent.batch_size, 1) if parent is not None else (1,)
        device = reward_spec.device
        reward_spec[self.reward_key] = Unbounded(shape=shape, device=device, dtype=torch.float32)
        return reward_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(reward_type={self.reward_type!r}, num_samples={self.num_samples}, "
            f"logit_normalization={self.logit_normalization!r}, "
            f"keys={self.in_keys} -> {self.reward_key!r})"
        )
