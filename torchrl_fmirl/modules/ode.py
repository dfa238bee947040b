"""Fixed-step ODE solvers for sampling from a conditional vector field (Eq. 4 / Eq. 11's G_θ)."""
from __future__ import annotations

from typing import Callable, Literal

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
