"""How an FM policy scores an action, for the losses of
:mod:`torchrl_fmirl.baselines.fm_policy_losses`: the CNF log-density of Eq. 20–21
(:func:`flow_log_prob`, FM-PPO's importance ratio; exact trace or Hutchinson probes
:func:`rademacher_probes`) and the conditional flow-matching loss of a taken action
(:func:`cfm_losses`, FPO's ratio ``exp(L̂_old − L̂_θ)``).
"""
from __future__ import annotations

import math
from typing import Literal

import torch

from torchrl_fmirl._validation import check_last_dim
from torchrl_fmirl.baselines.action_models import FlowMatchingActionModel
from torchrl_fmirl.modules.flow_path import interpolate, target_velocity

TraceEstimator = Literal["hutchinson", "exact"]
CFMReduction = Literal["mean", "sum"]
_LOG_2PI = math.log(2 * math.pi)


def rademacher_probes(batch_shape, num_probes: int, action_dim: int, *, device=None) -> torch.Tensor:
    """Hutchinson probe vectors with i.i.d. ±1 entries, shape ``(*batch_shape, num_probes, action_dim)``."""
    if int(num_probes) < 1:
        raise ValueError(f"num_probes must be >= 1, got {num_probes}.")
    shape = (*batch_shape, int(num_probes), action_dim)
    return torch.randint(0, 2, shape, device=device).float().mul_(2).sub_(1)


def flow_log_prob(model: FlowMatchingActionModel, observation: torch.Tensor, action: torch.Tensor,
                  probes: torch.Tensor | None = None, *, create_graph: bool = False) -> torch.Tensor:
    """``log π_θ(a | s)`` of the FM policy by the instantaneous change of variables.

    Eq. 21: ``log π_θ(a | s) = log p_0(x_0) − ∫_0^1 tr(∂v_θ/∂x (x_t, s, t)) dt`` with ``x_1 = a``.
    The ODE is integrated backward from ``t = 1`` with the sampler's ``K = model.steps`` Euler
    steps (``x_{t−h} = x_t − h v_θ(x_t, s, t)``, ``h = 1/K``) and the integral by the same
    rectangle rule. The trace is Hutchinson's estimate ``mean_m εₘᵀ (∂v/∂x) εₘ`` with the given
    ``probes`` (one vector-Jacobian product per probe and step), or exact (``probes=None``:
    the ``da`` basis vectors).

    Args:
        model: the policy's model (normalizes ``observation`` itself).
        observation: RAW (model-input) observation ``(*B, ds)``.
        action: the UNCLIPPED action ``(*B, da)``.
        probes: ``(*B, M, da)``, e.g. :func:`rademacher_probes`; ``None`` for the exact trace.
        create_graph: keep the graph for ``∂/∂θ`` (the loss); ``False`` returns a detached
            value (the rollout's ``log π_old``), bit-identical to the ``True`` one.

    Returns:
        ``(*B,)``. Deterministic given ``probes``: the same parameters and probes give the
        same value, which makes FM-PPO's ratio exactly 1 before the first update.
    """
    check_last_dim(observation, model.observation_dim, "observation")
    check_last_dim(action, model.action_dim, "action")
    batch, da = action.shape[:-1], model.action_dim
    if observation.shape[:-1] != batch:
        raise ValueError(f"observation and action batch shapes differ: {tuple(observation.shape[:-1])} "
                         f"vs {tuple(batch)}.")
    if probes is None:
        probes = torch.eye(da, device=action.device).expand(*batch, da, da)
        scale = float(da)  # Σ_i e_iᵀ J e_i = tr J
    else:
        if probes.shape[:-2] != batch or probes.ndim != action.ndim + 1 or probes.shape[-1] != da:
            raise ValueError(f"probes must have shape (*batch, num_probes, {da}) = {(*batch, 'M', da)}, "
                             f"got {tuple(probes.shape)}.")
        scale = 1.0
    probes = probes.float()
    num_probes = probes.shape[-2]
    obs = model.normalize(observation.detach())
    obs_rep = obs.unsqueeze(-2).expand(*batch, num_probes, obs.shape[-1])
    steps = model.steps
    h = 1.0 / steps
    x = action.detach().float()
    integral = x.new_zeros(batch)
    with torch.enable_grad():
        for k in range(steps, 0, -1):
            x_rep = x.unsqueeze(-2).expand(*batch, num_probes, da)
            if not x_rep.requires_grad:
                x_rep = x_rep.clone().requires_grad_(True)
            t = x_rep.new_full((*batch, num_probes), k / steps)
            v_rep = model.velocity(x_rep, obs_rep, t)
            # always through the differentiable backward (create_graph=True): its kernels differ
            # from the plain backward's in the last bits, and the rollout's log π_old must equal
            # the loss's log π_θ bit for bit at unchanged θ; the graph is dropped below if unwanted
            (vjp,) = torch.autograd.grad(v_rep, x_rep, grad_outputs=probes, create_graph=True)
            trace = (vjp * probes).sum(-1).mean(-1) * scale  # Hutchinson: E[εᵀ J ε] = tr J
            v = v_rep[..., 0, :]  # the copies are identical; one drives the path
            if not create_graph:
                v, trace = v.detach(), trace.detach()
            x = x - h * v  # Eq. 19 backward in time
            integral = integral + h * trace
    log_p0 = -0.5 * (x.pow(2) + _LOG_2PI).sum(-1)  # x_0 ~ N(0, I)
    return log_p0 - integral  # Eq. 21


def cfm_losses(model: FlowMatchingActionModel, observation: torch.Tensor, action: torch.Tensor,
               noise: torch.Tensor, time: torch.Tensor, *, reduction: CFMReduction = "mean") -> torch.Tensor:
    """Per-draw conditional flow-matching losses of the taken action (FPO's ``ℓ_θ(ε, t)``).

    Eq. 38 at ``a_1 = a``: ``ℓ_θ(ε_i, t_i) = ‖v_θ(a_{t_i}, t_i, s) − (a − ε_i)‖²`` with
    ``a_{t} = (1 − t) ε + t a`` (the repository's path convention: noise at ``t = 0``).

    Args:
        observation: RAW (model-input) observation ``(*B, ds)``.
        action: unclipped action ``(*B, da)``.
        noise: ``ε`` ``(*B, N, da)``; time: ``t`` ``(*B, N)`` in ``[0, 1]``.
        reduction: over action dimensions, ``"mean"`` (FPO's reference code) or ``"sum"``
            (the squared norm of Eq. 38).

    Returns:
        ``(*B, N)``.
    """
    check_last_dim(observation, model.observation_dim, "observation")
    check_last_dim(action, model.action_dim, "action")
    batch = action.shape[:-1]
    if noise.shape[:-2] != batch or noise.ndim != action.ndim + 1 or noise.shape[-1] != model.action_dim:
        raise ValueError(f"noise must have shape (*batch, N, {model.action_dim}), got {tuple(noise.shape)} "
                         f"for batch {tuple(batch)}.")
    if time.shape != noise.shape[:-1]:
        raise ValueError(f"time must have shape {tuple(noise.shape[:-1])} (= noise without its last dim), "
                         f"got {tuple(time.shape)}.")
    if reduction not in ("mean", "sum"):
        raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}.")
    n = noise.shape[-2]
    obs = model.normalize(observation.detach()).unsqueeze(-2).expand(*batch, n, model.observation_dim)
    a1 = action.detach().float().unsqueeze(-2)
    eps = noise.float()
    v = model.velocity(interpolate(eps, a1, time.float()), obs, time.float())
    sq = (v - target_velocity(eps, a1)).pow(2)
    return sq.mean(-1) if reduction == "mean" else sq.sum(-1)
