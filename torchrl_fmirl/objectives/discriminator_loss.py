"""``FlowMatchingDiscriminatorLoss``: trains the FM-enhanced discriminator (Eq. 5 on Eq. 10)."""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch.nn import functional as F
from torchrl.objectives import LossModule

from torchrl_fmirl._validation import get_key
from torchrl_fmirl.modules.base import StateActionDiscriminator
from torchrl_fmirl.modules.discriminator import EXPERT, FlowMatchingDiscriminator  # noqa: F401


def discriminator_bce(logit_expert: torch.Tensor, logit_agent: torch.Tensor) -> torch.Tensor:
    """Eq. 5 as a BCE on logits: ``E_expert[−log D] + E_agent[−log(1 − D)]`` with
    ``D = σ(logit)``. Each expectation is a mean over its own batch, so the batches may differ
    in size; the log-sigmoid form never takes the log of a probability."""
    return F.softplus(-logit_expert).mean() + F.softplus(logit_agent).mean()


def interpolate_gradient_penalty(
    score: Callable[..., torch.Tensor],
    expert_inputs: Sequence[torch.Tensor],
    agent_inputs: Sequence[torch.Tensor],
) -> torch.Tensor:
    """``E (‖∇ score(x̂)‖ − 1)²`` on random interpolates ``x̂ = ε x_E + (1 − ε) x_π`` of expert
    and agent points (Eq. 44, WGAN-GP), ``ε ~ U[0, 1]`` one per pair and shared by all inputs;
    the gradient norm is taken over all inputs together. ``score(*x̂) -> (n,)``; uses the first
    ``n = min(N_expert, N_agent)`` rows of each ``(N, d_i)`` input."""
    n = min(expert_inputs[0].shape[0], agent_inputs[0].shape[0])
    eps = torch.rand(n, 1, device=expert_inputs[0].device)
    x_hat = [
        (eps * e[:n].detach() + (1 - eps) * a[:n].detach()).requires_grad_(True)
        for e, a in zip(expert_inputs, agent_inputs)
    ]
    grads = torch.autograd.grad(score(*x_hat).sum(), x_hat, create_graph=True)
    return (torch.cat(grads, dim=-1).norm(2, dim=-1) - 1.0).pow(2).mean()


def logit_gradient_penalty(
    discriminator: StateActionDiscriminator,
    expert_x: torch.Tensor,
    agent_x: torch.Tensor,
    **logit_kwargs,
) -> torch.Tensor:
    """``E (‖∇_x logit(x̂)‖ − 1)²`` on random interpolates ``x̂`` of expert and agent points
    (model space), as in the GAIL/WGAN-GP penalties of the baselines; uses the first
    ``min(N_expert, N_agent)`` points of each batch."""

    def score(x_hat: torch.Tensor) -> torch.Tensor:
        return discriminator.logit(*discriminator.denormalize(x_hat), **logit_kwargs)

    return interpolate_gradient_penalty(score, (expert_x,), (agent_x,))


class AdversarialDiscriminatorLoss(LossModule):
    """BCE (Eq. 5) for any :class:`StateActionDiscriminator` whose logit needs only ``(s, a)``
    (GAIL's MLP, DRAIL, FM; the base of the AIRL/WAIL/VAIL losses) over an
    expert batch and an agent batch, of any (possibly different) sizes, read from one
    tensordict (defaults shown; change with :meth:`set_keys`)::

        TensorDict({"expert": {"observation": (Ne, ds), "action": (Ne, da)},
                    "agent":  {"observation": (Na, ds), "action": (Na, da)}}, batch_size=[])

    Outputs: ``loss_discriminator`` (BCE on logits: expert → 1, agent → 0, each side a mean),
    ``loss_gradient_penalty`` if ``gp_coeff > 0``, and detached ``d_expert``/``d_agent`` (mean
    D), ``accuracy_expert``/``accuracy_agent``, ``logit_expert``/``logit_agent``.

    torchrl's ``GAILLoss`` is not reused: it applies ``BCELoss`` to probabilities (saturating
    in float32 for confident discriminators) and needs both batches of equal size in one
    tensordict.

    Args:
        discriminator: the shared discriminator.
        gp_coeff: gradient-penalty coefficient (schedulable), >= 0.
        logit_kwargs: options forwarded to ``discriminator.logit`` (e.g. ``num_samples``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl import AdversarialDiscriminatorLoss, GAILDiscriminator
        >>> loss_fn = AdversarialDiscriminatorLoss(GAILDiscriminator(4, 2, hidden_sizes=(32,)), gp_coeff=10.0)
        >>> batch = TensorDict({
        ...     "expert": {"observation": torch.randn(8, 4), "action": torch.rand(8, 2)},
        ...     "agent": {"observation": torch.randn(6, 4), "action": torch.rand(6, 2)},
        ... }, batch_size=[])
        >>> sorted(k for k in loss_fn(batch).keys() if k.startswith("loss_"))
        ['loss_discriminator', 'loss_gradient_penalty']
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read from the input tensordict.

        Attributes:
            expert_observation: defaults to ``("expert", "observation")``.
            expert_action: defaults to ``("expert", "action")``.
            agent_observation: defaults to ``("agent", "observation")``.
            agent_action: defaults to ``("agent", "action")``.
        """

        expert_observation: NestedKey = ("expert", "observation")
        expert_action: NestedKey = ("expert", "action")
        agent_observation: NestedKey = ("agent", "observation")
        agent_action: NestedKey = ("agent", "action")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    _schedulable_buffers = frozenset({"gp_coeff"})

    def __init__(self, discriminator: StateActionDiscriminator, *, gp_coeff: float = 0.0,
                 logit_kwargs: dict | None = None):
        super().__init__()
        if gp_coeff < 0:
            raise ValueError(f"gp_coeff must be >= 0, got {gp_coeff}.")
        self.discriminator = discriminator
        self.logit_kwargs = dict(logit_kwargs or {})
        self.register_coeff_buffer("gp_coeff", float(gp_coeff))

    @property
    def in_keys(self):
        k = self.tensor_keys
        return [k.expert_observation, k.expert_action, k.agent_observation, k.agent_action]

    @property
    def out_keys(self):
        keys = ["loss_discriminator"] + (["loss_gradient_penalty"] if self.gp_coeff > 0 else [])
        return keys + ["d_expert", "d_agent", "accuracy_expert", "accuracy_agent", "logit_expert", "logit_agent"]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _read_batches(self, tensordict: TensorDictBase):
        """Expert and agent (observation, action), flattened to ``(N, d)``, detached (only the
        discriminator learns from this loss, never whatever produced the batches); non-empty."""
        k, name = self.tensor_keys, type(self).__name__
        e_obs, e_act = get_key(tensordict, k.expert_observation, name), get_key(tensordict, k.expert_action, name)
        a_obs, a_act = get_key(tensordict, k.agent_observation, name), get_key(tensordict, k.agent_action, name)
        e_obs, e_act = e_obs.detach().reshape(-1, e_obs.shape[-1]), e_act.detach().reshape(-1, e_act.shape[-1])
        a_obs, a_act = a_obs.detach().reshape(-1, a_obs.shape[-1]), a_act.detach().reshape(-1, a_act.shape[-1])
        if e_obs.shape[0] == 0 or a_obs.shape[0] == 0:
            raise ValueError(f"Empty batch: {e_obs.shape[0]} expert and {a_obs.shape[0]} agent samples.")
        return e_obs, e_act, a_obs, a_act

    @staticmethod
    def _diagnostics(logit_e: torch.Tensor, logit_a: torch.Tensor) -> dict:
        with torch.no_grad():
            return dict(
                d_expert=torch.sigmoid(logit_e).mean(), d_agent=torch.sigmoid(logit_a).mean(),
                accuracy_expert=(logit_e > 0).float().mean(), accuracy_agent=(logit_a < 0).float().mean(),
                logit_expert=logit_e.mean(), logit_agent=logit_a.mean(),
            )

    def _penalty(self, e_obs, e_act, a_obs, a_act) -> torch.Tensor:
        disc = self.discriminator
        return self.gp_coeff * logit_gradient_penalty(
            disc, disc.normalize(e_obs, e_act), disc.normalize(a_obs, a_act), **self.logit_kwargs
        )

    def _logits(self, e_obs, e_act, a_obs, a_act) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """``(logit_expert, logit_agent, extra outputs)`` from the batches of :meth:`_read_batches`
        (one network pass for both); subclasses add terms (e.g. VAIL's bottleneck)."""
        n_e = e_obs.shape[0]
        logit = self.discriminator.logit(torch.cat((e_obs, a_obs)), torch.cat((e_act, a_act)), **self.logit_kwargs)
        return logit[:n_e], logit[n_e:], {}

    def _objective(self, logit_e: torch.Tensor, logit_a: torch.Tensor) -> torch.Tensor:
        """``loss_discriminator``: the BCE of Eq. 5 (WAIL: the critic loss)."""
        return discriminator_bce(logit_e, logit_a)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batches = self._read_batches(tensordict)
        logit_e, logit_a, extra = self._logits(*batches)
        out = {"loss_discriminator": self._objective(logit_e, logit_a), **extra}
        if self.gp_coeff > 0:
            out["loss_gradient_penalty"] = self._penalty(*batches)
        out.update(self._diagnostics(logit_e, logit_a))
        return TensorDict(out, batch_size=[])

    @staticmethod
    def make_input(expert: TensorDictBase | Mapping, agent: TensorDictBase | Mapping) -> TensorDict:
        """Pack an expert batch and an agent batch (any batch sizes) into one input tensordict
        under the default ``"expert"`` / ``"agent"`` keys."""
        return TensorDict({"expert": expert, "agent": agent}, batch_size=[])


class FlowMatchingDiscriminatorLoss(AdversarialDiscriminatorLoss):
    """Discriminator loss of FM-IRL over an expert batch and an agent batch.

    The input is one tensordict holding both batches, of any (possibly different) sizes, under
    nested keys (defaults shown; change with :meth:`set_keys`)::

        TensorDict({"expert": {"observation": (Ne, ds), "action": (Ne, da)},
                    "agent":  {"observation": (Na, ds), "action": (Na, da)}}, batch_size=[])

    Outputs (scalars):

    - ``loss_discriminator``: BCE of Eq. 5 on ``D`` of Eq. 10 (expert → 1, agent → 0), with
      ``Dist`` estimated by ``num_samples`` Monte Carlo draws (default 1, as the authors train).
    - ``loss_fm_bc`` (if ``fm_bc_coeff > 0``): ``fm_bc_coeff ×`` Eq. 27 on expert data with
      ``c = 1`` (the authors' code adds it with coefficient 1.0).
    - ``loss_fm_agent`` (if ``fm_agent_coeff > 0``): the same on agent data with ``c = 0``.
    - ``loss_gradient_penalty`` (if ``gp_coeff > 0``): see :func:`logit_gradient_penalty`.
    - detached diagnostics: ``d_expert``/``d_agent`` (mean ``D``), ``accuracy_expert``/
      ``accuracy_agent``, ``logit_expert``/``logit_agent``, ``dist1_expert``, ``dist0_expert``,
      ``dist1_agent``, ``dist0_agent`` (mean ``Dist`` per label and batch).

    Only the discriminator's parameters receive gradients. Sum the ``loss_*`` entries to train.

    Args:
        discriminator: the :class:`FlowMatchingDiscriminator` (the same live object the
            reward transform and the generator use).
        num_samples: ``S`` for the Dist estimate inside the BCE.
        fm_bc_coeff, fm_agent_coeff, gp_coeff: coefficients (schedulable buffers), >= 0.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl import FlowMatchingDiscriminator, FlowMatchingDiscriminatorLoss
        >>> disc = FlowMatchingDiscriminator(4, 2, hidden_dim=32, num_layers=2)
        >>> loss_fn = FlowMatchingDiscriminatorLoss(disc, fm_bc_coeff=1.0)
        >>> batch = TensorDict({
        ...     "expert": {"observation": torch.randn(8, 4), "action": torch.rand(8, 2)},
        ...     "agent": {"observation": torch.randn(6, 4), "action": torch.rand(6, 2)},
        ... }, batch_size=[])
        >>> out = loss_fn(batch)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_discriminator', 'loss_fm_bc']
        >>> sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        >>> loss_fn.set_keys(expert_observation=("demo", "obs"))  # read the expert batch elsewhere
        >>> loss_fn.tensor_keys.expert_observation
        ('demo', 'obs')
    """

    _schedulable_buffers = frozenset({"fm_bc_coeff", "fm_agent_coeff", "gp_coeff"})
    discriminator: FlowMatchingDiscriminator  # narrower than the base's StateActionDiscriminator

    def __init__(
        self,
        discriminator: FlowMatchingDiscriminator,
        *,
        num_samples: int = 1,
        fm_bc_coeff: float = 0.0,
        fm_agent_coeff: float = 0.0,
        gp_coeff: float = 0.0,
    ):
        if int(num_samples) < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples}.")
        for name, value in (("fm_bc_coeff", fm_bc_coeff), ("fm_agent_coeff", fm_agent_coeff)):
            if value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}.")
        super().__init__(discriminator, gp_coeff=gp_coeff, logit_kwargs={"num_samples": int(num_samples)})
        self.num_samples = int(num_samples)
        self.register_coeff_buffer("fm_bc_coeff", float(fm_bc_coeff))
        self.register_coeff_buffer("fm_agent_coeff", float(fm_agent_coeff))

    @property
    def out_keys(self):
        keys = ["loss_discriminator"]
        if self.fm_bc_coeff > 0:
            keys.append("loss_fm_bc")
        if self.fm_agent_coeff > 0:
            keys.append("loss_fm_agent")
        if self.gp_coeff > 0:
            keys.append("loss_gradient_penalty")
        return keys + [
            "d_expert", "d_agent", "accuracy_expert", "accuracy_agent", "logit_expert",
            "logit_agent", "dist1_expert", "dist0_expert", "dist1_agent", "dist0_agent",
        ]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        e_obs, e_act, a_obs, a_act = self._read_batches(tensordict)
        disc = self.discriminator
        n_e = e_obs.shape[0]
        # one pass through the network for both batches and both labels
        dist = disc.distance(
            torch.cat((e_obs.float(), a_obs.float())), torch.cat((e_act.float(), a_act.float())),
            None, num_samples=self.num_samples,
        )
        logit = (dist[:, 0] - dist[:, 1]) / disc.temperature
        logit_e, logit_a = logit[:n_e], logit[n_e:]
        out = {"loss_discriminator": discriminator_bce(logit_e, logit_a)}
        if self.fm_bc_coeff > 0:
            out["loss_fm_bc"] = self.fm_bc_coeff * disc.fm_loss(e_obs, e_act, EXPERT)
        if self.fm_agent_coeff > 0:
            out["loss_fm_agent"] = self.fm_agent_coeff * disc.fm_loss(a_obs, a_act, 1 - EXPERT)
        if self.gp_coeff > 0:
            out["loss_gradient_penalty"] = self._penalty(e_obs, e_act, a_obs, a_act)
        out.update(self._diagnostics(logit_e, logit_a))
        dist_e, dist_a = dist[:n_e].detach(), dist[n_e:].detach()
        out.update(
            dist1_expert=dist_e[:, 1].mean(), dist0_expert=dist_e[:, 0].mean(),
            dist1_agent=dist_a[:, 1].mean(), dist0_agent=dist_a[:, 0].mean(),
        )
        return TensorDict(out, batch_size=[])
