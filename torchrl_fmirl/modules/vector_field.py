"""The teacher's conditional vector field v_θ(x_t, t | c) over the joint (state, action)."""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


class SinusoidalTimeEmbedding(nn.Module):
    """Fourier features of the flow time followed by a small MLP.

    ``t`` of shape ``(*batch,)`` in ``[0, 1]`` becomes ``(*batch, out_dim)``. Frequencies are
    geometric between 1 and ``max_frequency`` (in units of 2π per unit time), so both the slow
    and the fast variation of the field over ``t`` are representable.
    """

    # buffers (registered in __init__), declared for the type checker
    frequencies: torch.Tensor

    def __init__(self, out_dim: int, num_frequencies: int = 32, max_frequency: float = 100.0):
        super().__init__()
        if num_frequencies < 1:
            raise ValueError(f"num_frequencies must be >= 1, got {num_frequencies}.")
        freqs = torch.exp(torch.linspace(0.0, math.log(max_frequency), num_frequencies))
        self.register_buffer("frequencies", 2.0 * math.pi * freqs, persistent=False)
        self.mlp = nn.Sequential(
            nn.Linear(2 * num_frequencies, out_dim), nn.SiLU(), nn.Linear(out_dim, out_dim)
        )

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        angles = t.unsqueeze(-1) * self.frequencies
        return self.mlp(torch.cat((angles.sin(), angles.cos()), dim=-1))


class ResidualBlock(nn.Module):
    """``h + SiLU(LayerNorm(Linear(h)))``, width preserved."""

    def __init__(self, width: int):
        super().__init__()
        self.linear = nn.Linear(width, width)
        self.norm = nn.LayerNorm(width)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + F.silu(self.norm(self.linear(h)))


class ConditionalVectorField(nn.Module):
    """Residual MLP ``v_θ(x_t, t | c)`` with a time embedding and a label embedding.

    The input ``x_t`` (``(*batch, D)``) is projected to ``hidden_dim``, the time embedding and
    the embedding of the label ``c ∈ {0, 1}`` are added, then ``num_layers`` residual blocks
    and a linear head map back to ``D``. The paper uses 128 × 4, the authors' code 1024 × 4.

    Args:
        input_dim: ``D``, the joint (state, action) dimension.
        hidden_dim: width of the residual stream.
        num_layers: number of residual blocks.
        num_labels: size of the label vocabulary (2: agent, expert).
        num_time_frequencies: Fourier frequencies of the time embedding.
    """

    def __init__(
        self,
        input_dim: int,
        hidden_dim: int = 128,
        num_layers: int = 4,
        *,
        num_labels: int = 2,
        num_time_frequencies: int = 32,
    ):
        super().__init__()
        if input_dim < 1 or hidden_dim < 1 or num_layers < 1:
            raise ValueError(
                "input_dim, hidden_dim and num_layers must be positive, got "
                f"{input_dim}, {hidden_dim}, {num_layers}."
            )
        self.input_dim = input_dim
        self.num_labels = num_labels
        self.input_proj = nn.Linear(input_dim, hidden_dim)
        self.time_embedding = SinusoidalTimeEmbedding(hidden_dim, num_time_frequencies)
        self.label_embedding = nn.Embedding(num_labels, hidden_dim)
        self.blocks = nn.Sequential(*(ResidualBlock(hidden_dim) for _ in range(num_layers)))
        self.head = nn.Sequential(nn.LayerNorm(hidden_dim), nn.Linear(hidden_dim, input_dim))

    def _unconditioned(self, x: torch.Tensor, t: torch.Tensor, time_emb: torch.Tensor | None = None) -> torch.Tensor:
        return self.input_proj(x) + (self.time_embedding(t) if time_emb is None else time_emb)

    def _finish(self, h: torch.Tensor) -> torch.Tensor:
        return self.head(self.blocks(h))

    def forward(self, x: torch.Tensor, t: torch.Tensor, c: torch.Tensor, *,
                time_emb: torch.Tensor | None = None, inplace: bool = False) -> torch.Tensor:
        """Velocity at ``x`` (``(*batch, D)``), time ``t`` (``(*batch,)``), label ``c``
        (integer, broadcastable to ``(*batch,)``). Returns ``(*batch, D)``. ``time_emb`` and
        ``inplace`` as in :meth:`forward_labels`."""
        h = self._unconditioned(x, t, time_emb) + self.label_embedding(c.long())
        return self._finish_from(h, 0, inplace)

    def forward_shared(self, x: torch.Tensor, t: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` for a batch that shares one time and one label (an ODE step of the
        generator): ``t`` and ``c`` are scalars or ``(N,)`` tensors with equal entries, of which
        only the first is read. Same result as :meth:`forward`, but the time and label embeddings
        are computed once for the batch instead of once per row (a quarter of the field's cost
        at width 128)."""
        t1 = t.reshape(-1)[:1]
        c1 = torch.as_tensor(c, device=x.device).reshape(-1)[:1]
        h = self.input_proj(x) + self.time_embedding(t1) + self.label_embedding(c1.long())
        return self._finish(h)

    def forward_labels(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        labels: torch.Tensor,
        *,
        time_emb: torch.Tensor | None = None,
        share_first_linear: bool = False,
        inplace: bool = False,
    ) -> torch.Tensor:
        """Velocities at the same ``(x, t)`` under each of ``K`` labels: ``(K, *batch, D)``.

        The label-free part (input projection and time embedding) is computed once and shared
        by all labels, which is what makes common random numbers cheap.

        Args:
            time_emb: the time embedding of ``t`` if already known (:meth:`embed_time_grid`),
                ``(*batch, hidden)``; ``t`` is then not read.
            share_first_linear: the first block's ``Linear`` is affine, so on ``base + e_c`` it
                is ``Linear(base) + W e_c``: computed once for the batch and shifted per label,
                one ``hidden × hidden`` product per row instead of ``K`` (the same value up to
                float rounding).
            inplace: update the residual stream in place (:meth:`_finish_from`; no autograd).
        """
        base = self._unconditioned(x, t, time_emb)
        emb = self.label_embedding(labels.long())  # (K, hidden)
        emb = emb.view(emb.shape[0], *([1] * (base.ndim - 1)), emb.shape[-1])
        h = base.unsqueeze(0) + emb
        if not share_first_linear:
            return self._finish_from(h, 0, inplace)
        first: ResidualBlock = self.blocks[0]  # type: ignore[assignment]  # nn.Sequential's items are typed Module
        z = first.linear(base).unsqueeze(0) + F.linear(emb, first.linear.weight)
        h = h.add_(F.silu(first.norm(z), inplace=True)) if inplace else h + F.silu(first.norm(z))
        return self._finish_from(h, 1, inplace)

    def _finish_from(self, h: torch.Tensor, start: int, inplace: bool = False) -> torch.Tensor:
        """Blocks ``start, start + 1, ...`` and the head (``start = 0``, ``inplace = False``:
        :meth:`_finish`). ``inplace`` (only without autograd, and ``h`` must be the caller's own
        fresh tensor) adds each block's output into ``h`` instead of writing a new residual
        stream: one new tensor per block instead of three, which matters once the rows outgrow
        the cache."""
        if not inplace:
            for block in self.blocks[start:]:  # type: ignore[attr-defined]  # a slice is a Sequential
                h = block(h)
            return self.head(h)
        if torch.is_grad_enabled():
            raise RuntimeError("ConditionalVectorField: in-place blocks need torch.no_grad() (autograd would lose "
                               "the residual stream)")
        for block in self.blocks[start:]:  # type: ignore[attr-defined]  # a slice is a Sequential
            h = h.add_(F.silu(block.norm(block.linear(h)), inplace=True))
        return self.head(h)

    # ------------------------------------------------------------------ shared embeddings
    def embed_time_grid(self, index: torch.Tensor, grid_size: int) -> torch.Tensor:
        """The time embedding of ``t = (index + 0.5) / grid_size`` (the midpoint grid of the
        antithetic scheme, :func:`~torchrl_fmirl.modules.flow_path.sample_times`), ``(*index.shape,
        hidden)``: the ``grid_size`` grid points are embedded once and gathered, instead of one
        MLP pass per row (at most ``grid_size`` distinct times, however many rows).

        The grid is built with the same float operations as the sampler, so each gathered row is
        the embedding of exactly the sampled ``t``."""
        grid = (torch.arange(grid_size, device=index.device).float() + 0.5) / grid_size
        return self.time_embedding(grid)[index]

    def input_bias(self, t: torch.Tensor, c: int | torch.Tensor) -> torch.Tensor:
        """``input_proj.bias + time_embedding(t) + label_embedding(c)`` for times ``t`` of shape
        ``(K,)`` and one label: ``(K, hidden)``. Row ``k`` folded into the input projection,
        ``addmm(bias[k], x, W_inᵀ)``, gives :meth:`forward_shared` at ``t[k]`` in one product
        instead of a product and two full-size additions (the generator's ODE: one row per step)."""
        c = torch.as_tensor(c, device=t.device).reshape(1).long()
        return self.input_proj.bias + self.time_embedding(t) + self.label_embedding(c)

    def forward_biased(self, x: torch.Tensor, bias: torch.Tensor, *, inplace: bool = False) -> torch.Tensor:
        """The field on ``x`` (``(N, D)``) for a batch sharing one row of :meth:`input_bias`
        (``(hidden,)``); ``inplace`` as in :meth:`_finish_from`."""
        return self._finish_from(torch.addmm(bias, x, self.input_proj.weight.t()), 0, inplace)
