"""``LeanVectorEnv``: the batched env of a task in one torchrl ``EnvBase`` with the work of its
transforms done inline.

``make_env(task, num_envs=n)`` is a ``SerialEnv`` of ``n`` ``GymEnv`` under ``DoubleToFloat``,
``StepCounter`` and ``RewardSum``, and the recipes append ``ObservationNorm`` (the expert statistics)
and a ``ClipTransform`` of the action. Each of these layers costs tensordict work per step: on
Hopper with 8 copies the torchrl stack took 2.7 ms per step around 1.4 ms of MuJoCo and gymnasium
(`benchmarks/speed.py`). ``LeanVectorEnv`` steps the same gymnasium envs in a loop and writes the
same entries with the same arithmetic:

- ``observation``: float32 of gymnasium's float64 (``DoubleToFloat``);
- ``reward``: float32; ``terminated``, ``truncated``, ``done`` as ``GymEnv`` reports them, with
  ``truncated |= step_count >= horizon`` and ``done |= truncated`` (``StepCounter``);
- ``step_count`` (int64) and ``episode_reward`` (float32, ``+= reward``), both read from the input
  tensordict and zeroed on reset (``StepCounter``, ``RewardSum``);
- ``success`` (bool) from the info dict where the task has one;
- optionally the ``ObservationNorm`` entry ``(observation - loc) / scale`` and the clipped action
  sent to the envs (``ClipTransform``; the tensordict keeps the policy's action).

Its specs are copied from that stack, seeding follows ``SerialEnv``'s chain (copy ``i`` gets the
``i``-th seed of ``seed, seed_generator(seed), ...``), finished copies are reset unseeded, so for the
same seed and actions it gives exactly the stack's transitions (``tests/training/test_speed_equivalence.py``).
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import ClipTransform, EnvBase, ObservationNorm
from torchrl.envs.common import seed_generator

from torchrl_fmirl.envs.registry import task_spec

__all__ = ["LeanVectorEnv"]


class LeanVectorEnv(EnvBase):
    """``num_envs`` copies of ``task`` (``make_env``'s keys) without per-step transform layers.

    Args:
        task: a task name or gymnasium id (as :func:`~torchrl_fmirl.envs.make_env`).
        num_envs: number of copies (>= 1).
        knobs: task knobs and ``horizon``.
        observation_norm: ``(loc, scale, out_key)``: also write ``(observation - loc) / scale``
            under ``out_key`` (``ObservationNorm(standard_normal=True)``).
        action_clip: ``(low, high)`` floats: clip the action sent to the envs (``ClipTransform``).
        device: device of the tensors.
    """

    def __init__(self, task: str, num_envs: int, knobs: dict | None = None, *,
                 observation_norm: tuple[torch.Tensor, torch.Tensor, str] | None = None,
                 action_clip: tuple[float, float] | None = None, device="cpu"):
        from torchrl_fmirl.envs.factory import _gym_single, make_env

        knobs = dict(knobs or {})
        spec = task_spec(task)
        probe = make_env(task, num_envs=num_envs, backend="vector", device=device, **knobs)  # the specs of the stack
        if observation_norm is not None:
            loc, scale, key = observation_norm
            probe.append_transform(ObservationNorm(loc=loc.clone(), scale=scale.clone(), in_keys=["observation"],
                                                   out_keys=[key], standard_normal=True))
        if action_clip is not None:
            probe.append_transform(ClipTransform(in_keys_inv=["action"], low=float(action_clip[0]),
                                                 high=float(action_clip[1])))
        super().__init__(device=device, batch_size=[num_envs])
        self.full_observation_spec = probe.full_observation_spec.clone()
        self.full_reward_spec = probe.full_reward_spec.clone()
        self.full_done_spec = probe.full_done_spec.clone()
        self.full_action_spec = probe.full_action_spec.clone()
        self.full_state_spec = probe.full_state_spec.clone()
        probe.close()
        self.horizon = knobs.get("horizon", spec.horizon)
        self.has_success = spec.success_key is not None
        self.norm = None
        if observation_norm is not None:
            loc, scale, key = observation_norm
            self.norm = (loc.detach().to(device, torch.float32).clone(),
                         scale.detach().to(device, torch.float32).clone(), key)
        self.action_clip = None if action_clip is None else (float(action_clip[0]), float(action_clip[1]))
        self._envs = [_gym_single(task, knobs) for _ in range(num_envs)]
        self._obs = np.zeros((num_envs, *self.full_observation_spec["observation"].shape[1:]), dtype=np.float64)
        self._success = np.zeros((num_envs, 1), dtype=bool)

    @property
    def gym_envs(self) -> list:
        """The gymnasium copies, in order: with the tensordict the collector carries (step count,
        episode return, done flags) they are this env's whole state (the observation buffer is
        rewritten by every step and reset), which ``training/env_state.py`` snapshots."""
        return self._envs

    # ------------------------------------------------------------------ helpers
    def _observations(self, out: dict) -> dict:
        obs = torch.from_numpy(self._obs).to(self.device, torch.float32)
        out["observation"] = obs
        if self.norm is not None:
            loc, scale, key = self.norm
            out[key] = (obs - loc) / scale
        if self.has_success:
            out["success"] = torch.from_numpy(self._success.copy()).to(self.device)
        return out

    def _read_success(self, i: int, info: dict) -> None:
        if self.has_success:
            self._success[i, 0] = bool(np.asarray(info.get("success", False)).reshape(-1)[0])

    # ------------------------------------------------------------------ EnvBase
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if self.action_clip is not None:
            action = action.clamp(*self.action_clip)
        actions = action.detach().cpu().numpy()
        n = self.batch_size[0]
        reward = np.zeros(n, dtype=np.float64)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        for i, env in enumerate(self._envs):
            obs, r, term, trunc, info = env.step(actions[i])
            self._obs[i] = obs
            reward[i], terminated[i], truncated[i] = r, term, trunc
            self._read_success(i, info)
        dev = self.device
        reward_t = torch.from_numpy(reward).to(dev, torch.float32).unsqueeze(-1)
        terminated_t = torch.from_numpy(terminated).to(dev).unsqueeze(-1)
        truncated_t = torch.from_numpy(truncated).to(dev).unsqueeze(-1)
        done_t = terminated_t | truncated_t
        step_count = tensordict.get("step_count") + 1
        if self.horizon is not None:  # StepCounter: truncated first, then done
            truncated_t = (step_count >= self.horizon) | truncated_t
            done_t = truncated_t | done_t
        out = self._observations({
            "reward": reward_t, "terminated": terminated_t, "truncated": truncated_t, "done": done_t,
            "step_count": step_count, "episode_reward": tensordict.get("episode_reward") + reward_t,
        })
        return TensorDict(out, batch_size=self.batch_size, device=dev)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n, dev = self.batch_size[0], self.device
        reset = None if tensordict is None else tensordict.get("_reset", None)
        mask = np.ones(n, dtype=bool) if reset is None else reset.reshape(n, -1).any(-1).cpu().numpy()
        seeds = kwargs.get("seed")
        for i in np.flatnonzero(mask):
            seed = seeds[i] if isinstance(seeds, (list, tuple)) else seeds
            obs, info = self._envs[i].reset(seed=seed)
            self._obs[i] = obs
            self._read_success(i, info)
        keep = torch.from_numpy(~mask).to(dev).unsqueeze(-1)
        zeros = torch.zeros(n, 1, dtype=torch.bool, device=dev)
        step_count = torch.zeros(n, 1, dtype=torch.int64, device=dev)
        episode_reward = torch.zeros(n, 1, dtype=torch.float32, device=dev)
        if tensordict is not None and "step_count" in tensordict.keys():
            step_count = torch.where(keep, tensordict.get("step_count"), 0)
        if tensordict is not None and "episode_reward" in tensordict.keys():
            episode_reward = torch.where(keep, tensordict.get("episode_reward"), 0.0)
        truncated = zeros if self.horizon is None else step_count >= self.horizon
        out = self._observations({"terminated": zeros.clone(), "truncated": truncated, "done": truncated.clone(),
                                  "step_count": step_count, "episode_reward": episode_reward})
        return TensorDict(out, batch_size=self.batch_size, device=dev)

    def _set_seed(self, seed: int | None) -> None:  # set_seed below does the work
        pass

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        if seed is None:
            return None
        seeds = []
        for _ in range(self.batch_size[0]):
            seeds.append(int(seed))
            if not static_seed:
                seed = seed_generator(seed)
        self._reset(None, seed=seeds)
        return seed

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in getattr(self, "_envs", []):
            env.close()
        self._envs = []
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:  # torchrl versions without the keyword
            super().close()
