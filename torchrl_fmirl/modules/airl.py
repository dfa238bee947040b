"""AIRL's discriminator (Fu et al., 2018): ``f(s, a, s′) = g(s, a) + γ h(s′) − h(s)`` and
``D = exp f / (exp f + π(a | s))``, i.e. ``logit = f − log π(a | s)``."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torchrl.modules import MLP

from torchrl_fmirl._validation import check_finite, check_last_dim
from torchrl_fmirl.modules.base import StateActionDiscriminator


class AIRLDiscriminator(StateActionDiscriminator):
    """AIRL's structured discriminator (Eq. 45 of the paper's Appendix G)::

        f(s, a, s′) = g(s, a) + γ · h(s′) · (1 − done) − h(s)
        D(s, a, s′) = exp f / (exp f + π(a | s))   ⇔   logit = f − log π(a | s)

    ``g`` (the reward approximator; ``g(s)`` with ``state_only=True``, the disentangled form
    of Fu et al.) and ``h`` (the shaping potential) are MLPs over the normalized inputs; ``s′``
    is normalized with the same observation statistics. ``done`` masks ``h(s′)`` at terminal
    transitions (use ``terminated``, not time-limit truncation: a truncated ``s′`` is a real
    state). ``log π(a | s)`` is the current policy's log-probability of the action (the
    collector's ``"action_log_prob"`` for agent data, the actor's log-prob of the expert
    action for demonstrations, see :func:`torchrl_fmirl.training.components.policy_log_prob`).

    Because the logit needs ``(s′, done, log π)`` besides ``(s, a)``, :meth:`logit` takes them
    as keyword arguments (``transition_inputs``) and raises a ``ValueError`` when any is
    missing. Rewards (:class:`~torchrl_fmirl.transforms.FMRewardTransform`): ``"airl"`` =
    ``log D − log(1 − D)`` = the logit = ``f − log π`` (Fu et al.'s entropy-regularized
    reward); ``"airl_f"`` = ``f`` (no log-prob needed); ``"airl_g"`` = ``g`` (the recovered
    reward the paper names, no ``s′`` needed).

    Shapes: ``observation``/``next_observation`` ``(*B, ds)``, ``action`` ``(*B, da)``,
    ``done`` and ``log_prob`` ``(*B,)`` or ``(*B, 1)``; every output ``(*B,)``.

    Args:
        observation_dim, action_dim: input sizes.
        gamma: the discount ``γ`` of the shaping term; use the RL discount (``ppo.gamma``).
            A buffer, so checkpoints carry it.
        state_only: ``g(s)`` instead of ``g(s, a)``.
        hidden_sizes: widths of ``g``'s MLP (default 2 × 256).
        shaping_hidden_sizes: widths of ``h``'s MLP (``None``: ``hidden_sizes``).
        activation: hidden activation class.
        **kwargs: normalization and action-bound options of :class:`StateActionDiscriminator`.

    Examples:
        >>> import torch
        >>> from torchrl_fmirl import AIRLDiscriminator
        >>> disc = AIRLDiscriminator(4, 2, hidden_sizes=(32,), gamma=0.99)
        >>> obs, act, next_obs = torch.randn(6, 4), torch.rand(6, 2), torch.randn(6, 4)
        >>> done, log_prob = torch.zeros(6, 1, dtype=torch.bool), torch.zeros(6)
        >>> disc.logit(obs, act, next_observation=next_obs, done=done, log_prob=log_prob).shape  # f − log π
        torch.Size([6])
    """

    transition_inputs = ("next_observation", "done", "log_prob")

    # buffers (registered in __init__), declared for the type checker
    gamma: torch.Tensor

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        gamma: float = 0.99,
        state_only: bool = False,
        hidden_sizes: Sequence[int] = (256, 256),
        shaping_hidden_sizes: Sequence[int] | None = None,
        activation: type[nn.Module] = nn.Tanh,
        **kwargs,
    ):
        super().__init__(observation_dim, action_dim, **kwargs)
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}.")
        self.state_only = bool(state_only)
        self.g_net = MLP(
            in_features=observation_dim if state_only else observation_dim + action_dim, out_features=1,
            num_cells=list(hidden_sizes), activation_class=activation,
        )
        self.h_net = MLP(
            in_features=observation_dim, out_features=1,
            num_cells=list(hidden_sizes if shaping_hidden_sizes is None else shaping_hidden_sizes),
            activation_class=activation,
        )
        self.register_buffer("gamma", torch.tensor(float(gamma)))

    # ------------------------------------------------------------------ model space
    def g_normalized(self, x: torch.Tensor) -> torch.Tensor:
        """``g`` on the joint model-space ``x`` ``(*B, ds + da)`` → ``(*B,)``."""
        return self.g_net(self.split(x)[0] if self.state_only else x).squeeze(-1)

    def h_normalized(self, state: torch.Tensor) -> torch.Tensor:
        """``h`` on a model-space state ``(*B, ds)`` → ``(*B,)``."""
        return self.h_net(state).squeeze(-1)

    def f_normalized(self, x: torch.Tensor, next_state: torch.Tensor, not_done: torch.Tensor) -> torch.Tensor:
        """``f`` on model-space inputs; ``not_done`` ``(*B,)`` is ``1 − done``."""
        # Eq. 45: f = g(s, a) + γ h(s′) − h(s), h(s′) masked at terminal transitions
        return (self.g_normalized(x) + self.gamma * not_done * self.h_normalized(next_state)
                - self.h_normalized(self.split(x)[0]))

    # ------------------------------------------------------------------ raw inputs
    def g(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The reward approximator ``g(s, a)`` (``g(s)`` if ``state_only``), ``(*B,)``."""
        self.check_inputs(observation, action)
        return self.g_normalized(self.normalize(observation, action))

    def h(self, observation: torch.Tensor) -> torch.Tensor:
        """The shaping potential ``h(s)``, ``(*B,)``."""
        check_last_dim(observation, self.observation_dim, "observation")
        check_finite(observation, "observation")
        return self.h_normalized(self.normalize_observation(observation))

    def f(
        self, observation: torch.Tensor, action: torch.Tensor, next_observation: torch.Tensor, done: torch.Tensor
    ) -> torch.Tensor:
        """``f(s, a, s′) = g(s, a) + γ h(s′)(1 − done) − h(s)``, ``(*B,)``."""
        self.check_inputs(observation, action)
        batch = observation.shape[:-1]
        if next_observation.shape != observation.shape:
            raise ValueError(
                f"next_observation must have the observation's shape {tuple(observation.shape)}, "
                f"got {tuple(next_observation.shape)}."
            )
        check_finite(next_observation, "next_observation")
        done = _per_transition(done, batch, "done")
        if done.numel() and not ((done == 0) | (done == 1)).all():
            raise ValueError("done must be boolean or hold only 0/1 values.")
        return self.f_normalized(
            self.normalize(observation, action), self.normalize_observation(next_observation), 1.0 - done.float()
        )

    def airl_logit(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        next_observation: torch.Tensor,
        done: torch.Tensor,
        log_prob: torch.Tensor,
    ) -> torch.Tensor:
        """``logit = f(s, a, s′) − log π(a | s)``, ``(*B,)``; ``D = σ(logit)``."""
        log_prob = _per_transition(log_prob, observation.shape[:-1], "log_prob")
        check_finite(log_prob, "log_prob")
        # Eq. 45: D = exp f / (exp f + π(a|s)) ⇔ logit D = f − log π(a|s)
        return self.f(observation, action, next_observation, done) - log_prob.float()

    def logit(  # type: ignore[override]  # its own options, passed by name (transition_inputs)
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        next_observation: torch.Tensor | None = None,
        done: torch.Tensor | None = None,
        log_prob: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The shared interface's logit: :meth:`airl_logit`; all inputs are required."""
        missing = [n for n, v in (("next_observation", next_observation), ("done", done), ("log_prob", log_prob))
                   if v is None]
        if missing:
            raise ValueError(
                f"AIRLDiscriminator.logit needs {missing}: its logit is f(s, a, s′) − log π(a | s). Pass "
                "next_observation, done and the policy's log_prob (or use g()/f() for rewards without them)."
            )
        return self.airl_logit(observation, action, next_observation, done, log_prob)  # type: ignore[arg-type]


def _per_transition(value: torch.Tensor, batch: torch.Size, name: str) -> torch.Tensor:
    """Accept ``(*B,)`` or ``(*B, 1)`` per-transition values; return ``(*B,)``."""
    value = torch.as_tensor(value)
    if value.shape == (*batch, 1):
        value = value.squeeze(-1)
    if value.shape != batch:
        raise ValueError(f"{name} must have shape {tuple(batch)} or {(*batch, 1)}, got {tuple(value.shape)}.")
    return value
