"""The FM-enhanced discriminator: one conditional flow model used as distance, classifier and
generator (Sections 3.2–3.4 and E.1 of the paper)."""
from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Literal

import torch
from tensordict import TensorDict

from torchrl_fmirl._validation import check_labels
from torchrl_fmirl.modules.base import StateActionDiscriminator
from torchrl_fmirl.modules.flow_path import (
    TIME_SAMPLING_SCHEMES,
    TimeSampling,
    interpolate,
    sample_times,
    target_velocity,
)
from torchrl_fmirl.modules.ode import Solver, evaluation_times, integrate, integrate_indexed
from torchrl_fmirl.modules.vector_field import ConditionalVectorField

#: A per-sample squared error above this (or NaN) is treated as "infinitely far"; it keeps
#: logits and rewards finite for any network output.
MAX_DISTANCE = 1e12

EXPERT, AGENT = 1, 0

DimReduction = Literal["sum", "mean"]
DIM_REDUCTIONS = ("sum", "mean")


def reduce_over_dims(squared_error: torch.Tensor, reduction: DimReduction = "sum") -> torch.Tensor:
    """Per-sample reduction of a squared error over its last (input) dimension ``D``:
    ``"sum"`` is the squared norm ``‖·‖²`` of Eq. 27/31 (the paper), ``"mean"`` is ``‖·‖² / D``
    (the authors' code, an MSE). The choice scales every distance, and so the logit, by ``D``."""
    if reduction == "sum":
        return squared_error.sum(-1)
    if reduction == "mean":
        return squared_error.mean(-1)
    raise ValueError(f"dim_reduction must be one of {DIM_REDUCTIONS}, got {reduction!r}.")


def fm_regression_error(velocity: torch.Tensor, x0: torch.Tensor, x1: torch.Tensor,
                        reduction: DimReduction = "sum") -> torch.Tensor:
    """Per-sample ``‖v_θ(x_t, t | c) − (x1 − x0)‖²`` (the integrand of Eq. 27 and Eq. 31),
    reduced over the last dimension by :func:`reduce_over_dims`, with NaN/inf mapped to
    :data:`MAX_DISTANCE`."""
    err = reduce_over_dims((velocity - target_velocity(x0, x1)).pow(2), reduction)
    return torch.nan_to_num(err, nan=MAX_DISTANCE, posinf=MAX_DISTANCE).clamp(max=MAX_DISTANCE)


def logit_from_distances(dist_agent: torch.Tensor, dist_expert: torch.Tensor, temperature: float = 1.0):
    """Discriminator logit ``(Dist₀ − Dist₁) / T``; Eq. 10/32: ``D = σ(logit)``, and by Eq. 6/33
    the AIRL reward ``log D − log(1 − D)`` equals this logit exactly.

    The temperature ``T`` only rescales the logit: the paper's Table 2 gives ``T = 0.1`` (×10),
    the authors' code has no temperature (``T = 1``). Together with the reduction over the
    ``D`` input dimensions (:func:`reduce_over_dims`: ``sum`` multiplies by ``D`` relative to
    ``mean``) it sets the scale of the AIRL reward, and with it the weight of any constant
    reward offset."""
    return (dist_agent - dist_expert) / temperature


@dataclass
class FastPath:
    """How :class:`FlowMatchingDiscriminator` evaluates its network: each switch computes the same
    distances, logits and samples as the plain path (all off) up to float rounding
    (``tests/modules/test_fm_fast_path.py``); the recipes set them from their ``speed:`` section
    (:meth:`FlowMatchingDiscriminator.configure_speed`, keys ``fm_<name>``).

    - ``time_grid``: with antithetic times (at most ``fm_num_steps`` distinct ``t``) the time
      embedding is computed for the grid once and gathered per row, instead of one MLP pass per
      row (a quarter of the field's work at width 128).
    - ``shared_first_linear``: with common random numbers the first block's ``Linear`` runs once
      for both labels (it is affine; the label's part is one ``W e_c`` per label).
    - ``inference_kernels``: without autograd (reward, generator) the residual stream is updated
      in place, and the generator's ODE folds the input bias, the time and the label embedding of
      each step into one precomputed bias row of its input product.
    - ``chunk_rows``: on the CPU without autograd, at most this many network rows per pass inside a
      chunk of draws (``max_chunk_rows`` still decides how the random numbers are drawn, so the
      values do not depend on it): activations of 4096 × 128 floats stay in a core's 2 MB cache,
      the S = 10 reward's 40,960 rows of one pass do not. 0: one pass per chunk of draws.
    """

    time_grid: bool = False
    shared_first_linear: bool = False
    inference_kernels: bool = False
    chunk_rows: int = 0


class FlowMatchingDiscriminator(StateActionDiscriminator):
    """Conditional flow-matching model over the joint ``x = (normalized state, action)``.

    The same network is (1) a distance ``Dist(s, a | c)`` (Eq. 31), (2) a discriminator
    ``D = σ((Dist₀ − Dist₁) / T)`` (Eq. 10), and (3) a generator ``G_θ(· | c = 1)`` (Eq. 11).
    Labels: ``c = 1`` expert, ``c = 0`` agent.

    Tensors in, tensors out, so it wraps directly in a ``TensorDictModule``::

        TensorDictModule(disc, in_keys=["observation", "action"], out_keys=["logit"])

    Shapes: ``observation`` is ``(*batch, observation_dim)``, ``action`` is
    ``(*batch, action_dim)``; distances and logits are ``(*batch,)``.

    Normalization: raw observations (and actions, if ``normalize_actions``) are mapped with
    stored statistics ``(x − loc) / scale`` before the flow model sees them, identically for
    expert and agent data. Fit them once on the demonstrations with :meth:`fit_normalization`;
    :meth:`observation_norm` returns a torchrl ``ObservationNorm`` with the same statistics for
    the env/policy side, so the student and the generator share one state space.

    Args:
        observation_dim: state dimension.
        action_dim: action dimension.
        hidden_dim, num_layers: vector field size (paper 128 × 4, authors' code 1024 × 4).
        num_samples: default Monte Carlo samples ``S`` of :meth:`distance` (paper: 100).
        time_sampling: ``"stratified"`` (paper) | ``"antithetic"`` (authors' code) | ``"uniform"``.
        jitter: stratum jitter of the stratified scheme, in ``[0, 1]``.
        noise_scale: std of the noise ``x0`` in the distance estimate (paper 0.5, code 1.0).
            The FM training loss always uses the path's prior ``N(0, I)``.
        temperature: ``T`` dividing the logit (paper 0.1, code 1.0), see :func:`logit_from_distances`.
        dim_reduction: ``"sum"`` (paper: the squared norm of Eq. 27/31) or ``"mean"`` (the
            authors' code: the MSE over the ``D`` inputs) — for the FM loss and the distance.
        common_random_numbers: share the ``(t, x0)`` draws between ``c = 0`` and ``c = 1``
            when both distances are needed (default ``True``; cuts the variance of the logit).
        fm_num_steps: the grid of the antithetic scheme (the authors' 100) and the default ODE
            steps of :meth:`sample` (the recipes pass ``fm.steps`` to ``sample`` explicitly).
        normalize_observations, normalize_actions: which parts use stored statistics
            (paper: ``True`` / ``False``).
        max_chunk_rows: at most this many network rows per forward pass; larger requests are
            split over the batch (``S = 100`` on a 4096 batch stays within memory).
        action_low, action_high: optional action bounds; actions are clipped to them before
            anything else, so an unbounded Gaussian student is scored on the action the env
            executes (torchrl's ``ClipTransform`` clips only the env's copy).

    Examples:
        >>> import torch
        >>> from torchrl_fmirl import FlowMatchingDiscriminator
        >>> disc = FlowMatchingDiscriminator(4, 2, hidden_dim=32, num_layers=2, num_samples=10)
        >>> obs, act = torch.randn(6, 4), torch.rand(6, 2)
        >>> disc.distance(obs, act).shape  # Dist(s, a | c) for c = 0 and c = 1
        torch.Size([6, 2])
        >>> disc.logit(obs, act).shape  # (Dist₀ − Dist₁) / T; D = sigmoid(logit)
        torch.Size([6])
        >>> disc.fm_loss(obs, act, label=1).backward()  # fit the c = 1 field on expert pairs
        >>> pairs = disc.sample(3, steps=5)  # the generator: (s_G, a_G) from noise, c = 1
        >>> pairs["observation"].shape, pairs["action"].shape
        (torch.Size([3, 4]), torch.Size([3, 2]))
    """

    # buffers (registered in __init__), declared for the type checker
    expert_fit_steps: torch.Tensor

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        hidden_dim: int = 128,
        num_layers: int = 4,
        num_samples: int = 100,
        time_sampling: TimeSampling = "stratified",
        jitter: float = 1.0,
        noise_scale: float = 1.0,
        temperature: float = 1.0,
        dim_reduction: DimReduction = "sum",
        common_random_numbers: bool = True,
        fm_num_steps: int = 100,
        normalize_observations: bool = True,
        normalize_actions: bool = False,
        max_chunk_rows: int = 1 << 16,
        action_low: torch.Tensor | float | None = None,
        action_high: torch.Tensor | float | None = None,
    ):
        super().__init__(
            observation_dim, action_dim, normalize_observations=normalize_observations,
            normalize_actions=normalize_actions, action_low=action_low, action_high=action_high,
        )
        self.vector_field = ConditionalVectorField(
            observation_dim + action_dim, hidden_dim, num_layers
        )
        self.num_samples = num_samples
        self.time_sampling = time_sampling
        self.jitter = jitter
        self.noise_scale = noise_scale
        self.temperature = temperature
        self.common_random_numbers = common_random_numbers
        self.fm_num_steps = fm_num_steps
        self.max_chunk_rows = max_chunk_rows
        self._validate_settings(num_samples, time_sampling, noise_scale, temperature, fm_num_steps)
        if dim_reduction not in DIM_REDUCTIONS:
            raise ValueError(f"dim_reduction must be one of {DIM_REDUCTIONS}, got {dim_reduction!r}.")
        self.dim_reduction = dim_reduction
        # FM-loss steps taken on expert-labelled data (c = 1): the BCE alone cannot fit the
        # c = 1 field to the demonstrations (adding any f(x) to both distances leaves every
        # logit unchanged), so a generator whose count is 0 is not expert-like.
        self.register_buffer("expert_fit_steps", torch.zeros((), dtype=torch.long))
        self._warned_unfitted = False
        self.fast_path = FastPath()

    def configure_speed(self, speed: Mapping | None, optimizer: torch.optim.Optimizer | None = None) -> dict:
        """Set :attr:`fast_path` from a recipe's ``speed:`` section (keys ``fm_time_grid``,
        ``fm_shared_first_linear``, ``fm_inference_kernels``, ``fm_chunk_rows``; missing keys are
        off) and, with ``speed.fused_adam_discriminator``, switch ``optimizer`` (this
        discriminator's Adam) to torch's fused kernel (one kernel for all tensors instead of ~10
        ops per tensor; the same update up to float rounding). Returns what was set."""
        speed = dict(speed or {})
        values = {}
        for f in fields(FastPath):
            value = speed.get(f"fm_{f.name}", f.default)
            if f.type in (bool, "bool") and not isinstance(value, bool):
                raise ValueError(f"config: speed.fm_{f.name} must be true or false, got {value!r}")
            if f.name == "chunk_rows" and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
                raise ValueError(f"config: speed.fm_chunk_rows must be an integer >= 0, got {value!r}")
            values[f.name] = value
        self.fast_path = FastPath(**values)
        if any(values.values()) and not hasattr(self.vector_field, "embed_time_grid"):
            logging.getLogger("torchrl_fmirl").info(
                f"speed.fm_*: {type(self.vector_field).__name__} is not a ConditionalVectorField (the fast path calls "
                "its methods); the discriminator runs its plain forward")
        fused = bool(speed.get("fused_adam_discriminator", False))
        if fused and isinstance(optimizer, (torch.optim.Adam, torch.optim.AdamW)):
            for group in optimizer.param_groups:
                group["fused"], group["foreach"] = True, None
        values["fused_adam_discriminator"] = fused and optimizer is not None
        return values

    @staticmethod
    def _validate_settings(num_samples, time_sampling, noise_scale, temperature, fm_num_steps):
        if int(num_samples) < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples}.")
        if time_sampling not in TIME_SAMPLING_SCHEMES:
            raise ValueError(
                f"Unknown time_sampling {time_sampling!r}; expected one of {TIME_SAMPLING_SCHEMES}."
            )
        if not noise_scale > 0:
            raise ValueError(f"noise_scale must be > 0, got {noise_scale}.")
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}.")
        if int(fm_num_steps) < 1:
            raise ValueError(f"fm_num_steps must be >= 1, got {fm_num_steps}.")

    # ------------------------------------------------------------------ the probability path
    def noisy_input(self, x0: torch.Tensor, x1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """``x_t`` on the straight path (Eq. 25/28); subclasses may use another path."""
        return interpolate(x0, x1, t)

    def regression_error(self, output: torch.Tensor, x0: torch.Tensor, x1: torch.Tensor,
                         t: torch.Tensor) -> torch.Tensor:
        """Per-sample ``‖v_θ − (x1 − x0)‖²`` (Eq. 27/31), reduced over dimensions by ``dim_reduction``."""
        return fm_regression_error(output, x0, x1, self.dim_reduction)

    @property
    def generator_fitted(self) -> bool:
        """Whether the ``c = 1`` field has had at least one FM-loss step on expert data."""
        return bool(self.expert_fit_steps > 0)

    # ------------------------------------------------------------------ FM loss (Eq. 27)
    def fm_loss(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        label: int | torch.Tensor,
        *,
        reduction: str = "mean",
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Conditional FM loss, Eq. 27: ``E ‖v_θ(x_t, t | c) − (x1 − x0)‖²`` with
        ``t ~ U[0, 1]``, ``x0 ~ N(0, I)``, one draw per sample.

        Returns a scalar (``reduction="mean"``) or per-sample ``(*batch,)`` (``"none"``).
        """
        self.check_inputs(observation, action)
        x1 = self.normalize(observation, action)
        batch = x1.shape[:-1]
        x1 = x1.reshape(-1, self.input_dim)
        labels = self._per_sample_labels(label, batch, x1.device).reshape(-1)
        t = torch.rand(x1.shape[0], generator=generator, device=x1.device)
        x0 = torch.randn(x1.shape, generator=generator, device=x1.device)
        v = self.vector_field(self.noisy_input(x0, x1, t), t, labels)
        err = self.regression_error(v, x0, x1, t).reshape(batch)
        if torch.is_grad_enabled() and bool((labels == EXPERT).all()):
            self.expert_fit_steps += 1
        if reduction == "mean":
            return err.mean()
        if reduction == "none":
            return err
        raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}.")

    # ------------------------------------------------------------------ distance (Eq. 31)
    def distance(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        label: int | torch.Tensor | None = None,
        *,
        num_samples: int | None = None,
        time_sampling: TimeSampling | None = None,
        noise_scale: float | None = None,
        common_random_numbers: bool | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Monte Carlo ``Dist(s, a | c)`` of Eq. 31 with ``S = num_samples`` draws of ``(t, x0)``.

        Args:
            label: ``None`` for both labels, returned as ``(*batch, 2)`` with
                ``[..., 0] = Dist₀`` (agent) and ``[..., 1] = Dist₁`` (expert); an int or a
                ``(*batch,)`` tensor of 0/1 for one distance per sample, returned as ``(*batch,)``.
            common_random_numbers: with ``label=None``, use the same ``(t, x0)`` for both
                labels (defaults to the model's setting).

        All ``S`` samples of the batch go through the network in one pass (chunked over the
        batch to at most ``max_chunk_rows`` rows).
        """
        self.check_inputs(observation, action)
        S = int(self.num_samples if num_samples is None else num_samples)
        scheme = self.time_sampling if time_sampling is None else time_sampling
        scale = self.noise_scale if noise_scale is None else noise_scale
        crn = self.common_random_numbers if common_random_numbers is None else common_random_numbers
        self._validate_settings(S, scheme, scale, self.temperature, self.fm_num_steps)
        x1 = self.normalize(observation, action)
        batch = x1.shape[:-1]
        x1 = x1.reshape(-1, self.input_dim)
        if label is None:
            labels = torch.tensor([AGENT, EXPERT], device=x1.device)
            rows_per_point = 2 * S
            fn = lambda xc, g: self._distance_both(xc, labels, S, scheme, scale, crn, g)  # noqa: E731
            out_shape = (*batch, 2)
        else:
            per = self._per_sample_labels(label, batch, x1.device).reshape(-1)
            rows_per_point = S
            fn = None
            out_shape = batch
        chunk = max(1, self.max_chunk_rows // rows_per_point)
        outs = []
        for start in range(0, x1.shape[0], chunk):
            xc = x1[start : start + chunk]
            if fn is not None:
                outs.append(fn(xc, generator))
            else:
                outs.append(self._distance_one(xc, per[start : start + chunk], S, scheme, scale, generator))
        if not outs:
            return x1.new_zeros(out_shape)
        return torch.cat(outs, 0).reshape(out_shape)

    def _draw(self, n: int, S: int, scheme, scale, generator, device, lead=()):
        """``t`` of shape ``(*lead, n, S)`` and ``x0`` of shape ``(*lead, n, S, D)``."""
        k = math.prod(lead)
        t = sample_times(
            (k * n, S), scheme, jitter=self.jitter, grid_size=self.fm_num_steps,
            generator=generator, device=device,
        ).reshape(*lead, n, S)
        x0 = scale * torch.randn((*lead, n, S, self.input_dim), generator=generator, device=device)
        return t, x0

    def _distance_one(self, x1, labels, S, scheme, scale, generator):
        t, x0 = self._draw(x1.shape[0], S, scheme, scale, generator, x1.device)
        x1s = x1.unsqueeze(1)
        v = self.vector_field(self.noisy_input(x0, x1s, t), t, labels.unsqueeze(1))
        return self.regression_error(v, x0, x1s, t).mean(-1)

    def _distance_both(self, x1, labels, S, scheme, scale, crn, generator):
        x1s = x1.unsqueeze(1)  # (n, 1, D)
        if crn:
            t, x0 = self._draw(x1.shape[0], S, scheme, scale, generator, x1.device)
        else:
            t, x0 = self._draw(x1.shape[0], S, scheme, scale, generator, x1.device, lead=(2,))
        if self._plain():
            return self._errors_both(x1s, t, x0, labels, scheme, crn).mean(-1).transpose(0, 1)  # (n, 2)
        # the draws are made; the network may now run over any split of the points
        step = self._points_per_pass(2 * S, x1.device)
        dim = 0 if crn else 1  # the point dimension of t and x0
        outs = [self._errors_both(x1s[i:i + step], t.narrow(dim, i, min(step, t.shape[dim] - i)),
                                  x0.narrow(dim, i, min(step, x0.shape[dim] - i)), labels, scheme, crn)
                for i in range(0, x1.shape[0], step)]
        return torch.cat(outs, 1).mean(-1).transpose(0, 1)

    def _errors_both(self, x1s, t, x0, labels, scheme, crn):
        """Per-draw regression errors under both labels, ``(2, n, S)``: common random numbers
        share ``(t, x0)`` (``(n, S)``, ``(n, S, D)``) between the labels, independent draws carry
        a leading 2 (one set per label). The plain path is this with :attr:`fast_path` all off."""
        fp, field, kw = self.fast_path, self.vector_field, {}
        if not self._plain():
            kw = {"time_emb": self._time_embedding(t, scheme),
                  "inplace": fp.inference_kernels and not torch.is_grad_enabled()}
        if crn:
            if fp.shared_first_linear and kw:
                kw["share_first_linear"] = True
            v = field.forward_labels(self.noisy_input(x0, x1s, t), t, labels, **kw)  # (2, n, S, D)
            return self.regression_error(v, x0.unsqueeze(0), x1s.unsqueeze(0), t)
        v = field(self.noisy_input(x0, x1s, t), t, labels.view(2, 1, 1), **kw)
        return self.regression_error(v, x0, x1s, t)

    def _plain(self) -> bool:
        """Whether every :attr:`fast_path` switch is off (or the field is not a
        :class:`ConditionalVectorField`, whose methods the fast path calls)."""
        fp = self.fast_path
        on = fp.time_grid or fp.shared_first_linear or fp.inference_kernels or fp.chunk_rows > 0
        return not on or not hasattr(self.vector_field, "embed_time_grid")

    def _time_embedding(self, t: torch.Tensor, scheme) -> torch.Tensor | None:
        """With ``fast_path.time_grid`` and antithetic times, the field's time embedding of ``t``
        gathered from the embedded grid (:meth:`ConditionalVectorField.embed_time_grid`); else
        ``None`` (the field embeds each row). ``t = (k + 0.5) / G``, so ``floor(t G) = k``: the
        float error of ``t G`` is below 1e-4, far from the half-step margin."""
        if not self.fast_path.time_grid or scheme != "antithetic" or self._plain():
            return None
        G = int(self.fm_num_steps)
        index = (t * G).floor().long().clamp_(0, G - 1)
        return self.vector_field.embed_time_grid(index, G)

    def _points_per_pass(self, rows_per_point: int, device: torch.device) -> int:
        """Points per network pass under ``fast_path.chunk_rows``: on the CPU (whose caches it is
        sized for; a GPU runs one large pass faster) and without autograd (a training batch is
        small, and one pass keeps a single graph)."""
        rows = self.fast_path.chunk_rows
        if rows <= 0 or torch.is_grad_enabled() or torch.device(device).type != "cpu":
            return 1 << 62
        return max(1, rows // rows_per_point)

    # ------------------------------------------------------------------ classifier (Eq. 10)
    def logit(self, observation: torch.Tensor, action: torch.Tensor, *, temperature: float | None = None, **kwargs):
        """``(Dist₀ − Dist₁) / T``, shape ``(*batch,)``; ``D = σ(logit)`` (Eq. 10/32).
        Keyword arguments go to :meth:`distance`."""
        T = self.temperature if temperature is None else temperature
        if not T > 0:
            raise ValueError(f"temperature must be > 0, got {T}.")
        d = self.distance(observation, action, None, **kwargs)
        return logit_from_distances(d[..., 0], d[..., 1], T)

    # ------------------------------------------------------------------ generator (Eq. 11)
    @torch.no_grad()
    def sample(
        self,
        num: int,
        label: int = EXPERT,
        *,
        steps: int | None = None,
        solver: Solver = "euler",
        generator: torch.Generator | None = None,
    ) -> TensorDict:
        """Draw ``num`` joint samples ``G_θ(· | c)`` by integrating the field from ``N(0, I)``.

        Returns a ``TensorDict`` of batch size ``[num]`` with ``"observation"`` and
        ``"action"`` in flow space (normalized state: what a policy behind
        :meth:`observation_norm` sees) and ``("denormalized", "observation")`` /
        ``("denormalized", "action")`` in the raw data space.
        """
        if num < 1:
            raise ValueError(f"num must be >= 1, got {num}.")
        check_labels(torch.as_tensor(label))
        if int(label) == EXPERT and not self.generator_fitted and not self._warned_unfitted:
            self._warned_unfitted = True
            warnings.warn(
                f"{type(self).__name__}.sample(label=1): the c = 1 field was never fitted to expert data "
                "(no fm_loss step on the demonstrations), so the generated pairs are not expert-like. "
                "Pre-train it (torchrl_fmirl.training.steps.pretrain_teacher) or train with "
                "FlowMatchingDiscriminatorLoss(fm_bc_coeff > 0).", UserWarning, stacklevel=2,
            )
        steps = self.fm_num_steps if steps is None else steps
        device = self.observation_loc.device
        x0 = torch.randn((num, self.input_dim), generator=generator, device=device)
        c = torch.full((1,), int(label), device=device, dtype=torch.long)
        field = self.vector_field
        if self.fast_path.inference_kernels and hasattr(field, "input_bias"):
            x1 = self._integrate_biased(x0, int(label), steps, solver)
        else:
            # every row shares the step's time and the label: embed them once per step
            velocity = (field.forward_shared if hasattr(field, "forward_shared")
                        else lambda x, t, c: field(x, t, c.expand(x.shape[0])))
            x1 = integrate(lambda x, t: velocity(x, t, c), x0, steps=steps, solver=solver)
        obs, act = self.split(x1)
        raw_obs, raw_act = self.denormalize(x1)
        return TensorDict(
            {"observation": obs, "action": act,
             "denormalized": {"observation": raw_obs, "action": raw_act}},
            batch_size=[num], device=device,
        )

    def _integrate_biased(self, x0: torch.Tensor, label: int, steps: int, solver: Solver) -> torch.Tensor:
        """The generator's ODE (:func:`integrate` of :meth:`ConditionalVectorField.forward_shared`)
        with every evaluation's input bias, time and label embedding computed in one batch
        before the solve (:meth:`ConditionalVectorField.input_bias`; the times are
        :func:`evaluation_times`, bit for bit the solver's), so each step is one input product
        and the in-place blocks."""
        field = self.vector_field
        bias = field.input_bias(evaluation_times(steps, solver, device=x0.device), label)  # (evaluations, hidden)
        return integrate_indexed(lambda x, k: field.forward_biased(x, bias[k], inplace=True), x0,
                                 steps=steps, solver=solver)

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _per_sample_labels(label, batch: torch.Size, device) -> torch.Tensor:
        label = torch.as_tensor(label, device=device)
        check_labels(label)
        if label.ndim == 0:
            return label.long().expand(batch)
        if label.ndim == len(batch) + 1 and label.shape[-1] == 1:
            label = label.squeeze(-1)
        if label.shape != batch:
            raise ValueError(f"label shape {tuple(label.shape)} does not match the batch shape {tuple(batch)}.")
        return label.long()
