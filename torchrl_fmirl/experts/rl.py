"""RL-trained experts (SAC on the true reward), shipped as small actor state dicts.

A shipped expert is two files in ``torchrl_fmirl/experts/checkpoints/``:

* ``<task>_sac.pt``: the actor's ``state_dict`` (tensors only; ``torch.load(weights_only=True)``);
* ``<task>_sac.json``: its architecture (``obs_dim``, ``action_dim``, ``hidden``,
  ``action_low``/``action_high``), the evaluation return and the command that trained it.

:func:`make_sac_actor` builds the network both for training (``recipes/train_expert.py``)
and for loading, so the two cannot drift apart. :class:`SACExpert` acts with the
policy's deterministic action (``tanh`` of the Gaussian mean, scaled to the bounds).
"""
from __future__ import annotations

import json
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["CHECKPOINT_DIR", "SACExpert", "TanhMeanNetwork", "list_snapshots", "load_sac_expert", "make_expert_sac",
           "make_sac_actor", "make_sac_qvalue", "sac_step"]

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
        kwargs = actor.distribution_kwargs if hasattr(actor, "distribution_kwargs") else actor.module[-1].distribution_kwargs
        self.register_buffer("low", torch.as_tensor(kwargs["low"], dtype=torch.float32).clone())
        self.register_buffer("high", torch.as_tensor(kwargs["high"], dtype=torch.float32).clone())

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        loc = self.net(observation).chunk(2, dim=-1)[0]
        return self.low + (self.high - self.low) * (torch.tanh(loc) + 1) / 2


class SACExpert(TensorDictModuleBase):
    """Deterministic policy of a trained SAC actor (``"observation"`` -> ``"action"``)."""

    def __init__(self, actor: ProbabilisticActor, info: dict | None = None):
        super().__init__()
        self.actor = actor
        self.info = dict(info or {})
        self.in_keys, self.out_keys = ["observation"], ["action"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = self.actor(tensordict.select("observation").copy())
        tensordict.set("action", out["action"])
        return tensordict


def load_sac_expert(task: str = "hopper", path: str | Path | None = None) -> SACExpert:
    """The shipped SAC expert of ``task`` (or the ``.pt`` at ``path``, with its ``.json`` beside it)."""
    pt = Path(path) if path is not None else CHECKPOINT_DIR / f"{task}_sac.pt"
    meta_path = pt.with_suffix(".json")
    if not pt.is_file() or not meta_path.is_file():
        raise FileNotFoundError(
            f"No SAC expert at {pt} (+ {meta_path.name}); train one with "
            f"`python recipes/train_expert.py --task {task} --algo sac --output DIR`."
        )
    info = json.loads(meta_path.read_text())
    arch = info["architecture"]
    actor = make_sac_actor(arch["obs_dim"], arch["action_dim"], tuple(arch["hidden"]),
                           arch["action_low"], arch["action_high"])
    actor.load_state_dict(torch.load(pt, map_location="cpu", weights_only=True))
    actor.eval()
    return SACExpert(actor, info)


def list_snapshots(run: str | Path, task: str) -> list[dict]:
    """The evaluation snapshots of a ``recipes/train_expert.py`` run (``run/snapshots/<task>_sac_<frames>
    .pt/.json``): each snapshot's JSON (``frames``, ``eval_return_mean`` ...) plus ``"json"``/``"pt"`` paths,
    sorted by file name. Raises ``FileNotFoundError`` when there is none."""
    rows = []
    for meta in sorted((Path(run) / "snapshots").glob(f"{task}_sac_*.json")):
        if meta.with_suffix(".pt").is_file():
            rows.append({**json.loads(meta.read_text()), "json": meta, "pt": meta.with_suffix(".pt")})
    if not rows:
        raise FileNotFoundError(f"No snapshots in {Path(run) / 'snapshots'} (run recipes/train_expert.py first).")
    return rows


def make_expert_sac(actor: ProbabilisticActor, qvalue, action_spec, *, gamma: float = 0.99, tau: float = 0.005,
                    lr: float = 3e-4):
    """The expert trainer's SAC pieces: torchrl ``SACLoss`` (2 Q-nets, learned temperature, target
    entropy ``-action_dim``, a loop over the Q-nets instead of vmap: faster on CPU), its
    ``SoftUpdate`` and one Adam over all its parameters. Returns ``(loss, target_updater, optim)``."""
    from torchrl.objectives import SACLoss, SoftUpdate

    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=1.0, delay_actor=False,
                   delay_qvalue=True, action_spec=action_spec, deactivate_vmap=True)
    loss.make_value_estimator(gamma=gamma)
    return loss, SoftUpdate(loss, tau=tau), torch.optim.Adam(loss.parameters(), lr=lr)


def sac_step(loss, target_updater, optim, batch: TensorDictBase) -> TensorDictBase:
    """One gradient step on ``batch`` (actor + Q + temperature losses, Adam, target update); returns
    the loss tensordict."""
    out = loss(batch)
    total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
    optim.zero_grad(set_to_none=True)
    total.backward()
    optim.step()
    target_updater.step()
    return out

