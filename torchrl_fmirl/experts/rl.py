"""RL-trained experts (SAC on the true reward), shipped as small actor state dicts.

A shipped expert is two files in ``torchrl_fmirl/experts/checkpoints/``:

* ``<task>_sac.pt``: the actor's ``state_dict`` (tensors only; ``torch.load(weights_only=True)``);
* ``<task>_sac.json``: its architecture (``obs_dim``, ``action_dim``, ``hidden``,
  ``action_low``/``action_high``), the evaluation return and the command that trained it.

:func:`make_sac_actor` builds the network both for training (``recipes/tools/train_expert.py``)
and for loading, so the two cannot drift apart. :class:`SACExpert` acts with the
policy's deterministic action (``tanh`` of the Gaussian mean, scaled to the bounds).
:func:`make_expert_sac` + :func:`sac_step` are the trainer's SAC update: torchrl's ``SACLoss`` or,
by default, its hand-fused equivalent :class:`FastSACUpdate` (same losses and parameter updates,
about half the cost on CPU).
"""
from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

from torchrl_fmirl._compile import CompiledOrEager

__all__ = ["CHECKPOINT_DIR", "FastSACUpdate", "SACExpert", "TanhMeanNetwork", "list_snapshots", "load_sac_expert",
           "make_expert_sac", "make_sac_actor", "make_sac_qvalue", "sac_step"]

CHECKPOINT_DIR = Path(__file__).parent / "checkpoints"


def make_sac_actor(obs_dim: int, action_dim: int, hidden=(256, 256), action_low=-1.0,
                   action_high=1.0, observation_key="observation") -> ProbabilisticActor:
    """``observation -> (loc, scale) -> TanhNormal`` actor, writing ``"action"`` (+ log-prob),
    reading ``observation_key`` (the FM-IRL SAC student reads the normalized observation).

    ``action_low`` / ``action_high``: scalars or ``action_dim`` sequences.
    """
    net = MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=list(hidden),
              activation_class=nn.ReLU)
    module = TensorDictModule(
        nn.Sequential(net, NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4)),
        in_keys=[observation_key], out_keys=["loc", "scale"],
    )
    low = torch.as_tensor(action_low, dtype=torch.float32).expand(action_dim).clone()
    high = torch.as_tensor(action_high, dtype=torch.float32).expand(action_dim).clone()
    return ProbabilisticActor(
        module, in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high}, return_log_prob=True,
        default_interaction_type=ExplorationType.RANDOM,
    )


def make_sac_qvalue(obs_dim: int, action_dim: int, hidden=(256, 256), observation_key="observation"):
    """``(observation, action) -> state_action_value`` critic (one copy; SACLoss makes two)."""
    from torchrl.modules import ValueOperator

    net = MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=list(hidden),
              activation_class=nn.ReLU)
    return ValueOperator(net, in_keys=[observation_key, "action"])


class TanhMeanNetwork(nn.Module):
    """The deterministic action of a :func:`make_sac_actor` actor as a plain module (for
    export): ``low + (high − low) · (tanh(loc(x)) + 1) / 2``; shares the actor's parameters."""

    def __init__(self, actor: ProbabilisticActor):
        super().__init__()
        nets = [m for m in actor.modules() if isinstance(m, nn.Sequential) and len(m) == 2
                and isinstance(m[1], NormalParamExtractor)]
        if not nets:
            raise ValueError("actor was not built by make_sac_actor: no (network, NormalParamExtractor) pair.")
        self.net = nets[0][0]
        kwargs = (actor.distribution_kwargs if hasattr(actor, "distribution_kwargs")
                  else actor.module[-1].distribution_kwargs)
        self.register_buffer("low", torch.as_tensor(kwargs["low"], dtype=torch.float32).clone())
        self.register_buffer("high", torch.as_tensor(kwargs["high"], dtype=torch.float32).clone())

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        loc = self.net(observation).chunk(2, dim=-1)[0]
        return self.low + (self.high - self.low) * (torch.tanh(loc) + 1) / 2


class SACExpert(TensorDictModuleBase):
    """Policy of a trained SAC actor (``"observation"`` -> ``"action"``).

    ``deterministic=True``: the tanh of the Gaussian mean; ``False``: an action drawn from the
    actor's TanhNormal (inside the bounds by construction), as an expert whose demonstrations are
    written by a stochastic evaluation pass (the FM-IRL authors' PPO experts)."""

    def __init__(self, actor: ProbabilisticActor, info: dict | None = None, deterministic: bool = True):
        super().__init__()
        self.actor = actor
        self.info = dict(info or {})
        self.deterministic = bool(deterministic)
        self.in_keys, self.out_keys = ["observation"], ["action"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mode = ExplorationType.DETERMINISTIC if self.deterministic else ExplorationType.RANDOM
        with set_exploration_type(mode):
            out = self.actor(tensordict.select("observation").copy())
        tensordict.set("action", out["action"])
        return tensordict


def load_sac_expert(task: str = "hopper", path: str | Path | None = None, deterministic: bool = True) -> SACExpert:
    """The shipped SAC expert of ``task`` (or the ``.pt`` at ``path``, with its ``.json`` beside it);
    ``deterministic=False`` samples its actions (:class:`SACExpert`)."""
    pt = Path(path) if path is not None else CHECKPOINT_DIR / f"{task}_sac.pt"
    meta_path = pt.with_suffix(".json")
    if not pt.is_file() or not meta_path.is_file():
        raise FileNotFoundError(
            f"No SAC expert at {pt} (+ {meta_path.name}); train one with "
            f"`fmirl-train-expert --task {task} --algo sac --output DIR` (from a checkout: "
            "`python recipes/tools/train_expert.py ...`)."
        )
    info = json.loads(meta_path.read_text())
    arch = info["architecture"]
    actor = make_sac_actor(arch["obs_dim"], arch["action_dim"], tuple(arch["hidden"]),
                           arch["action_low"], arch["action_high"])
    actor.load_state_dict(torch.load(pt, map_location="cpu", weights_only=True))
    actor.eval()
    return SACExpert(actor, info, deterministic=deterministic)


def list_snapshots(run: str | Path, task: str) -> list[dict]:
    """The evaluation snapshots of a ``recipes/tools/train_expert.py`` run (``run/snapshots/<task>_sac_<frames>
    .pt/.json``): each snapshot's JSON (``frames``, ``eval_return_mean`` ...) plus ``"json"``/``"pt"`` paths,
    sorted by file name. Raises ``FileNotFoundError`` when there is none."""
    rows = []
    for meta in sorted((Path(run) / "snapshots").glob(f"{task}_sac_*.json")):
        if meta.with_suffix(".pt").is_file():
            rows.append({**json.loads(meta.read_text()), "json": meta, "pt": meta.with_suffix(".pt")})
    if not rows:
        raise FileNotFoundError(f"No snapshots in {Path(run) / 'snapshots'} (run recipes/tools/train_expert.py first).")
    return rows


def make_expert_sac(actor: ProbabilisticActor, qvalue, action_spec, *, gamma: float = 0.99, tau: float = 0.005,
                    lr: float = 3e-4, fast: bool = True, compile: bool = False):
    """The expert trainer's SAC pieces: torchrl ``SACLoss`` (2 Q-nets, learned temperature, target
    entropy ``-action_dim``, a loop over the Q-nets instead of vmap: faster on CPU), its
    ``SoftUpdate`` and one Adam over all its parameters. Returns ``(loss, target_updater, optim)``.

    ``fast=True`` attaches a :class:`FastSACUpdate` to ``loss`` (``compile``: its ``compile`` flag):
    :func:`sac_step` then runs that hand-fused update (same losses, gradients, Adam and soft update,
    1.6-2x cheaper on CPU, ``benchmarks/sac_update.py``) instead of ``SACLoss.forward`` +
    autograd. The modules, parameters, state dicts and optimizer are the same objects either way
    (checkpoints and exported actors do not depend on the switch)."""
    from torchrl.objectives import SACLoss, SoftUpdate

    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=1.0, delay_actor=False,
                   delay_qvalue=True, action_spec=action_spec, deactivate_vmap=True)
    loss.make_value_estimator(gamma=gamma)
    target_updater, optim = SoftUpdate(loss, tau=tau), torch.optim.Adam(loss.parameters(), lr=lr)
    if fast:
        loss.__dict__[_FAST_ATTR] = FastSACUpdate(loss, target_updater, optim, compile=compile)
    return loss, target_updater, optim


def sac_step(loss, target_updater, optim, batch: TensorDictBase, fast: bool | None = None) -> TensorDictBase:
    """One gradient step on ``batch`` (actor + Q + temperature losses, Adam, target update); returns
    the loss tensordict (``loss_actor``, ``loss_qvalue``, ``loss_alpha``, ``alpha``, ``entropy``).

    ``fast``: ``None`` uses the :class:`FastSACUpdate` that ``make_expert_sac(..., fast=True)``
    attached to ``loss`` when there is one (and it applies to ``batch``), ``False`` always the
    torchrl path (``SACLoss`` forward, autograd, ``optim.step()``, ``SoftUpdate.step()``)."""
    fused = loss.__dict__.get(_FAST_ATTR) if fast is not False else None
    if fused is not None and fused.optim is optim and fused.target_updater is target_updater \
            and fused.supports(batch):
        return fused(batch)
    if fast:
        raise ValueError("sac_step(fast=True): no FastSACUpdate for this loss/optimizer/batch "
                         "(build it with make_expert_sac(..., fast=True)).")
    out = loss(batch)
    total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
    optim.zero_grad(set_to_none=True)
    total.backward()
    optim.step()
    target_updater.step()
    return out


_FAST_ATTR = "_fmirl_fast_update"
# batch entries that change what SACLoss computes and that the fused update does not implement
_UNSUPPORTED_KEYS = ("priority_weight", ("collector", "mask"), "shifted_valid", "steps_to_next_obs")


def _linears(module: nn.Module, what: str) -> list[tuple[str, nn.Linear]]:
    """The ``(name, Linear)`` layers of a torchrl ReLU ``MLP`` inside ``module`` (checked)."""
    from torchrl.modules import MLP

    mlps = [(n, m) for n, m in module.named_modules() if isinstance(m, MLP)]
    if len(mlps) != 1:
        raise ValueError(f"FastSACUpdate: the {what} must contain exactly one torchrl MLP, found {len(mlps)}.")
    prefix, mlp = mlps[0]
    layers = list(mlp)
    if len(layers) % 2 != 1 or not all(isinstance(m, nn.Linear) for m in layers[::2]) \
            or not all(type(m) is nn.ReLU for m in layers[1::2]):
        raise ValueError(f"FastSACUpdate: the {what} MLP must be Linear, ReLU, ..., Linear; got {mlp}.")
    return [(f"{prefix}.{i}" if prefix else str(i), m) for i, m in enumerate(layers) if i % 2 == 0]


def _relu_backward_(grad: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """ReLU backward, in place: ``grad`` where the ReLU's output ``out`` is > 0, else 0."""
    return torch.ops.aten.threshold_backward.grad_input(grad, out, 0, grad_input=grad)


def _mlp_stack(ws, bs, x):
    """Stacked ReLU MLPs (one per leading index of the weights) on ``x`` ``[K, N, D]``: the output
    ``[K, N]`` (one output unit) and the layer inputs ``[x, h_1, ...]``."""
    hs = [x]
    for w, b in zip(ws[:-1], bs[:-1]):
        hs.append(torch.baddbmm(b.unsqueeze(1), hs[-1], w.transpose(1, 2)).relu_())
    w, b, h = ws[-1], bs[-1], hs[-1]  # [K, 1, H], [K, 1]: matrix-vector products (cheaper than a bmm)
    return torch.stack([torch.addmv(b[k], h[k], w[k, 0]) for k in range(len(w))]), hs


def _sac_core(aw, ab, qw, qb, tw, tb, obs, act, next_obs, reward, terminated, eps, log_alpha, target_entropy, gamma,
              act_loc, act_scale, *, sp_bias: float, sp_min: float, scale_lb: float, affine: bool,
              log_act_scale: float):
    """SACLoss v2 (L2 TD(0) critic loss summed over the Q-nets, ``alpha log pi - min_k Q_k`` actor
    loss, temperature loss) and its gradients, by hand: ``aw``/``ab`` the actor's Linear weights and
    biases, ``qw``/``qb`` (``tw``/``tb``) the stacked ``[K, ...]`` online (target) critics', ``eps``
    ``[2B, A]`` the standard-normal draws of the current (first ``B`` rows) and next actions.

    Returns ``(actor grads [w..., b...], critic grads [w..., b...], d/dlog_alpha,
    (loss_actor, loss_qvalue, loss_alpha, alpha, entropy))``."""
    B, O = obs.shape  # noqa: E741  (the docstring's shape letters)
    A = act.shape[-1]
    K = qw[0].shape[0]
    alpha = log_alpha.exp()

    # ---- actor on [current; next] observations, TanhNormal rsample + log-prob -------------------
    hs = [torch.cat([obs, next_obs], 0)]
    for w, b in zip(aw[:-1], ab[:-1]):
        hs.append(torch.addmm(b, hs[-1], w.t()).relu_())
    out = torch.addmm(ab[-1], hs[-1], aw[-1].t())
    loc, pre = out[:, :A], out[:, A:]
    sp_in = pre + sp_bias  # NormalParamExtractor: biased softplus, then clamp_min(scale_lb)
    scale_raw = torch.nn.functional.softplus(sp_in) + sp_min
    scale = scale_raw.clamp_min(scale_lb)
    u = torch.addcmul(loc, eps, scale)
    tanh_u = u.tanh()
    lim = 1.0 - torch.finfo(obs.dtype).resolution
    a = tanh_u.clamp(-lim, lim)  # SafeTanhTransform
    action = torch.addcmul(act_loc, a, act_scale) if affine else a
    # log N(u; loc, scale) - log|d tanh/du| (- log|affine scale|), as TanhNormal.rsample_and_log_prob
    d = u - loc
    lp = (d * d).div_(scale * scale).mul_(-0.5).sub_(scale.log())
    ladj = torch.nn.functional.softplus(-2.0 * u).add_(u).sub_(math.log(2.0)).mul_(-2.0)  # 2(log2 - u - sp(-2u))
    logp = lp.sub_(ladj).sum(-1) - (0.5 * math.log(2 * math.pi) * A + (log_act_scale if affine else 0.0))
    logp_cur, logp_next = logp[:B], logp[B:]

    # ---- critic target: TD(0) on min_k Q'_k(s', a') - alpha log pi(a'|s') -----------------------
    q_next, _ = _mlp_stack(tw, tb, torch.cat([next_obs, action[B:]], -1).expand(K, B, O + A))
    v_next = (q_next - alpha * logp_next).min(0)[0]
    not_terminated = (~terminated.reshape(B)).int()
    target = reward.reshape(B) + gamma * not_terminated * v_next

    # ---- online critics on [(s, a_replay); (s, a_new)]: critic loss and actor loss -------------
    xq = torch.cat([torch.cat([obs, act], -1), torch.cat([obs, action[:B]], -1)], 0)
    q_all, qh = _mlp_stack(qw, qb, xq.expand(K, 2 * B, O + A))
    td = q_all[:, :B] - target
    loss_qvalue = (td * td).sum(0).mean()
    min_q, min_idx = q_all[:, B:].min(0)
    loss_actor = (alpha * logp_cur - min_q).mean()
    loss_alpha = (-log_alpha * (logp_cur + target_entropy)).mean()

    # ---- critic backward: weight gradients from the replay rows (the actor loss sees detached
    # critic parameters), the input gradient from the new-action rows ----------------------------
    g_q = torch.cat([td * (2.0 / B), torch.zeros_like(td).scatter_(0, min_idx.unsqueeze(0), -1.0 / B)], 1)
    g_qw, g_qb = [None] * len(qw), [None] * len(qw)
    g_qw[-1] = torch.bmm(g_q[:, None, :B], qh[-1][:, :B])
    g_qb[-1] = g_q[:, :B].sum(1, keepdim=True)
    g = g_q.unsqueeze(-1) * qw[-1]  # [K, 2B, H]
    for i in range(len(qw) - 2, -1, -1):
        g = _relu_backward_(g, qh[i + 1])
        g_qw[i] = torch.bmm(g[:, :B].transpose(1, 2), qh[i][:, :B])
        g_qb[i] = g[:, :B].sum(1)
        if i > 0:
            g = torch.bmm(g, qw[i])
    g_action = torch.bmm(g[:, B:], qw[0][:, :, O:]).sum(0)  # d loss_actor / d new action [B, A]

    # ---- through the (affine) safe tanh, the reparametrization and the log-prob ----------------
    g_logp = alpha.to(obs.dtype) / B  # (alpha is float32 even for float64 networks, as in SACLoss)
    a_cur = a[:B]
    g_a = g_action * act_scale if affine else g_action
    g_u = (1.0 - a_cur * a_cur).mul_(g_a).add_(tanh_u[:B] * (2.0 * g_logp))  # d(-ladj)/du = 2 tanh(u)
    # d/dscale: the path through u (eps) and d log N / d scale = -1/scale (its u-terms cancel)
    g_scale = (g_u * eps[:B]).sub_(scale[:B].reciprocal().mul_(g_logp))
    g_scale = torch.where(scale_raw[:B] >= scale_lb, g_scale, 0.0)  # clamp_min backward
    g = torch.cat([g_u, g_scale.mul_(torch.sigmoid(sp_in[:B]))], -1)  # d/d[loc, pre]

    # ---- actor backward (current rows) -----------------------------------------------------------
    g_aw, g_ab = [None] * len(aw), [None] * len(aw)
    for i in range(len(aw) - 1, -1, -1):
        h = hs[i][:B]
        g_aw[i] = g.t().mm(h)
        g_ab[i] = g.sum(0)
        if i > 0:
            g = _relu_backward_(g.mm(aw[i]), h)
    g_log_alpha = (logp_cur + target_entropy).mean().neg().to(log_alpha.dtype)
    return ([*g_aw, *g_ab], [*g_qw, *g_qb], g_log_alpha,
            (loss_actor, loss_qvalue, loss_alpha, alpha, -logp_cur.mean()))


class FastSACUpdate:
    """The SAC update of :func:`make_expert_sac` (torchrl ``SACLoss`` v2 + Adam + ``SoftUpdate``)
    fused by hand into plain tensor operations with explicit gradients.

    Per step, with ``B`` the batch size: one actor pass over the ``2B`` stacked current and next
    observations, one target-critic pass (both Q-nets as one ``bmm``) over ``B`` next rows, one
    online-critic pass (``bmm``) over ``2B`` rows (the replay actions and the reparametrized new
    actions), their backward passes (weight gradients from the replay rows only, as the
    actor loss sees detached critic parameters), Adam through ``torch.optim.adam.adam(fused=True)``
    on the optimizer's own state and hyper-parameters, and ``torch._foreach_lerp_`` for the target
    critics. It computes what ``SACLoss`` computes (L2 TD(0) critic loss summed over the Q-nets,
    ``alpha * log_prob - min_k Q_k`` actor loss, ``-log_alpha * (log_prob + target_entropy)``),
    draws the same random numbers in the same order (the next-state noise first, then the current
    one), and agrees with it to rounding (``tests/experts/test_sac_fast_path.py``). Not implemented (the
    step falls back to the torchrl path): priority weights, loss masks, ``steps_to_next_obs``; the
    ``td_error`` priority is not written into the batch.

    Holds references only (no parameters of its own): the loss's state dict is unchanged.
    ``compile=True`` runs the gradient computation through ``torch.compile`` (fuses its element-wise
    work; ~20 % faster on CPU here, 5-30 s of compilation at the first step).
    """

    def __init__(self, loss, target_updater, optim: torch.optim.Optimizer, *, compile: bool = False):
        from torchrl.modules import TanhNormal
        from torchrl.objectives import SoftUpdate
        from torchrl.objectives.value import TD0Estimator

        def need(cond, msg):
            if not cond:
                raise ValueError(f"FastSACUpdate does not support this configuration: {msg}.")

        need(getattr(loss, "_version", None) == 2, "a SACLoss without value network")
        need(loss.loss_function == "l2", "loss_function='l2'")
        need(loss.reduction == "mean" and not loss.skip_done_states, "reduction='mean', skip_done_states=False")
        need(not loss.fixed_alpha and loss.min_log_alpha is None and loss.max_log_alpha is None,
             "a learned, unclamped temperature")
        need(not loss.delay_actor and loss.delay_qvalue, "delay_actor=False, delay_qvalue=True")
        need(loss.target_entropy is not None, "a target entropy")
        est = loss._value_estimator
        need(type(est) is TD0Estimator and not est.average_rewards, "the TD(0) value estimator")
        need(type(target_updater) is SoftUpdate and target_updater.loss_module is loss, "a SoftUpdate of this loss")
        need(type(optim) is torch.optim.Adam and len(optim.param_groups) == 1, "one torch.optim.Adam param group")
        keys = loss.tensor_keys
        need((keys.action, keys.reward, keys.done, keys.terminated, keys.state_action_value)
             == ("action", "reward", "done", "terminated", "state_action_value"), "the default tensordict keys")

        actor = loss.actor_network
        need(len(actor.in_keys) == 1, "an actor reading one observation entry")
        self.obs_key = actor.in_keys[0]
        qnet = loss.qvalue_network
        need(list(qnet.in_keys) == [self.obs_key, "action"], "a critic reading (observation, action)")
        prob = actor.module[-1]
        need(getattr(prob, "distribution_class", None) is TanhNormal, "a TanhNormal actor")
        dist_kwargs = dict(prob.distribution_kwargs)
        low, high = dist_kwargs.pop("low", -1.0), dist_kwargs.pop("high", 1.0)
        need(dist_kwargs.get("tanh_loc", False) is False and dist_kwargs.get("safe_tanh", True) is True
             and dist_kwargs.get("event_dims", 1) == 1 and set(dist_kwargs) <= {"tanh_loc", "safe_tanh",
                                                                                "event_dims", "upscale"},
             "TanhNormal(low, high) defaults")
        extractors = [m for m in actor.modules() if isinstance(m, NormalParamExtractor)]
        need(len(extractors) == 1, "one NormalParamExtractor")
        mapping = extractors[0].scale_mapping
        need(type(mapping).__name__ == "biased_softplus", "scale_mapping='biased_softplus_*'")
        self.sp_bias, self.sp_min, self.scale_lb = float(mapping.bias), float(mapping.min_val), \
            float(extractors[0].scale_lb)

        actor_params = {id(p) for p in loss.actor_network_params.values(True, True)}
        self.actor_layers = []
        for _, lin in _linears(actor, "actor"):
            need(id(lin.weight) in actor_params and id(lin.bias) in actor_params,
                 "the actor's Linear parameters being the loss's")
            self.actor_layers.append((lin.weight, lin.bias))
        self.q_layers, self.target_layers = [], []
        for name, _ in _linears(qnet, "critic"):
            key = tuple(name.split("."))
            self.q_layers.append((loss.qvalue_network_params.get((*key, "weight")),
                                  loss.qvalue_network_params.get((*key, "bias"))))
            self.target_layers.append((loss.target_qvalue_network_params.get((*key, "weight")),
                                       loss.target_qvalue_network_params.get((*key, "bias"))))
        self.action_dim = self.actor_layers[-1][0].shape[0] // 2
        self.obs_dim = self.actor_layers[0][0].shape[1]
        need(self.q_layers[0][0].shape[-1] == self.obs_dim + self.action_dim, "matching critic input size")
        need(self.q_layers[-1][0].shape[-2] == 1, "a scalar critic")
        ref = self.actor_layers[0][0]
        # TanhNormal composes an affine map after the tanh only when the bounds are not +-1; it computes
        # its loc / scale / log|scale| in the bounds' dtype (float32 kwargs even for float64 networks)
        low = torch.as_tensor(low, device=ref.device).expand(self.action_dim)
        high = torch.as_tensor(high, device=ref.device).expand(self.action_dim)
        self.affine = bool((high != 1.0).any() or (low != -1.0).any())
        act_loc, act_scale = (high + low) / 2, (high - low) / 2
        self.log_act_scale = float(act_scale.abs().log().double().sum())
        self.act_loc, self.act_scale = act_loc.to(ref.dtype), act_scale.to(ref.dtype)
        self.log_alpha = loss.log_alpha
        self.loss, self.target_updater, self.optim = loss, target_updater, optim

        grads = {id(p): g for (w, b) in self.actor_layers + self.q_layers for p, g in ((w, None), (b, None))}
        grads[id(self.log_alpha)] = None
        opt_params = list(optim.param_groups[0]["params"])
        need(len(opt_params) == len(grads) and all(id(p) in grads for p in opt_params),
             "an optimizer over exactly the loss's parameters")
        self.params = opt_params
        self.sources = [t for wb in self.q_layers for t in wb]
        self.targets = [t for wb in self.target_layers for t in wb]
        index = {id(p): i for i, p in enumerate(self.params)}
        self.actor_w, self.actor_b = [w for w, _ in self.actor_layers], [b for _, b in self.actor_layers]
        self.q_w, self.q_b = [w for w, _ in self.q_layers], [b for _, b in self.q_layers]
        self.t_w, self.t_b = [w for w, _ in self.target_layers], [b for _, b in self.target_layers]
        # the core's gradients (actor weights, actor biases, critic weights, critic biases, log_alpha)
        # in the optimizer's parameter order
        self._order = [index[id(p)] for p in (*self.actor_w, *self.actor_b, *self.q_w, *self.q_b, self.log_alpha)]
        self.consts = {"sp_bias": self.sp_bias, "sp_min": self.sp_min, "scale_lb": self.scale_lb,
                       "affine": self.affine, "log_act_scale": self.log_act_scale}
        # compile: torch.compile (inductor, static shapes) of the gradient computation, ~5-30 s at the
        # first step (and at each new batch size); the random draws stay eager (same stream)
        self._core = CompiledOrEager(_sac_core, compile, "--compile-update", "the SAC update", dynamic=False,
                                     fullgraph=True)
        self._told_fallback = False

    @property
    def compiled(self) -> bool:
        """Whether the gradient computation runs compiled (false after a failed compile)."""
        return self._core.compiled

    def supports(self, batch: TensorDictBase) -> bool:
        """Whether ``batch`` carries nothing that the fused update does not implement; the first
        batch that does is logged with the entries that send it (and later ones) to torchrl's path."""
        found = [k for k in _UNSUPPORTED_KEYS if batch.get(k, None) is not None]
        if found and not self._told_fallback:
            self._told_fallback = True
            logging.getLogger("torchrl_fmirl").info(
                f"FastSACUpdate: the batch carries {found}, which the fused update does not implement; "
                "such batches take torchrl's SACLoss path")
        return not found

    @torch.no_grad()
    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        from tensordict import TensorDict

        obs = batch.get(self.obs_key)
        nxt = batch.get("next")
        terminated = nxt.get("terminated", None)
        if terminated is None:
            terminated = nxt.get("done")
        B = obs.shape[0]
        eps = torch.empty(2 * B, self.action_dim, dtype=obs.dtype, device=obs.device)
        eps[B:].normal_()  # SACLoss draws the next-state actions first (critic target) ...
        eps[:B].normal_()  # ... then the current ones (actor loss)
        a_grads, q_grads, g_log_alpha, losses = self._core(
            self.actor_w, self.actor_b, self.q_w, self.q_b, self.t_w, self.t_b, obs, batch.get("action"),
            nxt.get(self.obs_key), nxt.get("reward"), terminated, eps, self.log_alpha, self.loss.target_entropy,
            self.loss._value_estimator.gamma, self.act_loc, self.act_scale, **self.consts)
        grads = [None] * len(self.params)
        for i, g in zip(self._order, [*a_grads, *q_grads, g_log_alpha]):
            grads[i] = g
        self._adam(grads)
        torch._foreach_lerp_(self.targets, self.sources, 1 - self.target_updater.eps)
        return TensorDict(dict(zip(("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"), losses)), [])

    def _adam(self, grads):
        """``optim.step()`` with ``grads``: torch's functional Adam (fused) on the optimizer's state."""
        from torch.optim.adam import adam

        group = self.optim.param_groups[0]
        state = self.optim.state
        exp_avgs, exp_avg_sqs, max_sqs, steps = [], [], [], []
        for p in self.params:
            st = state[p]
            if len(st) == 0:  # the lazy initialisation of torch.optim.Adam (non-fused, non-capturable)
                st["step"] = torch.tensor(0.0, dtype=torch.float32)
                st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                if group["amsgrad"]:
                    st["max_exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            exp_avgs.append(st["exp_avg"])
            exp_avg_sqs.append(st["exp_avg_sq"])
            steps.append(st["step"])
            if group["amsgrad"]:
                max_sqs.append(st["max_exp_avg_sq"])
        beta1, beta2 = group["betas"]
        adam(self.params, grads, exp_avgs, exp_avg_sqs, max_sqs, steps, fused=True, amsgrad=group["amsgrad"],
             beta1=beta1, beta2=beta2, lr=group["lr"], weight_decay=group["weight_decay"], eps=group["eps"],
             maximize=group["maximize"], decoupled_weight_decay=group.get("decoupled_weight_decay", False))
