"""The FM policy regularizer of Eq. 11, shared by the PPO loss and any other student loss."""
from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, cast

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_fmirl._validation import check_finite

Generator = Callable[[int], TensorDictBase]
RegularizerAction = Literal["mean", "sample"]
REGULARIZER_ACTIONS = ("mean", "sample")


def deterministic_action(dist: torch.distributions.Distribution) -> torch.Tensor:
    """The policy's deterministic action ``μ_π(s)``, differentiable: ``deterministic_sample``
    (torchrl distributions, e.g. TanhNormal), else the mode, else the mean."""
    for attr in ("deterministic_sample", "mode", "mean"):
        try:
            value = getattr(dist, attr)
        except (NotImplementedError, AttributeError):
            continue
        if value is not None:
            return value
    raise ValueError(f"Cannot take a deterministic action from {type(dist).__name__}.")


def fm_regularization(
    policy_action: torch.Tensor,
    generated_action: torch.Tensor,
    *,
    reduction: Literal["sum", "mean"] = "sum",
) -> torch.Tensor:
    """Second term of Eq. 11: ``E ‖μ_π(s_G) − a_G‖²`` (without β).

    ``reduction="sum"`` sums the squared error over action dimensions (the paper's norm);
    ``"mean"`` averages it (the authors' code's MSE). Both average over the batch.
    """
    if policy_action.shape != generated_action.shape:
        raise ValueError(
            f"policy action {tuple(policy_action.shape)} and generated action "
            f"{tuple(generated_action.shape)} shapes differ."
        )
    sq = (policy_action - generated_action.detach()).pow(2)
    if reduction == "sum":
        return sq.sum(-1).mean()
    if reduction == "mean":
        return sq.mean()
    raise ValueError(f"reduction must be 'sum' or 'mean', got {reduction!r}.")


def generated_pairs(
    tensordict: TensorDictBase,
    observation_key: NestedKey,
    action_key: NestedKey,
    generator: Generator | None,
    num_generated: int,
    generator_keys: tuple[NestedKey, NestedKey] = ("observation", "action"),
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(s_G, a_G)``: from ``tensordict`` if it holds the keys, else ``generator(num_generated)``
    (read at ``generator_keys``). Detached: the regularizer trains the policy only."""
    obs = tensordict.get(observation_key, None)
    act = tensordict.get(action_key, None)
    if obs is None or act is None:
        if generator is None:
            raise ValueError(
                f"No generated pairs: keys {observation_key!r}/{action_key!r} are not in the "
                "input and no generator was given."
            )
        with torch.no_grad():
            sample = generator(num_generated)
        obs, act = sample.get(generator_keys[0]), sample.get(generator_keys[1])
    obs, act = obs.detach(), act.detach()
    check_finite(obs, "generated observation")
    check_finite(act, "generated action")
    return obs, act


def regularizer_action(dist: torch.distributions.Distribution, action: RegularizerAction = "mean") -> torch.Tensor:
    """The student's action ``a_π`` in Eq. 11's ``‖a_π − a_G‖²``, differentiable:

    - ``"mean"``: the deterministic action ``μ_π(s_G)`` (:func:`deterministic_action`), as the
      authors' code does; the policy's log-std gets no gradient from the regularizer.
    - ``"sample"``: ``a_π ~ π(· | s_G)`` as Eq. 11 writes it, reparameterized (``rsample``), so
      the regularizer also shrinks the policy's spread towards the generated actions
      (``E‖a_π − a_G‖² = ‖μ − a_G‖² + tr Σ`` for a Gaussian).
    """
    if action == "mean":
        return deterministic_action(dist)
    if action == "sample":
        if not getattr(dist, "has_rsample", False):
            raise ValueError(f"fm action 'sample' needs a reparameterizable policy distribution; "
                             f"{type(dist).__name__} has no rsample.")
        return dist.rsample()
    raise ValueError(f"fm action must be one of {REGULARIZER_ACTIONS}, got {action!r}.")


def policy_deterministic_action(
    actor: TensorDictModuleBase,
    observation: torch.Tensor,
    observation_key: NestedKey,
    params: TensorDictBase | None = None,
    action: RegularizerAction = "mean",
) -> torch.Tensor:
    """The regularizer's action (:func:`regularizer_action`; ``"mean"``: ``μ_π(s)``) of a
    probabilistic actor (``get_dist``) for a batch of observations, using ``params``
    (functional losses) when given."""
    td = TensorDict({observation_key: observation}, batch_size=observation.shape[:-1])
    ctx = params.to_module(actor) if params is not None else contextlib.nullcontext()
    with ctx:
        dist = actor.get_dist(td)  # type: ignore[operator]  # a probabilistic actor's (not on the base class)
    return regularizer_action(dist, action)


def actor_fm_regularization(
    actor: TensorDictModuleBase,
    tensordict: TensorDictBase,
    *,
    observation_key: NestedKey,
    generated_observation_key: NestedKey,
    generated_action_key: NestedKey,
    generator: Generator | None,
    num_generated: int,
    generator_keys: tuple[NestedKey, NestedKey] = ("observation", "action"),
    reduction: Literal["sum", "mean"] = "sum",
    params: TensorDictBase | None = None,
    action: RegularizerAction = "mean",
) -> torch.Tensor:
    """Eq. 11's second term ``E ‖a_π − a_G‖²`` (without β) for any probabilistic actor:
    the pairs from ``tensordict`` or ``generator`` (:func:`generated_pairs`), ``a_π`` the mean
    or a reparameterized sample (``action``, :func:`regularizer_action`) with ``params``. The
    one implementation behind :class:`FMRegularizedPPOLoss` and :class:`FMRegularizedSACLoss`."""
    obs, act = generated_pairs(
        tensordict, generated_observation_key, generated_action_key, generator, num_generated, generator_keys
    )
    a_pi = policy_deterministic_action(actor, obs, observation_key, params, action)
    return fm_regularization(a_pi, act, reduction=reduction)


@dataclass
class FMRegularizerKeys:
    """The regularizer's keys, mixed into a loss's ``_AcceptedKeys``.

    Attributes:
        observation: actor input key the generated state is fed under. Defaults to
            ``"observation"``.
        generated_observation: defaults to ``("generated", "observation")``.
        generated_action: defaults to ``("generated", "action")``.
    """

    observation: NestedKey = "observation"
    generated_observation: NestedKey = ("generated", "observation")
    generated_action: NestedKey = ("generated", "action")


class FMRegularizerMixin:
    """Adds ``loss_fm_regularization = β · E ‖μ_π(s_G) − a_G‖²`` (Eq. 11) to a torchrl actor
    loss (``class L(FMRegularizerMixin, ClipPPOLoss)``, ``... SACLoss``): the subclass's
    ``_AcceptedKeys`` adds :class:`FMRegularizerKeys` to the base loss's keys; its ``__init__``
    calls :meth:`_init_fm_regularizer` after the base loss's. With ``fm_coeff = 0`` every base
    output is unchanged and the generator is not called."""

    _schedulable_buffers = frozenset({"fm_coeff"})

    if TYPE_CHECKING:  # provided by the torchrl loss this is mixed into (not in __annotations__ at run time)
        fm_coeff: torch.Tensor  # the buffer registered by _init_fm_regularizer
        tensor_keys: Any
        actor_network: TensorDictModuleBase
        actor_network_params: TensorDictBase | None
        register_coeff_buffer: Callable[[str, float], None]

    def _init_fm_regularizer(self, fm_coeff: float, generator: Generator | None, num_generated: int,
                             fm_reduction: Literal["sum", "mean"], generator_keys: tuple[NestedKey, NestedKey],
                             fm_action: RegularizerAction = "mean") -> None:
        if fm_coeff < 0:
            raise ValueError(f"fm_coeff must be >= 0, got {fm_coeff}.")
        if int(num_generated) < 1:
            raise ValueError(f"num_generated must be >= 1, got {num_generated}.")
        if fm_reduction not in ("sum", "mean"):
            raise ValueError(f"fm_reduction must be 'sum' or 'mean', got {fm_reduction!r}.")
        if fm_action not in REGULARIZER_ACTIONS:
            raise ValueError(f"fm_action must be one of {REGULARIZER_ACTIONS}, got {fm_action!r}.")
        self.register_coeff_buffer("fm_coeff", float(fm_coeff))
        self.fm_action = fm_action
        self.generator = generator
        self.num_generated = int(num_generated)
        self.fm_reduction = fm_reduction
        self.generator_keys = tuple(generator_keys)

    @property
    def out_keys(self):
        return [*super().out_keys, "loss_fm_regularization"]

    @out_keys.setter
    def out_keys(self, values):
        self._out_keys = values

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td_out = super().forward(tensordict)  # type: ignore[misc]  # the loss class after this mixin
        if float(self.fm_coeff) == 0.0:
            td_out.set("loss_fm_regularization", torch.zeros((), device=self.fm_coeff.device))
            return td_out
        td_out.set("loss_fm_regularization", self.fm_coeff * self.regularization(tensordict))
        return td_out

    def regularization(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``E ‖a_π − a_G‖²`` (Eq. 11's second term, without β; ``a_π`` per ``fm_action``)."""
        k = self.tensor_keys
        return actor_fm_regularization(
            self.actor_network, tensordict, observation_key=k.observation,
            generated_observation_key=k.generated_observation, generated_action_key=k.generated_action,
            generator=self.generator, num_generated=self.num_generated,
            generator_keys=self.generator_keys,  # type: ignore[arg-type]  # the pair, as a tuple() of unknown length
            reduction=self.fm_reduction,
            params=self.actor_network_params if getattr(self, "functional", True) else None,
            action=self.fm_action,
        )


class GeneratedPairPool:
    """A generator callable for :class:`FMRegularizedPPOLoss` that serves random subsets of a
    pool of generated pairs, regenerated by :meth:`refresh` (e.g. once per training
    iteration, after the discriminator update).

    Drawing ``num_generated`` fresh pairs for every PPO minibatch (the authors' code) costs one
    full ODE solve per minibatch although the generator does not change within an iteration;
    a pool solved once, in one batched pass, gives pairs from the same distribution at a
    fraction of the cost.

    With ``refresh_fraction < 1`` a refresh regenerates only that share of the pool, the oldest
    rows (a ring), so each pair serves ``1 / refresh_fraction`` refreshes and a refresh costs that
    share of a full solve. The pairs then come from the last few teachers instead of the current
    one only: not the same draws, so it is a setting, not a speed switch. The pool then carries
    over from one iteration to the next; :meth:`state_dict` holds it for an exact resume.

    Args:
        sample_fn: ``num -> TensorDict``, e.g. ``functools.partial(disc.sample, steps=40)``.
        size: pairs in the pool.
        refresh_fraction: the share of the pool a :meth:`refresh` regenerates, in ``(0, 1]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl.objectives import GeneratedPairPool
        >>> solve = lambda n: TensorDict({"observation": torch.randn(n, 3), "action": torch.rand(n, 2)}, [n])
        >>> pool = GeneratedPairPool(solve, 8, refresh_fraction=0.25)
        >>> pool(4).shape  # the first draw solves the whole pool
        torch.Size([4])
        >>> first = pool.pairs["observation"].clone()
        >>> _ = pool.refresh()  # then each refresh replaces the oldest 2 rows
        >>> (pool.pairs["observation"] != first).any(-1).tolist()
        [True, True, False, False, False, False, False, False]
    """

    def __init__(self, sample_fn: Generator, size: int, refresh_fraction: float = 1.0):
        if int(size) < 1:
            raise ValueError(f"size must be >= 1, got {size}.")
        refresh_fraction = float(refresh_fraction)
        if not 0.0 < refresh_fraction <= 1.0:
            raise ValueError(f"refresh_fraction must be in (0, 1], got {refresh_fraction}.")
        self.sample_fn = sample_fn
        self.size = int(size)
        self.refresh_fraction = refresh_fraction
        # rows per partial refresh: at least one, rounded up so 1 / fraction refreshes renew the pool
        self.refresh_rows = min(self.size, max(1, math.ceil(refresh_fraction * self.size)))
        self._pool: TensorDictBase | None = None
        self._cursor = 0  # the oldest row: where the next partial refresh writes

    @torch.no_grad()
    def refresh(self) -> TensorDictBase:
        """Regenerate the pool (``size`` pairs, one batched solve) or, with ``refresh_fraction < 1``
        and a pool already there, its ``refresh_rows`` oldest rows; return it."""
        if self._pool is None or self.refresh_rows >= self.size:
            self._pool, self._cursor = self.sample_fn(self.size), 0
            return self._pool
        rows = (self._cursor + torch.arange(self.refresh_rows, device=self._pool.device)) % self.size
        self._pool[rows] = self.sample_fn(self.refresh_rows)
        self._cursor = (self._cursor + self.refresh_rows) % self.size
        return self._pool

    @property
    def pairs(self) -> TensorDictBase | None:
        """The current pool: ``None`` before the first :meth:`refresh` or draw."""
        return self._pool

    def state_dict(self) -> dict:
        """What the next iterations depend on: the pool and its ring position when refreshes are
        partial (the pool outlives an iteration); empty otherwise (each iteration solves anew)."""
        if self.refresh_rows >= self.size or self._pool is None:
            return {}
        return {"pairs": self._pool.flatten_keys(".").to_dict(), "cursor": self._cursor}

    def load_state_dict(self, state: dict) -> None:
        if not state:
            return
        rows = next(iter(state["pairs"].values())).shape[0]
        if rows != self.size:
            raise ValueError(f"GeneratedPairPool.load_state_dict: the saved pool holds {rows} pairs, "
                             f"this pool {self.size}")
        self._pool = TensorDict(state["pairs"], batch_size=[rows]).unflatten_keys(".")
        self._cursor = int(state["cursor"])

    def indices(self, num: int) -> torch.Tensor:
        """The pool rows of one draw of ``num`` pairs (generating the pool first if there is none):
        the draw :meth:`__call__` serves, for a caller that indexes the pool's tensors itself."""
        if self._pool is None:
            self.refresh()
        pool = cast(TensorDictBase, self._pool)
        return torch.randint(pool.shape[0], (num,), device=pool.device)

    def __call__(self, num: int) -> TensorDictBase:
        idx = self.indices(num)
        return cast(TensorDictBase, self._pool)[idx]
