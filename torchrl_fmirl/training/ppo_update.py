"""The PPO epochs of ``recipes/fmirl_ppo.py`` (step 4 of Algorithm 1): a plain path and a fast path
that compute the same losses.

- :func:`ppo_epochs` without ``fused`` is the reference: per minibatch, the loss module
  (:class:`~torchrl_fmirl.FMRegularizedPPOLoss`) on a tensordict slice, the guarded total, backward,
  ``clip_grad_norm_`` and the optimizer step.
- with ``fused`` (a :class:`FusedPPOUpdate`) it computes the same ClipPPO + FM-regularizer losses with
  plain tensor code on tensors taken out of the batch once per iteration: one actor forward on
  ``cat(minibatch observations, generated observations)`` (the regularizer's ``a_π`` and the PPO
  log-probs from one MLP pass), no tensordict per minibatch, the 7 logged values as one tensor.
  ``compile=True`` wraps the loss in ``torch.compile`` (static minibatch shapes: one graph per
  minibatch size; its backward is AOT-compiled with it). The NaN/inf guard runs before the
  backward and the step (``clip_grad_norm_`` + the optimizer, eager: :func:`use_fused_adam`
  makes Adam one kernel), so a non-finite loss still stops the run before the optimizer step.

Same draws as the plain path: each epoch's ``torch.randperm``, then per minibatch the pool's
``torch.randint`` (and, with ``fm.action: sample``, the reparameterization noise) in the same order,
all eager (inductor's own RNG never runs), so on a fixed seed both paths see the same minibatches and
generated pairs; ``tests/training/test_speed_equivalence.py`` checks the losses and parameters.

The fused path needs the actor of :func:`~torchrl_fmirl.make_student` (an MLP mean, a
state-independent scale, ``IndependentNormal`` without ``tanh_loc``) and a loss without clipped
values or delayed actor (:func:`fused_supported` says why not otherwise; the recipe then keeps the
plain path), and a batch without loss masks (``("collector", "mask")``, ``"shifted_valid"``: such a
batch takes the plain path).
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import cast

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import AUTO_LOSS_MASK_KEYS

from torchrl_fmirl._compile import CompiledOrEager
from torchrl_fmirl._validation import check_finite
from torchrl_fmirl.modules.student import gaussian_log_prob, plain_gaussian_student, student_mean_and_scale
from torchrl_fmirl.objectives.regularization import GeneratedPairPool, fm_regularization

__all__ = ["LOGGED", "FusedPPOUpdate", "apply_speed_settings", "fused_supported", "make_ppo_update", "minibatches",
           "ppo_epochs", "use_fused_adam"]

#: the per-minibatch outputs averaged into ``train/<key>`` (the plain path's keys, in its order)
LOGGED = ("loss_objective", "loss_critic", "loss_entropy", "loss_fm_regularization", "entropy", "kl_approx",
          "clip_fraction")
_LOSS_ORDER = ("loss_objective", "loss_entropy", "loss_critic", "loss_fm_regularization")  # ClipPPOLoss's td order


def minibatches(flat: TensorDictBase, minibatch: int):
    """The minibatches of one PPO epoch over ``flat`` (1-D): a random permutation cut into
    consecutive slices of ``minibatch`` rows (the last one shorter if it does not divide)."""
    perm = torch.randperm(flat.shape[0], device=flat.device)
    for start in range(0, flat.shape[0], minibatch):
        yield flat[perm[start:start + minibatch]]


def fused_supported(ppo_loss) -> str | None:
    """``None`` when :class:`FusedPPOUpdate` computes exactly what ``ppo_loss`` does, else the reason."""
    why = plain_gaussian_student(ppo_loss.actor_network)
    if why is not None:
        return why
    if not hasattr(ppo_loss.critic_network, "module"):
        return "the critic is not a ValueOperator"
    checks = {
        "clip_value": bool(getattr(ppo_loss, "clip_value", None)),
        "delayed actor": bool(getattr(ppo_loss, "delay_actor", False)),
        "max_importance_ratio": getattr(ppo_loss, "max_importance_ratio", None) is not None,
        "advantage_norm": getattr(ppo_loss, "advantage_norm", None) is not None,
        "normalize_advantage_exclude_dims": bool(getattr(ppo_loss, "normalize_advantage_exclude_dims", ())),
        "entropy coefficient map": bool(getattr(ppo_loss, "per_head_entropy_coeff", False)),
        # an asymmetric (low, high) clip_epsilon lives in these buffers instead of clip_epsilon
        "asymmetric clip": any(name == "clip_epsilon_low" for name, _ in ppo_loss.named_buffers(recurse=False)),
        "loss_critic_type != l2": getattr(ppo_loss, "loss_critic_type", "l2") != "l2",
        "reduction != mean": getattr(ppo_loss, "reduction", "mean") != "mean",
        "separate_losses": bool(getattr(ppo_loss, "separate_losses", False)),
        "entropy_bonus off": not getattr(ppo_loss, "entropy_bonus", True),
    }
    bad = [name for name, on in checks.items() if on]
    return f"unsupported loss options: {bad}" if bad else None


def use_fused_adam(optimizer: torch.optim.Optimizer, on: bool = True) -> bool:
    """Switch an ``Adam``/``AdamW`` to torch's fused kernel (``fused=True``: one C++ kernel for all
    parameters instead of ~10 ops per tensor; the same update up to float rounding) or back; the
    state (moments, step counts) is kept, so it applies to a resumed optimizer too. Returns whether
    it is fused now (``False`` for other optimizers or non-float parameters)."""
    if not isinstance(optimizer, (torch.optim.Adam, torch.optim.AdamW)):
        return False
    if on and not all(p.is_floating_point() for g in optimizer.param_groups for p in g["params"]):
        return False
    for group in optimizer.param_groups:
        if group.get("differentiable") or group.get("capturable"):
            return False
    for group in optimizer.param_groups:
        group["fused"] = bool(on)
        if on:
            group["foreach"] = None
    return bool(on)


class FusedPPOUpdate:
    """The ClipPPO + FM-regularizer update on plain tensors (see the module docstring).

    Args:
        ppo_loss: the :class:`~torchrl_fmirl.FMRegularizedPPOLoss` whose parameters, coefficients,
            keys, generator and ``fm_action`` it reads (the plain path's loss module).
        optimizer: its optimizer (over ``ppo_loss.parameters()``).
        max_grad_norm: ``clip_grad_norm_``'s bound.
        total_loss: ``(losses tensordict, name) -> total`` raising on NaN/inf
            (:meth:`TrainingRun.total_loss`); called only when the fused total is not finite, so
            the error names the term as the plain path's does.
        compile: ``torch.compile`` the loss and the optimizer step.
    """

    def __init__(self, ppo_loss, optimizer: torch.optim.Optimizer, *, max_grad_norm: float,
                 total_loss: Callable | None = None, compile: bool = False):
        why = fused_supported(ppo_loss)
        if why is not None:
            raise ValueError(f"FusedPPOUpdate: {why}; use the plain path")
        self.loss, self.optimizer, self.max_grad_norm = ppo_loss, optimizer, float(max_grad_norm)
        self.total_loss = total_loss
        self.actor_net = student_mean_and_scale(ppo_loss.actor_network)
        self.critic_net = ppo_loss.critic_network.module
        self.params = [p for g in optimizer.param_groups for p in g["params"]]
        self.clip_params = list(ppo_loss.parameters())  # the plain path clips over these, in this order
        keys = ppo_loss.tensor_keys
        self.keys = {"observation": keys.observation, "action": keys.action, "log_prob": keys.sample_log_prob,
                     "advantage": keys.advantage, "value_target": keys.value_target}
        eps = ppo_loss.clip_epsilon
        self._clip_low, self._clip_high = float(torch.log1p(-eps)), float(torch.log1p(eps))
        self.critic_coeff = float(ppo_loss.critic_coeff) if ppo_loss.critic_coeff is not None else 1.0
        self.entropy_coeff = float(ppo_loss.entropy_coeff)
        self.normalize_advantage = bool(ppo_loss.normalize_advantage)
        self._loss_fn = CompiledOrEager(self._losses, compile, "speed.compile_ppo", "the PPO loss", dynamic=False)

    # ------------------------------------------------------------------ pieces
    @property
    def fm_on(self) -> bool:
        return float(self.loss.fm_coeff) > 0

    def _losses(self, obs, action, old_log_prob, advantage, value_target, gen_obs, gen_act, noise, fm_coeff):
        """The 4 loss terms, their sum and the 7 logged values (stacked, detached)."""
        if self.normalize_advantage and advantage.numel() > 1:
            advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(torch.finfo(torch.float).resolution)
        n = obs.shape[0]
        x = obs if gen_obs is None else torch.cat([obs, gen_obs], 0)
        loc_all, scale_all = self.actor_net(x)  # one actor pass: PPO rows, then generated rows
        loc, scale = loc_all[:n], scale_all[:n]
        log_scale = scale.log()
        log_prob = gaussian_log_prob(action, loc, scale, log_scale)
        log_weight = (log_prob - old_log_prob).unsqueeze(-1)
        kl_approx = (old_log_prob - log_prob).unsqueeze(-1)
        gain1 = log_weight.exp() * advantage
        log_weight_clip = log_weight.clamp(self._clip_low, self._clip_high)
        clip_fraction = (log_weight_clip != log_weight).to(log_weight.dtype).mean()
        gain2 = log_weight_clip.exp() * advantage
        gain = torch.stack([gain1, gain2], -1).min(dim=-1).values
        entropy = (0.5 + 0.5 * math.log(2 * math.pi) + log_scale).sum(-1).unsqueeze(-1)
        value = self.critic_net(obs)
        losses = {
            "loss_objective": (-gain).mean(),
            "loss_entropy": (-self.entropy_coeff * entropy).mean(),
            "loss_critic": (self.critic_coeff * (value_target - value).pow(2)).mean(),
        }
        if gen_obs is None:
            losses["loss_fm_regularization"] = torch.zeros((), device=obs.device)
        else:
            a_pi = loc_all[n:]
            if noise is not None:  # fm.action: sample, IndependentNormal.rsample with the eager noise
                a_pi = a_pi + noise * scale_all[n:]
            losses["loss_fm_regularization"] = fm_coeff * fm_regularization(a_pi, gen_act,
                                                                            reduction=self.loss.fm_reduction)
        total = 0
        for key in _LOSS_ORDER:
            total = total + losses[key]
        logged = torch.stack([losses["loss_objective"], losses["loss_critic"], losses["loss_entropy"],
                              losses["loss_fm_regularization"], entropy.mean(), kl_approx.mean(),
                              clip_fraction]).detach()
        return total, losses, logged

    def _step(self):
        # eager: torch.compile of Adam's step graph-breaks in torch 2.13 and is slower than the
        # fused Adam kernel (`use_fused_adam`); the norm over all gradients is one foreach kernel
        torch.nn.utils.clip_grad_norm_(self.clip_params, self.max_grad_norm, foreach=True)
        self.optimizer.step()

    # ------------------------------------------------------------------ per iteration
    def tensors(self, flat: TensorDictBase) -> dict:
        """The batch's tensors the loss reads, taken out of the tensordict once."""
        out = {name: flat.get(key) for name, key in self.keys.items()}
        for name in ("advantage", "value_target"):
            if out[name].shape[-1:] != (1,):
                out[name] = out[name].unsqueeze(-1)
        return out

    def generated(self, num: int):
        """One minibatch's generated pairs and noise, drawn in the plain path's order."""
        if not self.fm_on:
            return None, None, None
        gen = self.loss.generator
        okey, akey = self.loss.generator_keys
        if isinstance(gen, GeneratedPairPool):
            idx = gen.indices(num)  # the rows the plain path's gen(num) draws, from the same RNG
            pool = cast(TensorDictBase, gen.pairs)
            obs, act = pool.get(okey)[idx], pool.get(akey)[idx]
        else:
            if gen is None:
                raise ValueError("fm_coeff > 0 but the loss has no generator")
            with torch.no_grad():
                sample = gen(num)
            obs, act = sample.get(okey).detach(), sample.get(akey).detach()
            check_finite(obs, "generated observation")
            check_finite(act, "generated action")
        noise = None
        if self.loss.fm_action == "sample":
            noise = torch.empty(act.shape, dtype=act.dtype, device=act.device).normal_()
        elif self.loss.fm_action != "mean":
            raise ValueError(f"fm_action must be 'mean' or 'sample', got {self.loss.fm_action!r}")
        return obs, act, noise

    @property
    def compiled(self) -> bool:
        """Whether the loss runs compiled (false after a failed compile)."""
        return self._loss_fn.compiled

    def check_pool(self) -> None:
        """After a pool refresh: its pairs must be finite (the plain path checks each draw)."""
        gen = self.loss.generator
        if self.fm_on and isinstance(gen, GeneratedPairPool) and gen.pairs is not None:
            check_finite(gen.pairs.get(self.loss.generator_keys[0]), "generated observation")
            check_finite(gen.pairs.get(self.loss.generator_keys[1]), "generated action")

    def update(self, data: dict, idx: torch.Tensor) -> torch.Tensor:
        """One minibatch update on rows ``idx`` of ``data`` (:meth:`tensors`); returns the 7 logged values."""
        gen_obs, gen_act, noise = self.generated(self.loss.num_generated)
        args = (data["observation"][idx], data["action"][idx], data["log_prob"][idx], data["advantage"][idx],
                data["value_target"][idx], gen_obs, gen_act, noise, self.loss.fm_coeff)
        total, losses, logged = self._loss_fn(*args)
        if not torch.isfinite(total):
            if self.total_loss is None:
                raise FloatingPointError(f"PPO loss is not finite: {float(total)}")
            # raises, naming the term
            self.total_loss(TensorDict({k: v.detach() for k, v in losses.items()}, []), "ppo")
        self.optimizer.zero_grad()
        total.backward()
        self._step()
        return logged

    def epochs(self, flat: TensorDictBase, epochs: int, minibatch: int) -> dict:
        """``epochs`` passes over ``flat`` in minibatches of ``minibatch`` rows; returns the mean of
        each :data:`LOGGED` value over the updates (the plain path's ``train/*`` row)."""
        self.check_pool()
        data = self.tensors(flat)
        n = flat.shape[0]
        logged = []
        for _ in range(epochs):
            perm = torch.randperm(n, device=flat.device)
            for start in range(0, n, minibatch):
                logged.append(self.update(data, perm[start:start + minibatch]))
        if not logged:
            return {}
        sums = torch.stack(logged).sum(0)
        return {f"train/{k}": float(v) / len(logged) for k, v in zip(LOGGED, sums)}


def ppo_epochs(ppo_loss, optimizer: torch.optim.Optimizer, flat: TensorDictBase, *, epochs: int, minibatch: int,
               max_grad_norm: float, total_loss: Callable, buffer=None, fused: FusedPPOUpdate | None = None) -> dict:
    """Step 4 of Algorithm 1 on the flat batch: ``epochs`` PPO epochs; returns ``train/<key>`` means
    of :data:`LOGGED`. ``fused`` (a :class:`FusedPPOUpdate`) takes the fast path unless ``buffer``
    is given or the batch carries a loss mask; otherwise the loss module runs on tensordict
    minibatches (slices of a permutation, or ``buffer``, a torchrl ``ReplayBuffer`` with
    ``SamplerWithoutReplacement``)."""
    if fused is not None and buffer is None and not any(k in flat.keys(True) for k in AUTO_LOSS_MASK_KEYS):
        return fused.epochs(flat, epochs, minibatch)
    if buffer is not None:
        buffer.empty()
        buffer.extend(flat)
    sums: dict = {}
    n_updates = 0
    for _ in range(epochs):
        for mb in (buffer if buffer is not None else minibatches(flat, minibatch)):
            out = ppo_loss(mb)
            loss = total_loss(out, "ppo")
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(ppo_loss.parameters(), max_grad_norm)
            optimizer.step()
            n_updates += 1
            for k in LOGGED:
                sums.setdefault(k, []).append(out[k].detach())
    return {f"train/{k}": float(torch.stack(v).sum()) / max(1, n_updates) for k, v in sums.items()}


#: ``speed.compile_ppo: auto`` compiles from this many collector frames on (the compile takes 10-40 s on
#: one core, each compiled update gains ~0.3 ms: 0.1 s per 320-update iteration)
COMPILE_AUTO_MIN_FRAMES = 500_000


def apply_speed_settings(cfg) -> dict:
    """The process-wide switches of the recipe's ``speed`` section; returns what was set.

    ``speed.flush_denormal``: ``torch.set_flush_denormal(True)``, i.e. the CPU treats float32 values
    below 1.2e-38 as 0. A discriminator that separates expert from agent data saturates its sigmoid,
    and the backward through it then runs on denormal numbers, which the CPU handles far slower
    than normal ones: measured here at the paper's logit scale (T = 0.1), 16 FM-discriminator
    updates took 1.1-1.4 s instead of 0.25-0.38 s. The losses and parameters agree to float rounding
    (``tests/training/test_speed_equivalence.py``)."""
    from omegaconf import OmegaConf

    flush = bool(OmegaConf.select(cfg, "speed.flush_denormal", default=False))
    applied = torch.set_flush_denormal(flush)  # False where the CPU has no such mode (then nothing changes)
    return {"flush_denormal": flush and applied}


def make_ppo_update(cfg, ppo_loss, optimizer: torch.optim.Optimizer, total_loss: Callable) -> FusedPPOUpdate | None:
    """The PPO path of the recipe's ``speed`` section: ``speed.fused_adam`` switches the optimizer's
    kernel (:func:`use_fused_adam`); ``speed.fused_ppo`` (with ``ppo.minibatch_sampler: slice``
    and a loss :func:`fused_supported` accepts) returns a :class:`FusedPPOUpdate`, compiled per
    ``speed.compile_ppo`` (true | false | auto); ``None`` means the plain path. Configs without a
    ``speed`` section get the plain path."""
    from omegaconf import OmegaConf

    speed = OmegaConf.select(cfg, "speed", default=None) or {}
    use_fused_adam(optimizer, bool(speed.get("fused_adam", False)))
    if not speed.get("fused_ppo", False) or cfg.ppo.minibatch_sampler != "slice":
        return None
    why = fused_supported(ppo_loss)
    if why is not None:
        logging.getLogger("torchrl_fmirl").info(f"speed.fused_ppo: plain PPO path ({why})")
        return None
    compile_ppo = speed.get("compile_ppo", False)
    if compile_ppo == "auto":
        compile_ppo = cfg.collector.total_frames >= COMPILE_AUTO_MIN_FRAMES
    elif not isinstance(compile_ppo, bool):
        raise ValueError(f"config: speed.compile_ppo must be true, false or auto, got {compile_ppo!r}")
    return FusedPPOUpdate(ppo_loss, optimizer, max_grad_norm=cfg.ppo.max_grad_norm, total_loss=total_loss,
                          compile=compile_ppo)
