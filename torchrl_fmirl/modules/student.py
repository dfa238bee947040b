"""The FM-IRL student (E.1.4): a diagonal Gaussian MLP actor with one state-independent
learnable log-std, and an MLP value network."""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator


def make_student(
    observation_dim: int,
    action_dim: int,
    *,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.Tanh,
    log_std_init: float = 0.0,
    action_spec: TensorSpec | None = None,
    tanh_squash: bool = False,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> tuple[ProbabilisticActor, ValueOperator]:
    """Build the student actor and critic.

    The actor maps ``observation_key`` ``(*batch, observation_dim)`` to ``loc`` (an MLP) and
    ``scale = exp(log_std)``, ONE learnable vector of size ``action_dim`` initialised to
    ``log_std_init`` (0 in the paper), shared by all states (torchrl's
    ``AddStateIndependentNormalScale``). It samples ``action_key`` from a diagonal Gaussian
    (``IndependentNormal``; ``tanh_squash=True`` uses ``TanhNormal`` within ``action_spec``)
    and writes ``action_log_prob``. Its deterministic action (``ExplorationType.DETERMINISTIC``)
    is ``loc``. The critic maps the observation to ``state_value`` ``(*batch, 1)``.

    Returns:
        ``(actor, critic)``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl import make_student
        >>> actor, critic = make_student(4, 2, hidden_sizes=(16,))
        >>> td = actor(TensorDict({"observation": torch.randn(6, 4)}, batch_size=[6]))
        >>> sorted(td.keys())
        ['action', 'action_log_prob', 'loc', 'observation', 'scale']
        >>> critic(td)["state_value"].shape
        torch.Size([6, 1])
    """
    if observation_dim < 1 or action_dim < 1:
        raise ValueError(f"observation_dim and action_dim must be positive, got {observation_dim}, {action_dim}.")
    if log_std_init != log_std_init:  # NaN
        raise ValueError("log_std_init must be a number.")
    body = MLP(
        in_features=observation_dim, out_features=action_dim,
        num_cells=list(hidden_sizes), activation_class=activation,
    )
    head = AddStateIndependentNormalScale(action_dim, scale_mapping="exp", init_value=log_std_init)
    loc_scale = TensorDictModule(
        nn.Sequential(body, head), in_keys=[observation_key], out_keys=["loc", "scale"]
    )
    dist_kwargs = {}
    if tanh_squash:
        if action_spec is None:
            raise ValueError("tanh_squash=True needs an action_spec for the bounds.")
        dist_kwargs = {"low": action_spec.space.low, "high": action_spec.space.high}
    actor = ProbabilisticActor(
        loc_scale,
        in_keys=["loc", "scale"],
        out_keys=[action_key],
        spec=action_spec,
        distribution_class=TanhNormal if tanh_squash else IndependentNormal,
        distribution_kwargs=dist_kwargs,
        return_log_prob=True,
    )
    critic = ValueOperator(
        MLP(in_features=observation_dim, out_features=1, num_cells=list(hidden_sizes), activation_class=activation),
        in_keys=[observation_key],
    )
    return actor, critic


def student_mean_and_scale(actor: nn.Module) -> nn.Sequential | None:
    """The ``nn.Sequential(mean network, AddStateIndependentNormalScale)`` of a :func:`make_student`
    actor, mapping its input to ``(loc, scale)`` (shares parameters with ``actor``); ``None`` for
    an actor without one."""
    for module in actor.modules():
        if isinstance(module, nn.Sequential) and len(module) == 2 and isinstance(
            module[1], AddStateIndependentNormalScale
        ):
            return module
    return None


def student_mean_network(actor: ProbabilisticActor) -> nn.Module:
    """The plain ``nn.Module`` mapping the actor's input to the Gaussian mean (the
    deterministic action), e.g. for export; shares parameters with ``actor``."""
    pair = student_mean_and_scale(actor)
    if pair is None:
        raise ValueError("actor was not built by make_student: no (mean network, log-std) pair found.")
    return pair[0]


def plain_gaussian_student(actor: nn.Module) -> str | None:
    """``None`` when ``actor`` is :func:`make_student`'s Gaussian (a mean network with a
    state-independent scale under ``IndependentNormal`` without ``tanh_loc``): the policy the
    hand-fused collection and PPO code compute on plain tensors; else the reason it is not."""
    if student_mean_and_scale(actor) is None:
        return "the actor is not make_student's (MLP mean + state-independent scale)"
    modules = getattr(actor, "module", None)
    prob = modules[-1] if isinstance(modules, (nn.Sequential, nn.ModuleList)) and len(modules) else None
    if getattr(prob, "distribution_class", None) is not IndependentNormal or \
            getattr(prob, "distribution_kwargs", {}).get("tanh_loc", False):
        return "the actor's distribution is not IndependentNormal without tanh_loc"
    return None


LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


def gaussian_log_prob(action: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor,
                      log_scale: torch.Tensor | None = None) -> torch.Tensor:
    """``log N(action; loc, scale)`` summed over the last dimension: ``IndependentNormal``'s
    ``log_prob`` written out for plain tensors (``log_scale``: ``scale.log()`` when the caller has it)."""
    if log_scale is None:
        log_scale = scale.log()
    return (-((action - loc) ** 2) / (2 * scale.pow(2)) - log_scale - LOG_SQRT_2PI).sum(-1)
