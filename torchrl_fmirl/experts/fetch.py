"""Scripted Fetch pick-and-place expert (stateless: the phase is read off the observation).

Observation of ``make_env("fetch_pick")`` (``float32[*B, 28]``): ``grip_pos[0:3]``,
``object_pos[3:6]``, ``object_rel_pos[6:9]``, ``gripper_state[9:11]`` (finger joints),
..., ``desired_goal[25:28]``. Action ``float32[*B, 4]``: gripper displacement
(× 0.05 m) and finger command (+1 open, −1 close).

Phases: (1) open and move above the object; (2) descend onto it; (3) close;
(4) once the fingers hold the object, carry it to the goal.
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["FetchPickExpert"]


class FetchPickExpert(TensorDictModuleBase):
    """Scripted pick-and-place controller for ``FetchPickAndPlace``.

    Args:
        gain: proportional gain from position error (m) to action (1 = 0.05 m / step).
        hover: height above the object to approach from (m).
        noise_std: std of Gaussian noise added to the xyz action before clipping.

    Keys: in ``"observation"`` ``[*B, 28]``; out ``"action"`` ``[*B, 4]``.
    """

    def __init__(self, gain: float = 10.0, hover: float = 0.05, noise_std: float = 0.0,
                 in_key: str = "observation", out_key: str = "action"):
        super().__init__()
        self.in_keys, self.out_keys = [in_key], [out_key]
        self.gain, self.hover, self.noise_std = gain, hover, noise_std

    def act_one(self, o: np.ndarray) -> np.ndarray:
        grip, obj, goal = o[0:3], o[3:6], o[25:28]
        rel = obj - grip
        width = o[9] + o[10]
        xy_err = np.linalg.norm(rel[:2])
        holding = xy_err < 0.02 and abs(rel[2]) < 0.02 and 0.02 < width < 0.06
        if holding and width < 0.055:
            delta, finger = goal - obj, -1.0
        elif xy_err < 0.01 and abs(rel[2]) < 0.01:
            delta, finger = rel, -1.0  # at the object: close
        elif xy_err < 0.01:
            delta, finger = rel, 1.0  # aligned: descend with open fingers
        else:
            above = obj + np.array([0.0, 0.0, self.hover])
            delta, finger = above - grip, 1.0
            if grip[2] < obj[2] + 0.5 * self.hover:  # too low to move sideways: rise first
                delta = np.array([0.0, 0.0, above[2] - grip[2]])
        act = self.gain * delta
        if self.noise_std > 0:
            act = act + self.noise_std * np.random.standard_normal(3)
        return np.clip(np.append(act, finger), -1.0, 1.0)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        if obs.shape[-1] != 28:
            raise ValueError(
                f"FetchPickExpert expects the 28-dim fetch_pick observation, got {tuple(obs.shape)}."
            )
        flat = obs.detach().cpu().double().numpy().reshape(-1, 28)
        act = np.stack([self.act_one(o) for o in flat]).reshape(*obs.shape[:-1], 4)
        tensordict.set(self.out_keys[0], torch.as_tensor(act, dtype=obs.dtype, device=obs.device))
        return tensordict
