"""The losses of the online-updated FM policies (Section 4.4, Appendix D): FM-PPO, FM-A2C and
FPO, all for one :class:`~torchrl_fmirl.baselines.fm_policy.FlowMatchingRLPolicy`.

They differ in how the policy gradient is formed (Appendix D):

- **FM-PPO** (:class:`FMPPOLoss`; the paper's baseline "PPO with explicit density computation
  for importance sampling", "requires Hutchinson trace estimation"): the likelihood-ratio route
  (Eq. 14) with the CNF log-density of Eq. 20–21,
  ``log π_θ(a | s) = log p_0(x_0) − ∫_0^1 tr(∂v_θ/∂x (x_t, s, t)) dt``, computed by integrating
  the ODE BACKWARD from ``x_1 = a`` to ``x_0`` with ``K`` Euler steps and a Hutchinson estimate
  ``tr(J) ≈ mean_m εₘᵀ J εₘ`` (Rademacher probes ``εₘ``, one vector-Jacobian product each),
  differentiated through the whole path (BPTT). The old log-probability and the probes are
  stored in the rollout (:meth:`FMPPOLoss.prepare_rollout`), so at unchanged parameters the
  ratio is exactly 1. Clipped PPO objective.
- **FM-A2C** (:class:`FMA2CLoss`; "actor-critic using reparameterization without explicit
  density evaluation"): the pathwise route (Eq. 23–24), ``∇_θ J = E_ξ[∇_a Q(s, a)|_{a=Φ_θ(ξ)}
  ∂Φ_θ(ξ)/∂θ]``, by backpropagating ``−Q_φ(s, Φ_θ(ξ; s))`` through the Euler steps. ``Q_φ``
  is an action-value network fitted to the on-policy λ-returns (GAE's ``value_target``, the
  return of taking ``a`` in ``s`` and following π), next to the state-value critic of GAE.
- **FPO** (:class:`FPOLoss`; McAllister et al. 2025, "Flow Matching Policy Gradients"): no
  density at all; the ratio is ``r̂ = exp(L̂_old − L̂_θ)`` with ``L̂`` the conditional
  flow-matching loss of the taken action averaged over ``N`` draws ``(ε_i, t_i)``, the SAME
  draws for the old and the new policy (sampled once per rollout and stored in it by
  :meth:`FPOLoss.prepare_rollout`, with the old losses), in the clipped PPO objective.

Rollout keys (defaults; change with ``set_keys``), ``*B`` the batch shape:

===================== ================= ==========================================================
key                   shape             written by
===================== ================= ==========================================================
``"action"``          ``(*B, da)``      the actor: ``clip(a)``, what the env executes
``"fm_action"``       ``(*B, da)``      the actor: the unclipped sample ``a = Φ_θ(ξ; s)``
``"fm_noise"``        ``(*B, da)``      the actor: ``ξ`` (zeros when acting deterministically)
``"action_log_prob"`` ``(*B,)``         ``FMPPOLoss.prepare_rollout``: ``log π_old(a | s)``
``"fm_probe"``        ``(*B, M, da)``   ``FMPPOLoss.prepare_rollout``: Hutchinson probes
``"fpo_noise"``       ``(*B, N, da)``   ``FPOLoss.prepare_rollout``: ``ε_i``
``"fpo_time"``        ``(*B, N)``       ``FPOLoss.prepare_rollout``: ``t_i``
``"fpo_cfm_loss"``    ``(*B, N)``       ``FPOLoss.prepare_rollout``: ``ℓ_old(ε_i, t_i)``
``"advantage"``,      ``(*B, 1)``       torchrl's ``GAE`` (or ``(*B,)``)
``"value_target"``
===================== ================= ==========================================================

Use (one iteration)::

    actor = FlowMatchingRLPolicy(ds, da, steps=10, low=-1, high=1, in_keys=["observation_norm"])
    loss = FMPPOLoss(actor, critic)               # or FPOLoss(actor, critic), FMA2CLoss(actor, critic, qvalue)
    loss.set_keys(observation="observation_norm")
    batch = gae(collected_batch)                  # writes advantage / value_target
    batch = loss.prepare_rollout(batch.reshape(-1))   # old log-probs / (ε, t, ℓ_old); BEFORE any update
    for mb in minibatches(batch):
        out = loss(mb)
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from torchrl_fmirl._validation import check_finite, get_key
from torchrl_fmirl.baselines.bc import read_observation_action
from torchrl_fmirl.baselines.fm_density import (
    CFMReduction,
    TraceEstimator,
    cfm_losses,
    flow_log_prob,
    rademacher_probes,
)
from torchrl_fmirl.baselines.fm_policy import flow_model_of


def _per_sample(value: torch.Tensor, batch: torch.Size, name: str) -> torch.Tensor:
    """``(*B,)`` or ``(*B, 1)`` → ``(*B,)``."""
    if value.shape == batch:
        return value
    if value.shape == (*batch, 1):
        return value.squeeze(-1)
    raise ValueError(f"{name} must have shape {tuple(batch)} or {(*batch, 1)}, got {tuple(value.shape)}.")


class _FMPolicyLoss(LossModule):
    """Shared pieces: the FM policy, the state-value critic and its regression loss."""

    @dataclass
    class _AcceptedKeys:
        """Keys read from the input tensordict.

        Attributes:
            observation: the policy's observation (what its ``in_keys`` read); defaults to
                ``"observation"``.
            action: the UNCLIPPED sampled action; defaults to ``"fm_action"``.
            advantage: GAE's advantage; defaults to ``"advantage"``.
            value_target: GAE's λ-return; defaults to ``"value_target"``.
            value: the critic's output key; defaults to ``"state_value"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "fm_action"
        advantage: NestedKey = "advantage"
        value_target: NestedKey = "value_target"
        value: NestedKey = "state_value"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, actor_network: nn.Module, critic_network: TensorDictModule, *, critic_coeff: float = 0.5):
        super().__init__()
        self.model = flow_model_of(actor_network)
        if not isinstance(critic_network, TensorDictModule):
            raise TypeError(f"critic_network must be a TensorDictModule (e.g. torchrl's ValueOperator), "
                            f"got {type(critic_network).__name__}.")
        if not critic_coeff >= 0:
            raise ValueError(f"critic_coeff must be >= 0, got {critic_coeff}.")
        self.actor_network = actor_network  # the live actor: the loss's parameters ARE the policy's
        self.critic_network = critic_network
        self.critic_coeff = float(critic_coeff)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _inputs(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw observation ``(*B, ds)`` and unclipped action ``(*B, da)``, detached and checked."""
        obs, act = read_observation_action(tensordict, self.tensor_keys.observation, self.tensor_keys.action,
                                           self.model, type(self).__name__)
        check_finite(act, "action")
        return obs, act

    def _target(self, tensordict: TensorDictBase, key: NestedKey, batch: torch.Size) -> torch.Tensor:
        return _per_sample(get_key(tensordict, key, type(self).__name__).detach().float(), batch, str(key))

    def _critic_loss(self, tensordict: TensorDictBase, batch: torch.Size) -> torch.Tensor:
        """``critic_coeff · mean (V_ψ(s) − G^λ)²`` (PPO's value regression)."""
        target = self._target(tensordict, self.tensor_keys.value_target, batch)
        value = self._evaluate(self.critic_network, tensordict.select(*self.critic_network.in_keys),
                               self.tensor_keys.value)
        return self.critic_coeff * (_per_sample(value, batch, "critic output") - target).pow(2).mean()

    @staticmethod
    def _evaluate(module: TensorDictModule, td: TensorDictBase, key: NestedKey, params: dict | None = None):
        td = td.copy()
        out = module(td) if params is None else torch.func.functional_call(module, params, (td,))
        value = out.get(key, None)
        if value is None:
            raise ValueError(f"{type(module).__name__} did not write {key!r} (its out_keys: {module.out_keys}); "
                             "point the loss at its output with set_keys(...).")
        return value

    def _advantage(self, tensordict: TensorDictBase, batch: torch.Size) -> torch.Tensor:
        adv = self._target(tensordict, self.tensor_keys.advantage, batch)
        if self.normalize_advantage and adv.numel() > 1:
            adv = (adv - adv.mean()) / adv.std().clamp_min(1e-8)
        return adv

    def prepare_rollout(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the old-policy quantities this loss needs into the collected batch (in place,
        also returned). Call it once per batch, with the parameters that collected it (before
        the first update on it)."""
        return tensordict


class _ClippedRatioLoss(_FMPolicyLoss):
    def __init__(self, actor_network, critic_network, *, clip_epsilon: float, critic_coeff: float,
                 normalize_advantage: bool):
        super().__init__(actor_network, critic_network, critic_coeff=critic_coeff)
        if not 0 < clip_epsilon < 1:
            raise ValueError(f"clip_epsilon must lie in (0, 1), got {clip_epsilon}.")
        self.clip_epsilon = float(clip_epsilon)
        self.normalize_advantage = bool(normalize_advantage)

    def _clipped_objective(self, log_ratio: torch.Tensor, advantage: torch.Tensor) -> dict:
        """PPO-clip: ``−E[min(r A, clip(r, 1 − ε, 1 + ε) A)]`` (Schulman et al. 2017, Eq. 7)."""
        ratio = log_ratio.exp()
        eps = self.clip_epsilon
        surrogate = torch.minimum(ratio * advantage, ratio.clamp(1 - eps, 1 + eps) * advantage)
        with torch.no_grad():
            diag = {
                "ratio": ratio.mean(),
                "kl_approx": ((ratio - 1) - log_ratio).mean(),  # k3 estimator of KL(old ‖ new)
                "clip_fraction": ((ratio - 1).abs() > eps).float().mean(),
            }
        return {"loss_objective": -surrogate.mean(), **diag}


class FMPPOLoss(_ClippedRatioLoss):
    """FM-PPO: PPO-clip with the FM policy's log-density from Eq. 21 (Hutchinson trace).

    ``ratio = exp(log π_θ(a | s) − log π_old(a | s))`` for the stored unclipped action ``a``;
    ``log π_θ`` by :func:`flow_log_prob` (``K`` backward Euler steps, BPTT), ``log π_old`` and
    the Hutchinson probes written into the rollout by :meth:`prepare_rollout`.

    Outputs: ``loss_objective`` (PPO-clip), ``loss_critic``, ``loss_entropy``
    (``entropy_coeff · E[log π_θ(a | s)]``, a sample estimate of −entropy), and the detached
    diagnostics ``entropy`` (``−E[log π_θ(a | s)]``), ``ratio``, ``kl_approx``, ``clip_fraction``.
    Gradients: ``loss_objective`` and ``loss_entropy`` reach only the policy, ``loss_critic``
    only the critic (all inputs are detached).

    Args:
        actor_network: a :class:`FlowMatchingRLPolicy` (or anything :func:`flow_model_of` accepts).
        critic_network: ``V_ψ(s)``, a ``TensorDictModule`` writing ``state_value``.
        num_probes: Hutchinson probes ``M`` per sample (the paper's ``K`` of Eq. 22).
        trace_estimator: ``"hutchinson"`` (the paper) or ``"exact"`` (``da`` VJPs per step; no probes stored).
        clip_epsilon, entropy_coeff, critic_coeff, normalize_advantage: as torchrl's ``ClipPPOLoss``.
    """

    @dataclass
    class _AcceptedKeys(_FMPolicyLoss._AcceptedKeys):
        """Shared keys plus:

        Attributes:
            sample_log_prob: ``log π_old(a | s)`` ``(*B,)``; defaults to ``"action_log_prob"``.
            probe: the Hutchinson probes ``(*B, M, da)``; defaults to ``"fm_probe"``.
        """

        sample_log_prob: NestedKey = "action_log_prob"
        probe: NestedKey = "fm_probe"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, actor_network, critic_network, *, num_probes: int = 1,
                 trace_estimator: TraceEstimator = "hutchinson", clip_epsilon: float = 0.2,
                 entropy_coeff: float = 0.0, critic_coeff: float = 0.5, normalize_advantage: bool = True):
        super().__init__(actor_network, critic_network, clip_epsilon=clip_epsilon, critic_coeff=critic_coeff,
                         normalize_advantage=normalize_advantage)
        if trace_estimator not in ("hutchinson", "exact"):
            raise ValueError(f"trace_estimator must be 'hutchinson' or 'exact', got {trace_estimator!r}.")
        if int(num_probes) < 1:
            raise ValueError(f"num_probes must be >= 1, got {num_probes}.")
        if not entropy_coeff >= 0:
            raise ValueError(f"entropy_coeff must be >= 0, got {entropy_coeff}.")
        self.num_probes = int(num_probes)
        self.trace_estimator = trace_estimator
        self.entropy_coeff = float(entropy_coeff)

    @property
    def in_keys(self):
        k = self.tensor_keys
        keys = [k.observation, k.action, k.sample_log_prob, k.advantage, k.value_target]
        return keys + [k.probe] if self.trace_estimator == "hutchinson" else keys

    @property
    def out_keys(self):
        return ["loss_objective", "loss_critic", "loss_entropy", "entropy", "ratio", "kl_approx", "clip_fraction"]

    def _probes(self, tensordict: TensorDictBase, batch: torch.Size) -> torch.Tensor | None:
        if self.trace_estimator == "exact":
            return None
        return get_key(tensordict, self.tensor_keys.probe, type(self).__name__).detach()

    def log_prob(self, tensordict: TensorDictBase, *, create_graph: bool = True) -> torch.Tensor:
        """``log π_θ(a | s)`` ``(*B,)`` of the batch's stored actions, with its stored probes."""
        obs, act = self._inputs(tensordict)
        return flow_log_prob(self.model, obs, act, self._probes(tensordict, act.shape[:-1]), create_graph=create_graph)

    @torch.no_grad()
    def prepare_rollout(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Draw the Hutchinson probes (unless present) and write them and
        ``log π_old(a | s)`` (the current parameters) into ``tensordict``."""
        obs, act = self._inputs(tensordict)
        batch = act.shape[:-1]
        if self.trace_estimator == "hutchinson" and self.tensor_keys.probe not in tensordict.keys(True):
            tensordict.set(self.tensor_keys.probe, rademacher_probes(batch, self.num_probes, self.model.action_dim,
                                                                     device=act.device))
        logp = flow_log_prob(self.model, obs, act, self._probes(tensordict, batch), create_graph=False)
        tensordict.set(self.tensor_keys.sample_log_prob, logp)
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, act = self._inputs(tensordict)
        batch = act.shape[:-1]
        old = self._target(tensordict, self.tensor_keys.sample_log_prob, batch)
        logp = flow_log_prob(self.model, obs, act, self._probes(tensordict, batch), create_graph=True)
        out = self._clipped_objective(logp - old, self._advantage(tensordict, batch))
        out["loss_critic"] = self._critic_loss(tensordict, batch)
        out["loss_entropy"] = self.entropy_coeff * logp.mean()  # −coeff · Ĥ, Ĥ = −E[log π_θ(a | s)]
        out["entropy"] = -logp.detach().mean()
        return TensorDict(out, batch_size=[])


class FPOLoss(_ClippedRatioLoss):
    """FPO (McAllister et al. 2025): PPO-clip with the flow-matching ratio proxy.

    ``r̂ = exp(mean_i ℓ_old(ε_i, t_i) − mean_i ℓ_θ(ε_i, t_i))`` (FPO's Eq. for ``r̂^FPO``; the
    Monte Carlo mean is taken before the exponential), ``ℓ`` the CFM loss of the stored
    unclipped action (:func:`cfm_losses`), ``(ε_i, t_i)`` and ``ℓ_old`` drawn and stored once per
    rollout by :meth:`prepare_rollout` and reused for every epoch and minibatch.

    Outputs: ``loss_objective``, ``loss_critic``, and the detached ``ratio``, ``kl_approx``
    (of the proxy ratio), ``clip_fraction``, ``cfm_loss`` (``mean ℓ_θ``). Gradients:
    ``loss_objective`` reaches only the policy, ``loss_critic`` only the critic.

    Args:
        actor_network, critic_network: as :class:`FMPPOLoss`.
        num_samples: ``N`` draws ``(ε, t)`` per action (FPO's ``N_mc``).
        cfm_reduction: ``"mean"`` (FPO's reference code) or ``"sum"`` over action dimensions.
        clip_epsilon, critic_coeff, normalize_advantage: PPO's.
    """

    @dataclass
    class _AcceptedKeys(_FMPolicyLoss._AcceptedKeys):
        """Shared keys plus:

        Attributes:
            cfm_noise: ``ε_i`` ``(*B, N, da)``; defaults to ``"fpo_noise"``.
            cfm_time: ``t_i`` ``(*B, N)``; defaults to ``"fpo_time"``.
            cfm_loss_old: ``ℓ_old(ε_i, t_i)`` ``(*B, N)``; defaults to ``"fpo_cfm_loss"``.
        """

        cfm_noise: NestedKey = "fpo_noise"
        cfm_time: NestedKey = "fpo_time"
        cfm_loss_old: NestedKey = "fpo_cfm_loss"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, actor_network, critic_network, *, num_samples: int = 8, cfm_reduction: CFMReduction = "mean",
                 clip_epsilon: float = 0.05, critic_coeff: float = 0.5, normalize_advantage: bool = True):
        super().__init__(actor_network, critic_network, clip_epsilon=clip_epsilon, critic_coeff=critic_coeff,
                         normalize_advantage=normalize_advantage)
        if int(num_samples) < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples}.")
        if cfm_reduction not in ("mean", "sum"):
            raise ValueError(f"cfm_reduction must be 'mean' or 'sum', got {cfm_reduction!r}.")
        self.num_samples = int(num_samples)
        self.cfm_reduction = cfm_reduction

    @property
    def in_keys(self):
        k = self.tensor_keys
        return [k.observation, k.action, k.cfm_noise, k.cfm_time, k.cfm_loss_old, k.advantage, k.value_target]

    @property
    def out_keys(self):
        return ["loss_objective", "loss_critic", "ratio", "kl_approx", "clip_fraction", "cfm_loss"]

    def _draws(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        name = type(self).__name__
        return (get_key(tensordict, self.tensor_keys.cfm_noise, name).detach(),
                get_key(tensordict, self.tensor_keys.cfm_time, name).detach())

    def cfm_losses(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``ℓ_θ(ε_i, t_i)`` ``(*B, N)`` with the batch's stored draws and the current parameters."""
        obs, act = self._inputs(tensordict)
        noise, time = self._draws(tensordict)
        return cfm_losses(self.model, obs, act, noise, time, reduction=self.cfm_reduction)

    @torch.no_grad()
    def prepare_rollout(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Draw ``ε_i ~ N(0, I)`` and ``t_i ~ U[0, 1]`` (``N`` per action, unless present) and
        write them and ``ℓ_old(ε_i, t_i)`` (the current parameters) into ``tensordict``."""
        obs, act = self._inputs(tensordict)
        batch, k = act.shape[:-1], self.tensor_keys
        present = tensordict.keys(True)
        if k.cfm_noise not in present or k.cfm_time not in present:
            tensordict.set(k.cfm_noise, torch.randn(*batch, self.num_samples, self.model.action_dim, device=act.device))
            tensordict.set(k.cfm_time, torch.rand(*batch, self.num_samples, device=act.device))
        tensordict.set(k.cfm_loss_old, self.cfm_losses(tensordict))
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, act = self._inputs(tensordict)
        batch = act.shape[:-1]
        new = self.cfm_losses(tensordict)
        old = get_key(tensordict, self.tensor_keys.cfm_loss_old, type(self).__name__).detach()
        if old.shape != new.shape:
            raise ValueError(f"{self.tensor_keys.cfm_loss_old!r} must have shape {tuple(new.shape)}, "
                             f"got {tuple(old.shape)}.")
        log_ratio = (old - new).mean(-1)  # FPO: log r̂ = L̂_old(ε, t) − L̂_θ(ε, t), same (ε, t)
        out = self._clipped_objective(log_ratio, self._advantage(tensordict, batch))
        out["loss_critic"] = self._critic_loss(tensordict, batch)
        out["cfm_loss"] = new.detach().mean()
        return TensorDict(out, batch_size=[])


class FMA2CLoss(_FMPolicyLoss):
    """FM-A2C: the pathwise (reparameterised) actor-critic update of Appendix D, Eq. 23–24.

    ``loss_objective = −E_{s, ξ~N(0,I)}[Q_φ(s, Φ_θ(ξ; s))]`` with FRESH ``ξ`` for each call and
    ``Φ_θ`` the policy's ``K`` Euler steps, differentiated through the solver (BPTT);
    ``Q_φ``'s parameters are detached there, so the objective's gradient reaches only the
    policy. ``loss_critic = critic_coeff · (E(V_ψ(s) − G^λ)² + E(Q_φ(s, a) − G^λ)²)`` fits
    both critics to GAE's λ-return of the taken (unclipped) action; its gradient reaches only
    ``V_ψ`` and ``Q_φ``. Diagnostics: ``q_value`` (``E Q_φ(s, Φ_θ(ξ; s))``) and ``advantage``
    (``E[Q_φ(s, Φ_θ(ξ)) − V_ψ(s)]``), detached. No density is evaluated.

    Args:
        actor_network: the FM policy.
        critic_network: ``V_ψ(s)`` (writes ``state_value``), the value network of GAE.
        qvalue_network: ``Q_φ(s, a)``, a ``TensorDictModule`` whose ``in_keys`` contain the
            loss's ``action`` key (:func:`make_action_value_network`), writing
            ``state_action_value``.
        critic_coeff: weight of ``loss_critic``.
    """

    @dataclass
    class _AcceptedKeys(_FMPolicyLoss._AcceptedKeys):
        """Shared keys (``advantage`` unused) plus:

        Attributes:
            state_action_value: ``Q_φ``'s output; defaults to ``"state_action_value"``.
        """

        state_action_value: NestedKey = "state_action_value"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, actor_network, critic_network, qvalue_network: TensorDictModule, *, critic_coeff: float = 0.5):
        super().__init__(actor_network, critic_network, critic_coeff=critic_coeff)
        if not isinstance(qvalue_network, TensorDictModule):
            raise TypeError(f"qvalue_network must be a TensorDictModule, got {type(qvalue_network).__name__}.")
        self.qvalue_network = qvalue_network

    @property
    def in_keys(self):
        k = self.tensor_keys
        return [k.observation, k.action, k.value_target]

    @property
    def out_keys(self):
        return ["loss_objective", "loss_critic", "q_value", "advantage"]

    def _q_input(self, tensordict: TensorDictBase, action: torch.Tensor) -> TensorDictBase:
        key = self.tensor_keys.action
        if key not in self.qvalue_network.in_keys:
            raise ValueError(f"qvalue_network reads {self.qvalue_network.in_keys}, which lacks the loss's action key "
                             f"{key!r}; build it with make_action_value_network(action_key=...) "
                             "or set_keys(action=...).")
        others = [k for k in self.qvalue_network.in_keys if k != key]
        td = tensordict.select(*others).copy()
        td.set(key, action)
        return td

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, act = self._inputs(tensordict)
        batch = act.shape[:-1]
        target = self._target(tensordict, self.tensor_keys.value_target, batch)
        sav = self.tensor_keys.state_action_value
        # actor: Eq. 23-24, ∇θ E[Q(s, Φθ(ξ; s))], Q's parameters detached
        xi = torch.randn(*batch, self.model.action_dim, device=act.device)
        a_theta = self.model.integrate(obs, xi)
        frozen = {name: p.detach() for name, p in self.qvalue_network.named_parameters()}
        q_pi = _per_sample(self._evaluate(self.qvalue_network, self._q_input(tensordict, a_theta), sav, frozen),
                           batch, "qvalue output")
        # critics: regression of V(s) and Q(s, a) on the λ-return
        q_taken = _per_sample(self._evaluate(self.qvalue_network, self._q_input(tensordict, act), sav), batch,
                              "qvalue output")
        value = _per_sample(self._evaluate(self.critic_network, tensordict.select(*self.critic_network.in_keys),
                                           self.tensor_keys.value), batch, "critic output")
        loss_critic = self.critic_coeff * ((value - target).pow(2).mean() + (q_taken - target).pow(2).mean())
        return TensorDict({
            "loss_objective": -q_pi.mean(),
            "loss_critic": loss_critic,
            "q_value": q_pi.detach().mean(),
            "advantage": (q_pi - value).detach().mean(),
        }, batch_size=[])


FM_RL_LOSSES = {"fm_ppo": FMPPOLoss, "fm_a2c": FMA2CLoss, "fpo": FPOLoss}


def make_fm_policy_loss(algo: str, actor_network, critic_network, qvalue_network=None, **kwargs) -> _FMPolicyLoss:
    """``"fm_ppo"`` → :class:`FMPPOLoss`, ``"fpo"`` → :class:`FPOLoss`, ``"fm_a2c"`` →
    :class:`FMA2CLoss` (needs ``qvalue_network``); ``kwargs`` go to the loss."""
    if algo not in FM_RL_LOSSES:
        raise ValueError(f"Unknown FM-policy algorithm {algo!r}; expected one of {sorted(FM_RL_LOSSES)}.")
    if algo == "fm_a2c":
        if qvalue_network is None:
            raise ValueError("fm_a2c needs a qvalue_network (make_action_value_network).")
        return FMA2CLoss(actor_network, critic_network, qvalue_network, **kwargs)
    if qvalue_network is not None:
        raise ValueError(f"{algo} takes no qvalue_network.")
    return FM_RL_LOSSES[algo](actor_network, critic_network, **kwargs)
