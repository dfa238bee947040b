"""The straight-line (optimal-transport) probability path of FM-IRL and its time samplers.

Small, stateless pieces: the path itself (Eq. 25/28), its target velocity (Eq. 26/29) and the
schemes that draw the flow times ``t`` for the Monte Carlo estimate of Eq. 31.
"""
from __future__ import annotations

from typing import Literal

import torch

TimeSampling = Literal["stratified", "antithetic", "uniform"]
TIME_SAMPLING_SCHEMES: tuple[str, ...] = ("stratified", "antithetic", "uniform")


def interpolate(x0: torch.Tensor, x1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Point on the straight path between noise and data.

    Eq. 25/28: ``x_t = (1 - t) * x0 + t * x1``.

    Args:
        x0: noise, shape ``(*batch, D)``.
        x1: data, shape broadcastable to ``(*batch, D)``.
        t: flow times, shape ``(*batch,)``.
    """
    t = t.unsqueeze(-1)
    return (1.0 - t) * x0 + t * x1


def target_velocity(x0: torch.Tensor, x1: torch.Tensor) -> torch.Tensor:
    """Conditional target velocity of the straight path, constant in t.

    Eq. 26/29: ``u_t(x_t | x1) = x1 - x0``.
    """
    return x1 - x0


def sample_times(
    shape: tuple[int, int],
    scheme: TimeSampling = "stratified",
    *,
    jitter: float = 1.0,
    grid_size: int = 100,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Flow times for ``N`` points with ``S`` Monte Carlo samples each, shape ``(N, S)``.

    Schemes:

    - ``"uniform"``: i.i.d. ``t ~ U[0, 1]``.
    - ``"stratified"`` (the paper, E.1.2): sample ``i`` of ``S`` lies in the stratum
      ``[i/S, (i+1)/S)``, at the stratum's centre plus ``jitter`` times a uniform offset
      (``jitter=1`` fills the stratum, ``jitter=0`` is the fixed midpoint grid). With
      ``S = 1`` and ``jitter = 1`` this is uniform.
    - ``"antithetic"`` (the authors' code): times on the midpoints of a ``grid_size``-step
      grid, drawn in mirrored pairs ``(t, 1 - t)``. Pairs are adjacent in the flattened
      ``(N * S)`` order, so they fall within a point when ``S`` is even and across
      neighbouring points when ``S = 1``.
    """
    n, s = shape
    if n < 0 or s < 1:
        raise ValueError(f"sample_times needs N >= 0 and S >= 1, got shape {shape}.")
    if scheme == "uniform":
        return torch.rand(n, s, generator=generator, device=device, dtype=dtype)
    if scheme == "stratified":
        if not 0.0 <= jitter <= 1.0:
            raise ValueError(f"jitter must lie in [0, 1], got {jitter}.")
        offsets = torch.rand(n, s, generator=generator, device=device, dtype=dtype) - 0.5
        strata = torch.arange(s, device=device, dtype=dtype) + 0.5
        return (strata + jitter * offsets) / s
    if scheme == "antithetic":
        if grid_size < 1:
            raise ValueError(f"grid_size must be >= 1, got {grid_size}.")
        total = n * s
        half = (total + 1) // 2
        k = torch.randint(grid_size, (half,), generator=generator, device=device)
        pairs = torch.stack((k, grid_size - 1 - k), dim=-1).reshape(-1)[:total]
        return ((pairs.to(dtype) + 0.5) / grid_size).reshape(n, s)
    raise ValueError(
        f"Unknown time sampling scheme {scheme!r}; expected one of {TIME_SAMPLING_SCHEMES}."
    )
