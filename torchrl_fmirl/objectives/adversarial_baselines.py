"""Discriminator losses of the AIRL, WAIL and VAIL baselines (the paper's Appendix G), with
the expert/agent batch layout and keys of :class:`AdversarialDiscriminatorLoss`."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_fmirl._validation import get_key
from torchrl_fmirl.modules.airl import AIRLDiscriminator
from torchrl_fmirl.modules.vail import VAILDiscriminator, gaussian_kl
from torchrl_fmirl.modules.wail import WAILDiscriminator
from torchrl_fmirl.objectives.discriminator_loss import AdversarialDiscriminatorLoss, interpolate_gradient_penalty


def _require(discriminator, cls, loss_name: str) -> None:
    if not isinstance(discriminator, cls):
        raise ValueError(f"{loss_name} needs a {cls.__name__}, got {type(discriminator).__name__}.")


class AIRLDiscriminatorLoss(AdversarialDiscriminatorLoss):
    """BCE (Eq. 5) on AIRL's logit ``f(s, a, s′) − log π(a | s)`` (Eq. 45) over an expert and an
    agent batch (sizes may differ). Input (defaults shown; change with :meth:`set_keys`)::

        TensorDict({
            "expert": {"observation": (Ne, ds), "action": (Ne, da), "action_log_prob": (Ne,),
                       "next": {"observation": (Ne, ds), "terminated": (Ne, 1)}},
            "agent":  {... the same with Na ...}}, batch_size=[])

    ``action_log_prob`` is the CURRENT policy's ``log π(a | s)``: for agent data the collector's
    (the policy has not changed since collection when the discriminator is updated first), for
    expert data the actor's log-prob of the expert action (compute it with
    :func:`torchrl_fmirl.training.components.policy_log_prob`, or let
    :func:`~torchrl_fmirl.training.components.discriminator_input` do it). No gradient flows into
    the policy (the log-probs are detached).

    Outputs: ``loss_discriminator``, ``loss_gradient_penalty`` (if ``gp_coeff > 0``: on ``f`` at
    interpolates of ``(s, a, s′)``, no ``done`` mask, ``log π`` excluded: it has no
    discriminator parameters), the diagnostics of :class:`AdversarialDiscriminatorLoss`, and
    ``f_expert``/``f_agent``, ``log_prob_expert``/``log_prob_agent`` (detached means).

    Args:
        discriminator: the :class:`~torchrl_fmirl.modules.AIRLDiscriminator`.
        gp_coeff: gradient-penalty coefficient, >= 0.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl import AIRLDiscriminator, AIRLDiscriminatorLoss
        >>> def side(n):
        ...     return {"observation": torch.randn(n, 4), "action": torch.rand(n, 2), "action_log_prob": torch.zeros(n),
        ...             "next": {"observation": torch.randn(n, 4), "terminated": torch.zeros(n, 1, dtype=torch.bool)}}
        >>> loss_fn = AIRLDiscriminatorLoss(AIRLDiscriminator(4, 2, hidden_sizes=(32,)))
        >>> out = loss_fn(TensorDict({"expert": side(8), "agent": side(6)}, batch_size=[]))
        >>> out["loss_discriminator"].shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys(AdversarialDiscriminatorLoss._AcceptedKeys):
        """Keys read from the input tensordict (also those of :class:`AdversarialDiscriminatorLoss`).

        Attributes:
            expert_next_observation: ``("expert", "next", "observation")``.
            expert_done: ``("expert", "next", "terminated")`` (masks ``h(s′)``; a time-limit
                truncation is not terminal).
            expert_log_prob: ``("expert", "action_log_prob")``.
            agent_next_observation, agent_done, agent_log_prob: the same under ``"agent"``.
        """

        expert_next_observation: NestedKey = ("expert", "next", "observation")
        expert_done: NestedKey = ("expert", "next", "terminated")
        expert_log_prob: NestedKey = ("expert", "action_log_prob")
        agent_next_observation: NestedKey = ("agent", "next", "observation")
        agent_done: NestedKey = ("agent", "next", "terminated")
        agent_log_prob: NestedKey = ("agent", "action_log_prob")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, discriminator: AIRLDiscriminator, *, gp_coeff: float = 0.0):
        _require(discriminator, AIRLDiscriminator, "AIRLDiscriminatorLoss")
        super().__init__(discriminator, gp_coeff=gp_coeff)

    @property
    def in_keys(self):
        k = self.tensor_keys
        return super().in_keys + [
            k.expert_next_observation, k.expert_done, k.expert_log_prob,
            k.agent_next_observation, k.agent_done, k.agent_log_prob,
        ]

    @property
    def out_keys(self):
        return super().out_keys + ["f_expert", "f_agent", "log_prob_expert", "log_prob_agent"]

    def _read_batches(self, tensordict: TensorDictBase):
        """``(e_obs, e_act, a_obs, a_act, e_next, e_done, e_log_prob, a_next, a_done, a_log_prob)``,
        flattened to ``(N, d)`` / ``(N,)``."""
        e_obs, e_act, a_obs, a_act = super()._read_batches(tensordict)
        k, name = self.tensor_keys, type(self).__name__

        def read(key, n, width=None):
            value = get_key(tensordict, key, name)
            value = value.reshape(-1, width) if width else value.reshape(-1)
            if value.shape[0] != n:
                raise ValueError(f"{name}: {key!r} holds {value.shape[0]} transitions, expected {n}.")
            return value

        ds = e_obs.shape[-1]
        expert = (read(k.expert_next_observation, e_obs.shape[0], ds), read(k.expert_done, e_obs.shape[0]),
                  read(k.expert_log_prob, e_obs.shape[0]).detach())
        agent = (read(k.agent_next_observation, a_obs.shape[0], ds), read(k.agent_done, a_obs.shape[0]),
                 read(k.agent_log_prob, a_obs.shape[0]).detach())
        return e_obs, e_act, a_obs, a_act, *expert, *agent

    def _logits(self, e_obs, e_act, a_obs, a_act, e_next, e_done, e_lp, a_next, a_done, a_lp):
        n_e = e_obs.shape[0]
        disc = self.discriminator
        cat = torch.cat
        f = disc.f(cat((e_obs, a_obs)), cat((e_act, a_act)), cat((e_next, a_next)), cat((e_done, a_done)))
        log_prob = cat((e_lp, a_lp)).float()
        logit = f - log_prob  # Eq. 45: logit D = f − log π(a | s)
        with torch.no_grad():
            extra = dict(f_expert=f[:n_e].mean(), f_agent=f[n_e:].mean(),
                         log_prob_expert=e_lp.float().mean(), log_prob_agent=a_lp.float().mean())
        return logit[:n_e], logit[n_e:], extra

    def _penalty(self, e_obs, e_act, a_obs, a_act, e_next, e_done, e_lp, a_next, a_done, a_lp):
        disc = self.discriminator

        def score(x, next_state):
            return disc.f_normalized(x, next_state, torch.ones(x.shape[:-1], device=x.device))

        return self.gp_coeff * interpolate_gradient_penalty(
            score,
            (disc.normalize(e_obs, e_act), disc.normalize_observation(e_next)),
            (disc.normalize(a_obs, a_act), disc.normalize_observation(a_next)),
        )


class WAILDiscriminatorLoss(AdversarialDiscriminatorLoss):
    """WGAN-GP critic loss of WAIL (Eq. 43–44) over an expert and an agent batch, with the
    input layout and keys of :class:`AdversarialDiscriminatorLoss`::

        loss_discriminator    = E_agent[f(s, a)] − E_expert[f(s, a)]
        loss_gradient_penalty = λ E_x̂ (‖∇_x̂ f(x̂)‖ − 1)²,  x̂ = ε x_E + (1 − ε) x_π

    Minimizing it makes ``f`` high on expert data, so the policy's reward is ``+f``
    (``FMRewardTransform(reward_type="wail")``; Eq. 43 of the paper writes the critic with the
    opposite sign and a minimizing policy). BCE does not apply. Outputs also
    ``wasserstein_estimate`` (``E_expert f − E_agent f``, detached) and the diagnostics of
    :class:`AdversarialDiscriminatorLoss` (``logit_*`` are critic means; ``d_*`` = mean
    ``σ(f)`` and ``accuracy_*`` = sign rates are kept for loggers but have no probabilistic
    meaning).

    Args:
        discriminator: the :class:`~torchrl_fmirl.modules.WAILDiscriminator` critic.
        gp_coeff: ``λ`` (Gulrajani et al.: 10), >= 0.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl import WAILDiscriminator, WAILDiscriminatorLoss
        >>> loss_fn = WAILDiscriminatorLoss(WAILDiscriminator(4, 2, hidden_sizes=(32,)), gp_coeff=10.0)
        >>> batch = TensorDict({
        ...     "expert": {"observation": torch.randn(8, 4), "action": torch.rand(8, 2)},
        ...     "agent": {"observation": torch.randn(6, 4), "action": torch.rand(6, 2)},
        ... }, batch_size=[])
        >>> sorted(k for k in loss_fn(batch).keys() if k.startswith("loss_"))
        ['loss_discriminator', 'loss_gradient_penalty']
    """

    def __init__(self, discriminator: WAILDiscriminator, *, gp_coeff: float = 10.0):
        _require(discriminator, WAILDiscriminator, "WAILDiscriminatorLoss")
        super().__init__(discriminator, gp_coeff=gp_coeff)

    @property
    def out_keys(self):
        return super().out_keys + ["wasserstein_estimate"]

    def _objective(self, critic_e: torch.Tensor, critic_a: torch.Tensor) -> torch.Tensor:
        # Eq. 43 (critic side): min_f E_π[f] − E_E[f], each expectation a mean over its batch
        return critic_a.mean() - critic_e.mean()

    def _diagnostics(self, critic_e: torch.Tensor, critic_a: torch.Tensor) -> dict:  # type: ignore[override]
        out = super()._diagnostics(critic_e, critic_a)
        out["wasserstein_estimate"] = (critic_e.mean() - critic_a.mean()).detach()
        return out


class VAILDiscriminatorLoss(AdversarialDiscriminatorLoss):
    """VAIL's loss (Eq. 40–42, Peng et al. 2019) over an expert and an agent batch, with the
    input layout and keys of :class:`AdversarialDiscriminatorLoss`::

        loss_discriminator = BCE of Eq. 5 on logits from z ~ q(z | s, a)  (reparameterized)
        loss_bottleneck    = β · (KL̄ − I_c),  KL̄ = ½ (E_expert KL + E_agent KL)
        KL                 = KL(q(z | s, a) ‖ N(0, I))

    and, after each forward in training mode (``loss.train()``, the default) with
    ``update_beta=True``, the dual step ``β ← max(0, β + α_β (KL̄ − I_c))`` on the
    discriminator's ``beta`` buffer (the loss uses the β from before the step). Outputs also
    ``kl`` (``KL̄``), ``beta`` (the β used) and the diagnostics of
    :class:`AdversarialDiscriminatorLoss` (from the sampled logits). With ``gp_coeff > 0`` the
    penalty is on the deterministic logit (``z = μ``).

    Args:
        discriminator: the :class:`~torchrl_fmirl.modules.VAILDiscriminator`.
        information_constraint: ``I_c`` (Peng et al.: 0.5), >= 0.
        beta_lr: ``α_β`` (Peng et al.: 1e-5), >= 0.
        update_beta: apply the dual step (``False``: β stays fixed).
        gp_coeff: gradient-penalty coefficient, >= 0.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl import VAILDiscriminator, VAILDiscriminatorLoss
        >>> loss_fn = VAILDiscriminatorLoss(VAILDiscriminator(4, 2, hidden_sizes=(32,)), information_constraint=0.5)
        >>> batch = TensorDict({
        ...     "expert": {"observation": torch.randn(8, 4), "action": torch.rand(8, 2)},
        ...     "agent": {"observation": torch.randn(6, 4), "action": torch.rand(6, 2)},
        ... }, batch_size=[])
        >>> sorted(k for k in loss_fn(batch).keys() if k.startswith("loss_"))
        ['loss_bottleneck', 'loss_discriminator']
    """

    def __init__(
        self,
        discriminator: VAILDiscriminator,
        *,
        information_constraint: float = 0.5,
        beta_lr: float = 1e-5,
        update_beta: bool = True,
        gp_coeff: float = 0.0,
    ):
        _require(discriminator, VAILDiscriminator, "VAILDiscriminatorLoss")
        for name, value in (("information_constraint", information_constraint), ("beta_lr", beta_lr)):
            if not value >= 0:
                raise ValueError(f"{name} must be >= 0, got {value}.")
        super().__init__(discriminator, gp_coeff=gp_coeff)
        self.information_constraint = float(information_constraint)
        self.beta_lr = float(beta_lr)
        self.update_beta = bool(update_beta)

    @property
    def out_keys(self):
        keys = super().out_keys
        return keys[:1] + ["loss_bottleneck"] + keys[1:] + ["kl", "beta"]

    def _logits(self, e_obs, e_act, a_obs, a_act):
        n_e = e_obs.shape[0]
        disc = self.discriminator
        logit, mu, log_std = disc.latent_logit(torch.cat((e_obs, a_obs)), torch.cat((e_act, a_act)), sample=True)
        kl_each = gaussian_kl(mu, log_std)
        kl = 0.5 * (kl_each[:n_e].mean() + kl_each[n_e:].mean())  # E over ½(expert + agent) data
        beta = disc.beta.detach().clone()
        gap = kl - self.information_constraint
        extra = {"loss_bottleneck": beta * gap}  # Eq. 41–42: β (E KL(q(z|s,a) ‖ p(z)) − I_c)
        if self.update_beta and self.training:
            with torch.no_grad():  # dual ascent on β (Peng et al., Eq. 7)
                disc.beta.copy_((beta + self.beta_lr * gap.detach()).clamp_min(0.0))
        extra.update(kl=kl.detach(), beta=beta)
        return logit[:n_e], logit[n_e:], extra
