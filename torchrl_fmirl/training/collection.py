"""The student as the collector runs it: ``speed.lean_policy`` replaces the ``ProbabilisticActor``'s
tensordict machinery (module sequence, distribution object, ``sample_and_log_prob``) with the same
arithmetic on tensors.

:class:`LeanGaussianPolicy` reads the observation, runs the actor's own mean network and
state-independent scale (the same modules, so the same parameters at every step), and writes
``loc``, ``scale``, ``action`` and ``action_log_prob`` as the actor does: under
``ExplorationType.RANDOM`` (the collector's) ``action = torch.normal(loc, scale)``, the draw of
``Normal.sample`` (the same RNG calls, so the same actions on a fixed seed), else ``action = loc``;
the log-prob is ``Normal.log_prob`` summed over the action dimensions. On Hopper with 8 envs the
actor's forward was 27 % of a collector step, the mean network itself 5 %.
"""
from __future__ import annotations

import logging

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_fmirl.modules.student import gaussian_log_prob, plain_gaussian_student, student_mean_and_scale

__all__ = ["LeanGaussianPolicy", "collector_policy"]

class LeanGaussianPolicy(TensorDictModuleBase):
    """The collection-time forward of a :func:`~torchrl_fmirl.make_student` actor (see the module
    docstring); raises ``ValueError`` for other actors (:func:`collector_policy` then keeps the actor)."""

    def __init__(self, actor):
        super().__init__()
        why = plain_gaussian_student(actor)
        if why is not None:
            raise ValueError(f"LeanGaussianPolicy needs make_student's actor: {why}")
        self.net = student_mean_and_scale(actor)
        prob = actor.module[-1]
        self.in_keys = list(actor.module[0].in_keys)
        self.out_keys = ["loc", "scale", *prob.out_keys]  # action, action_log_prob
        self._action_key, self._log_prob_key = prob.out_keys[0], prob.out_keys[1]
        self._default = getattr(prob, "default_interaction_type", ExplorationType.DETERMINISTIC)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loc, scale = self.net(tensordict.get(self.in_keys[0]))
        mode = exploration_type() or self._default
        if mode == ExplorationType.RANDOM:
            with torch.no_grad():
                action = torch.normal(loc, scale)
        else:  # DETERMINISTIC / MODE / MEAN: the Gaussian's mean
            action = loc
        log_prob = gaussian_log_prob(action, loc, scale)
        tensordict.set("loc", loc)
        tensordict.set("scale", scale)
        tensordict.set(self._action_key, action)
        tensordict.set(self._log_prob_key, log_prob)
        return tensordict


def collector_policy(cfg, actor):
    """The policy the recipe's collector runs: :class:`LeanGaussianPolicy` of ``actor`` with
    ``speed.lean_policy: true`` (and an actor it supports), else ``actor`` itself."""
    from omegaconf import OmegaConf

    if not OmegaConf.select(cfg, "speed.lean_policy", default=False):
        return actor
    try:
        return LeanGaussianPolicy(actor)
    except ValueError as err:
        logging.getLogger("torchrl_fmirl").info(f"speed.lean_policy: the collector runs the actor ({err})")
        return actor
