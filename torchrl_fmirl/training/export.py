"""The deployable student: one ``torch.export`` program, loadable with plain torch."""
from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn


class DeployedPolicy(nn.Module):
    """Raw observation ``(*batch, ds)`` → deterministic action ``(*batch, da)``: normalizes
    with the training statistics, runs the student's mean network, clips to the bounds."""

    def __init__(self, mean_net: nn.Module, obs_loc, obs_scale, action_low, action_high):
        super().__init__()
        self.mean_net = mean_net
        self.register_buffer("obs_loc", torch.as_tensor(obs_loc, dtype=torch.float32).clone())
        self.register_buffer("obs_scale", torch.as_tensor(obs_scale, dtype=torch.float32).clone())
        self.register_buffer("action_low", torch.as_tensor(action_low, dtype=torch.float32).clone())
        self.register_buffer("action_high", torch.as_tensor(action_high, dtype=torch.float32).clone())

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        x = (observation.float() - self.obs_loc) / self.obs_scale
        return torch.maximum(torch.minimum(self.mean_net(x), self.action_high), self.action_low)


def export_student(policy: DeployedPolicy, path: str | os.PathLike) -> Path:
    """Export ``policy`` with ``torch.export`` (dynamic batch size) and save it atomically.

    Load it back without this package: ``torch.export.load(path).module()(observation)``
    for observations of shape ``(batch, ds)``; see :func:`load_student`.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    example = torch.zeros(2, policy.obs_loc.shape[-1])
    batch = torch.export.Dim("batch", min=1)
    with torch.no_grad():
        program = torch.export.export(policy.eval(), (example,), dynamic_shapes={"observation": {0: batch}})
    with open(tmp, "wb") as f:
        torch.export.save(program, f)
    os.replace(tmp, path)
    return path


class _AnyBatchShape(nn.Module):
    """Lets an exported ``(batch, ds) -> (batch, da)`` program take ``(ds,)`` or ``(*batch, ds)``."""

    def __init__(self, program: nn.Module):
        super().__init__()
        self.program = program

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        lead = observation.shape[:-1]
        action = self.program(observation.reshape(-1, observation.shape[-1]))
        return action.reshape(*lead, action.shape[-1])


def load_student(path: str | os.PathLike) -> nn.Module:
    """The deployable student saved by :func:`export_student`, accepting observations of shape
    ``(ds,)`` or ``(*batch, ds)`` (plain ``torch.export.load(path).module()`` takes ``(batch, ds)``)."""
    return _AnyBatchShape(torch.export.load(str(path)).module())
