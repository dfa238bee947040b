"""``FMRewardTransform``: relabels transitions with the FM-IRL reward (Eq. 6/33), or the reward
of any adversarial baseline's discriminator (GAIL, DRAIL, AIRL, WAIL, VAIL)."""
from __future__ import annotations

from typing import Callable, Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch.nn import functional as F
from torchrl.data.tensor_specs import Unbounded
from torchrl.envs.transforms import Transform

from torchrl_fmirl._validation import get_key
from torchrl_fmirl.modules.base import StateActionDiscriminator
from torchrl_fmirl.modules.discriminator import FlowMatchingDiscriminator  # noqa: F401

RewardType = Literal["airl", "gail", "airl_positive", "raw", "wail", "airl_f", "airl_g"]


def airl_reward(logit: torch.Tensor) -> torch.Tensor:
    """Eq. 6/33: ``log D − log(1 − D)`` with ``D = σ(logit)`` is exactly the logit."""
    return logit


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
    log-prob).

    Args:
        discriminator: the shared discriminator.
        reward_type: see above.
        num_samples: Monte Carlo samples ``S`` (paper 100); ``None`` passes nothing (for
            discriminators without a Monte Carlo estimate, e.g. GAIL's MLP).
        temperature: overrides the discriminator's ``T`` if given.
        offset: constant added by ``"airl_positive"``.
        observation_key, action_key: input keys (at time ``t``).
        reward_key: output key, written under ``"next"`` in batches (default ``"reward"``:
            the env reward is overwritten, so value estimators need no key change).
        next_observation_key, done_key, log_prob_key: AIRL's extra inputs (defaults
            ``("next", "observation")``, ``("next", "terminated")`` and ``"action_log_prob"``,
            torchrl's ``ProbabilisticActor`` default); read only when needed.
        **distance_kwargs: forwarded to :meth:`FlowMatchingDiscriminator.distance`
            (``time_sampling``, ``noise_scale``, ``common_random_numbers``).
    """

    def __init__(
        self,
        discriminator: StateActionDiscriminator,
        *,
        reward_type: RewardType = "airl",
        num_samples: int | None = 100,
        temperature: float | None = None,
        offset: float = 20.0,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        reward_key: NestedKey = "reward",
        next_observation_key: NestedKey = ("next", "observation"),
        done_key: NestedKey = ("next", "terminated"),
        log_prob_key: NestedKey = "action_log_prob",
        **distance_kwargs,
    ):
        known = (*REWARD_FUNCTIONS, "airl_positive", *COMPONENT_REWARDS)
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
        unknown = set(distance_kwargs) - {"time_sampling", "noise_scale", "common_random_numbers"}
        if unknown:
            raise ValueError(f"Unknown FMRewardTransform arguments: {sorted(unknown)}.")
        super().__init__(in_keys=[observation_key, action_key], out_keys=[reward_key])
        self.discriminator = discriminator
        self.reward_type = reward_type
        self.num_samples = None if num_samples is None else int(num_samples)
        self.temperature = temperature
        self.offset = float(offset)
        self.distance_kwargs = distance_kwargs
        names = COMPONENT_REWARDS[reward_type][1] if reward_type in COMPONENT_REWARDS else discriminator.transition_inputs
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
        if self.reward_type in COMPONENT_REWARDS:
            return getattr(self.discriminator, COMPONENT_REWARDS[self.reward_type][0])(observation, action, **transition)
        options = dict(self.distance_kwargs, **transition)
        if self.num_samples is not None:
            options["num_samples"] = self.num_samples
        if self.temperature is not None:
            options["temperature"] = self.temperature
        logit = self.discriminator.logit(observation, action, **options)
        if self.reward_type == "airl_positive":
            return airl_reward(logit) + self.offset
        return REWARD_FUNCTIONS[self.reward_type](logit)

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
            f"keys={self.in_keys} -> {self.reward_key!r})"
        )
