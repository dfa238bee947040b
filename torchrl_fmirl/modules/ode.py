"""Fixed-step ODE solvers for sampling from a conditional vector field (Eq. 4 / Eq. 11's G_θ)."""
from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import torch

Solver = Literal["euler", "midpoint"]
VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def integrate(
    velocity: VelocityFn,
    x0: torch.Tensor,
    *,
    steps: int = 100,
    solver: Solver = "euler",
) -> torch.Tensor:
    """Integrate ``dx/dt = velocity(x, t)`` from ``t = 0`` to ``t = 1``.

    Eq. 4: ``x_1 = x_0 + ∫_0^1 v(x_t, t) dt``, discretised with ``steps`` equal steps.

    Args:
        velocity: callable ``(x (N, D), t (N,)) -> (N, D)``.
        x0: start points, shape ``(N, D)``.
        steps: number of steps (``fm_num_steps``).
        solver: ``"euler"`` (one evaluation per step) or ``"midpoint"`` (two, second order).
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}.")
    if solver not in ("euler", "midpoint"):
        raise ValueError(f"Unknown solver {solver!r}; expected 'euler' or 'midpoint'.")
    dt = 1.0 / steps
    x = x0
    t = x0.new_zeros(x0.shape[:-1])
    for _ in range(steps):
        if solver == "euler":
            x = x + dt * velocity(x, t)
        else:
            x_mid = x + 0.5 * dt * velocity(x, t)
            x = x + dt * velocity(x_mid, t + 0.5 * dt)
        t = t + dt
    return x


def evaluation_times(steps: int, solver: Solver = "euler", *, device=None) -> torch.Tensor:
    """The times at which :func:`integrate` evaluates the velocity, in call order: ``(steps,)``
    for Euler, ``(2 steps,)`` for the midpoint rule (``t`` and ``t + dt / 2`` per step).

    They are built with :func:`integrate`'s own float operations (a running sum of ``dt``, not
    ``k dt``), so they equal its ``t`` bit for bit and anything precomputed from them (the
    field's time embedding, :func:`integrate_indexed`) is what each step would compute."""
    _check(steps, solver)
    dt = 1.0 / steps
    t = torch.zeros(1, device=device)
    times = []
    for _ in range(steps):
        times.append(t)
        if solver == "midpoint":
            times.append(t + 0.5 * dt)
        t = t + dt
    return torch.cat(times)


def integrate_indexed(
    velocity: Callable[[torch.Tensor, int], torch.Tensor],
    x0: torch.Tensor,
    *,
    steps: int = 100,
    solver: Solver = "euler",
) -> torch.Tensor:
    """:func:`integrate` for a velocity that is told which evaluation it is (``velocity(x, k)``,
    ``k`` indexing :func:`evaluation_times`) instead of the time, so the per-time work can be
    done once for the whole solve. The state is one buffer updated in place (no autograd); the
    result equals :func:`integrate`'s up to float rounding (``x + dt v`` is a fused add)."""
    _check(steps, solver)
    dt = 1.0 / steps
    x = x0.clone()
    k = 0
    for _ in range(steps):
        if solver == "euler":
            x.add_(velocity(x, k), alpha=dt)
            k += 1
        else:
            x_mid = torch.add(x, velocity(x, k), alpha=0.5 * dt)
            x.add_(velocity(x_mid, k + 1), alpha=dt)
            k += 2
    return x


def _check(steps: int, solver: str) -> None:
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}.")
    if solver not in ("euler", "midpoint"):
        raise ValueError(f"Unknown solver {solver!r}; expected 'euler' or 'midpoint'.")
