"""The behaviour-cloning gradient step of ``recipes/bc.py`` (FP and DP), plain or fast.

Both paths draw the same minibatch rows and the same noise from torch's global generator, in the
same order, and compute the same loss (``tests/training/test_bc_update.py``):

- plain (``speed.fused_bc: false``): the loss module on a TensorDict minibatch of the raw
  demonstrations, normalized per minibatch by the policy;
- fast (``speed.fused_bc: true``): the demonstrations normalized once into plain tensors, rows
  gathered by index, the loss's named per-sample function
  (:func:`~torchrl_fmirl.baselines.bc.flow_matching_bc_error` /
  :func:`~torchrl_fmirl.baselines.bc.diffusion_bc_error`) on them; with ``compile=True`` that
  function and its backward are ``torch.compile``'d (the draws stay outside the graph, so the
  random numbers are eager torch's), falling back to eager if the compile fails.

``speed.fused_adam`` switches the optimizer to torch's fused Adam kernel on either path.
Measured with ``benchmarks/speed.py --sections bc`` (``fp_step_vs_floor``: one step ÷ the
matmuls of the field's forward and backward at the same shapes, timed in the same run).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import LossModule

from torchrl_fmirl._compile import CompiledOrEager
from torchrl_fmirl.training.ppo_update import use_fused_adam

#: ``speed.compile_bc: auto`` compiles from this many gradient steps on (the compile takes 20-40 s
#: on one core; each compiled step of the 4 x 256 field at batch 256 gains about 1 ms)
COMPILE_AUTO_MIN_STEPS = 10_000


class BCUpdate:
    """One minibatch gradient step of a BC loss (:class:`~torchrl_fmirl.baselines.FlowMatchingBCLoss`
    or :class:`~torchrl_fmirl.baselines.DDPMBCLoss`, ``reduction="mean"``) on demonstrations.

    :meth:`loss` samples ``batch_size`` rows uniformly with replacement and returns the minibatch
    loss (with its graph); :meth:`apply` backpropagates it, clips the gradient norm to
    ``max_grad_norm`` (``None``: no clipping) and steps the optimizer. The caller checks the
    loss in between (the recipe keeps its last good checkpoint when it is not finite).

    Args:
        loss_module: the BC loss; its parameters are the policy's.
        optimizer: the optimizer over ``loss_module.parameters()``.
        demonstrations: ``(N,)`` TensorDict with the loss's observation and action keys.
        batch_size: rows per step.
        max_grad_norm: gradient-norm clip, or ``None``.
        fast: plain tensors (see the module docstring) instead of TensorDict minibatches.
        compile: ``torch.compile`` the fast path's loss and backward.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl.baselines import make_bc_loss, make_bc_policy
        >>> demos = TensorDict({"observation": torch.randn(64, 4), "action": torch.rand(64, 2) * 2 - 1}, [64])
        >>> policy = make_bc_policy("fp", 4, 2, hidden_dim=32, num_layers=2)
        >>> _ = policy.module.fit_normalization(demos["observation"])
        >>> loss = make_bc_loss(policy)
        >>> update = BCUpdate(loss, torch.optim.Adam(loss.parameters(), lr=1e-3), demos, batch_size=16,
        ...                   max_grad_norm=1.0)
        >>> value = update.loss()
        >>> update.apply(value)
        >>> bool(torch.isfinite(value))
        True
    """

    def __init__(self, loss_module: LossModule, optimizer: torch.optim.Optimizer, demonstrations: TensorDictBase,
                 batch_size: int, max_grad_norm: float | None, *, fast: bool = True, compile: bool = False):
        if loss_module.reduction != "mean":
            raise ValueError(f"BCUpdate needs a loss with reduction='mean', got {loss_module.reduction!r}.")
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}.")
        n = demonstrations.shape[0] if demonstrations.batch_dims == 1 else 0
        if n == 0:
            raise ValueError(f"demonstrations must be a non-empty (N,) TensorDict, got batch size "
                             f"{tuple(demonstrations.shape)}.")
        self.loss_module, self.optimizer = loss_module, optimizer
        self.batch_size, self.max_grad_norm, self.num_rows = int(batch_size), max_grad_norm, n
        self.demonstrations = demonstrations
        self.params = list(loss_module.parameters())
        self.fast = bool(fast)
        self._mean_loss = CompiledOrEager(self._mean, self.fast and compile, "speed.compile_bc", "the BC loss",
                                          dynamic=False)
        if self.fast:
            with torch.no_grad():  # the same elementwise ops as the per-minibatch path, once
                obs, act = loss_module._inputs(demonstrations)
            self.observation_norm, self.action = obs.contiguous(), act.contiguous()

    @property
    def compiled(self) -> bool:
        """Whether the fast path's loss runs compiled (false after a failed compile)."""
        return self._mean_loss.compiled

    def _mean(self, observation_norm, action, *draws) -> torch.Tensor:
        return self.loss_module.per_sample(observation_norm, action, *draws).mean()

    def loss(self) -> torch.Tensor:
        """The loss of one freshly sampled minibatch (a scalar with its graph)."""
        rows = torch.randint(self.num_rows, (self.batch_size,))
        if not self.fast:
            return self.loss_module(self.demonstrations[rows])["loss_bc"]
        obs, act = self.observation_norm[rows], self.action[rows]
        return self._mean_loss(obs, act, *self.loss_module.draw(act))

    def apply(self, loss: torch.Tensor) -> None:
        """Backward, gradient-norm clip, optimizer step."""
        self.optimizer.zero_grad()
        loss.backward()
        if self.max_grad_norm:
            torch.nn.utils.clip_grad_norm_(self.params, self.max_grad_norm)
        self.optimizer.step()


def make_bc_update(cfg, loss_module: LossModule, optimizer: torch.optim.Optimizer,
                   demonstrations: TensorDictBase) -> BCUpdate:
    """The :class:`BCUpdate` of ``recipes/bc.py``'s config: ``train.batch_size``, ``train.max_grad_norm``
    and the ``speed`` section (``fused_bc``, ``fused_adam``, ``compile_bc``: true | false | auto, on from
    :data:`COMPILE_AUTO_MIN_STEPS` ``train.steps``); a config without a ``speed`` section runs plain."""
    from omegaconf import OmegaConf

    speed = OmegaConf.select(cfg, "speed", default=None) or {}
    compile_bc = speed.get("compile_bc", False)
    if compile_bc == "auto":
        compile_bc = int(cfg.train.steps) >= COMPILE_AUTO_MIN_STEPS
    elif not isinstance(compile_bc, bool):
        raise ValueError(f"config: speed.compile_bc must be true, false or auto, got {compile_bc!r}")
    if speed.get("fused_adam", False):
        use_fused_adam(optimizer)
    return BCUpdate(loss_module, optimizer, demonstrations, cfg.train.batch_size, cfg.train.max_grad_norm,
                    fast=bool(speed.get("fused_bc", False)), compile=compile_bc)
