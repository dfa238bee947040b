"""Exact, pickle-free snapshots of env and collector state, for resumes that continue a run
bit for bit.

A checkpoint taken at a batch boundary holds, besides the weights and the global RNGs:

* every gymnasium env inside the torchrl env (:func:`env_state`): for each object of the
  wrapper chain and of its sub-envs (``PointMazeEnv.point_env``, ``SyncVectorEnv.envs``) the
  plain-data attributes of its ``__dict__`` (numpy arrays, numbers, strings, containers of
  them, ``numpy.random.Generator`` states): the env's ``np_random``, ``TimeLimit``'s
  ``_elapsed_steps``, ``OrderEnforcing``'s ``_has_reset``, PointMaze's goal and reset
  position, ``PointMazeCells``' generator and cycle queue, Fetch's goal, ``AntGoal``'s goal,
  the vector env's last observations, ...; the numpy buffers of a torchrl env exposing
  ``gym_envs`` (``LeanVectorEnv``: last observations, success flags); for each MuJoCo simulator its
  ``mj_getState(mjSTATE_INTEGRATION)`` (time, qpos, qvel, act, warm start, controls, mocap,
  ...) plus every fixed-size ``MjData`` array (the derived quantities such as ``site_xpos``
  some envs read before their next ``mj_step``);
* the collector's pending step (:func:`collector_state`): ``Collector._carrier``, the
  tensordict the next batch steps from (observations, ``step_count`` of ``StepCounter``,
  ``episode_reward`` of ``RewardSum``, done flags, trajectory ids), and its trajectory-id pool.

Everything is stored as tensors (arrays as raw bytes with their dtype), ints, floats and a
JSON string, so :func:`~torchrl_fmirl.training.checkpoint.load_checkpoint` reads it with
``weights_only=True``. Restoring into a freshly built env of the same task and config
(:func:`set_env_state`, :func:`set_collector_state`) continues exactly where the saved one
was (``tests/training/test_exact_resume.py``).
"""
from __future__ import annotations

import json
from typing import Any

import numpy as np
import torch

__all__ = ["collector_state", "env_state", "gym_state", "set_collector_state", "set_env_state", "set_gym_state"]

VERSION = 1
_SEP = "/"  # flat keys of the carrier tensordict
# attributes never snapshotted: the chain itself, specs and static metadata
_SKIP = {"env", "envs", "env_fns", "spec", "_cached_spec", "_saved_kwargs", "metadata", "_metadata",
         "_ezpickle_args", "_ezpickle_kwargs", "model", "data"}


class _Unencodable(Exception):
    pass


# ---------------------------------------------------------------- plain-data encoding
def _enc(v: Any, arrays: list[torch.Tensor]):
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, int) and not isinstance(v, np.integer):
        return v
    if isinstance(v, float) and not isinstance(v, np.floating):
        return ["f", float.hex(v)]
    if isinstance(v, np.ndarray):
        if v.dtype.kind not in "biufc":
            raise _Unencodable
        raw = np.ascontiguousarray(v)
        arrays.append(torch.frombuffer(bytearray(raw.tobytes()), dtype=torch.uint8) if raw.nbytes
                      else torch.zeros(0, dtype=torch.uint8))
        return ["a", len(arrays) - 1, raw.dtype.str, list(raw.shape)]
    if isinstance(v, np.generic):
        if v.dtype.kind not in "biufc":
            raise _Unencodable
        return ["n", v.dtype.str, v.tobytes().hex()]
    if isinstance(v, np.random.Generator):
        return ["g", _enc(v.bit_generator.state, arrays)]
    if isinstance(v, np.random.RandomState):
        return ["r", _enc(v.get_state(legacy=False), arrays)]
    if isinstance(v, tuple):
        return ["t", [_enc(x, arrays) for x in v]]
    if isinstance(v, list):
        return ["l", [_enc(x, arrays) for x in v]]
    if isinstance(v, dict):
        return ["d", [[_enc(k, arrays), _enc(x, arrays)] for k, x in v.items()]]
    raise _Unencodable


def _new_generator(state: dict) -> np.random.Generator:
    bitgen = getattr(np.random, state["bit_generator"])()
    bitgen.state = state
    return np.random.Generator(bitgen)


def _dec(e, arrays: list[torch.Tensor], existing: Any = None):
    """Decode ``e``; generators are restored in place into ``existing`` when it is one of the
    same kind, so a generator shared by two objects stays shared."""
    if not isinstance(e, list):
        return e
    tag = e[0]
    if tag == "f":
        return float.fromhex(e[1])
    if tag == "a":
        _, i, dtype, shape = e
        return np.frombuffer(arrays[i].numpy().tobytes(), dtype=np.dtype(dtype)).reshape(shape).copy()
    if tag == "n":
        return np.frombuffer(bytes.fromhex(e[2]), dtype=np.dtype(e[1]))[0]
    if tag == "g":
        state = _dec(e[1], arrays)
        if (isinstance(existing, np.random.Generator)
                and type(existing.bit_generator).__name__ == state["bit_generator"]):
            existing.bit_generator.state = state
            return existing
        return _new_generator(state)
    if tag == "r":
        rs = existing if isinstance(existing, np.random.RandomState) else np.random.RandomState()
        rs.set_state(_dec(e[1], arrays))
        return rs
    if tag == "t":
        return tuple(_dec(x, arrays) for x in e[1])
    if tag == "l":
        if isinstance(existing, list) and len(existing) == len(e[1]):
            return [_dec(x, arrays, old) for x, old in zip(e[1], existing)]
        return [_dec(x, arrays) for x in e[1]]
    if tag == "d":
        return {_dec(k, arrays): _dec(x, arrays) for k, x in e[1]}
    raise ValueError(f"env state: unknown tag {tag!r}")


# ---------------------------------------------------------------- gymnasium envs
def _gym_objects(env):
    """``(path, object)`` of the wrapper chain of a gymnasium env and of the gymnasium envs held
    in its attributes (sub-envs, vector env copies), depth first, each once."""
    import gymnasium as gym

    seen: set[int] = set()
    out = []

    def visit(obj, path):
        if id(obj) in seen:
            return
        seen.add(id(obj))
        out.append((path, obj))
        for name, value in sorted(vars(obj).items()):
            if isinstance(value, (gym.Env, gym.vector.VectorEnv)):
                visit(value, f"{path}.{name}")
            elif isinstance(value, (list, tuple)) and value and all(isinstance(x, gym.Env) for x in value):
                for i, x in enumerate(value):
                    visit(x, f"{path}.{name}[{i}]")

    visit(env, "env")
    return out


def _mj_data_arrays(data) -> dict[str, np.ndarray]:
    arrays = {}
    for name in dir(data):
        if name.startswith("_") or name.startswith("efc_"):
            continue
        try:
            value = getattr(data, name)
        except Exception:  # noqa: BLE001 - properties that need more setup
            continue
        if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
            arrays[name] = value
    return arrays


def gym_state(env) -> dict:
    """The state of a gymnasium env (any wrapping, vector envs included) as tensors and a JSON
    string; see the module docstring for what it holds."""
    import mujoco

    arrays: list[torch.Tensor] = []
    objects, sims, seen_data = [], [], set()
    for path, obj in _gym_objects(env):
        attrs = {}
        for name, value in vars(obj).items():
            if name in _SKIP:
                continue
            try:
                attrs[name] = _enc(value, arrays)
            except _Unencodable:
                continue
        objects.append([path, type(obj).__name__, attrs])
        model, data = getattr(obj, "model", None), getattr(obj, "data", None)
        if isinstance(data, mujoco.MjData) and isinstance(model, mujoco.MjModel) and id(data) not in seen_data:
            seen_data.add(id(data))
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            physics = np.empty(mujoco.mj_stateSize(model, spec), dtype=np.float64)
            mujoco.mj_getState(model, data, physics, spec)
            sims.append([path, _enc(physics, arrays),
                         _enc({k: v.copy() for k, v in _mj_data_arrays(data).items()}, arrays),
                         ["f", float.hex(float(data.time))]])
    return {"version": VERSION, "json": json.dumps({"objects": objects, "mujoco": sims}), "arrays": arrays}


def set_gym_state(env, state: dict) -> None:
    """Put ``state`` (from :func:`gym_state` of an env of the same task and config) into ``env``."""
    import mujoco

    if state.get("version") != VERSION:
        raise ValueError(f"env state: version {state.get('version')!r}, expected {VERSION}")
    spec = json.loads(state["json"])
    arrays = state["arrays"]
    found = _gym_objects(env)
    by_path = dict(found)
    saved_paths = [p for p, _, _ in spec["objects"]]
    if saved_paths != [p for p, _ in found]:
        raise ValueError(f"env state: the env's structure {[p for p, _ in found]} differs from the saved one "
                         f"{saved_paths}; it was saved from another task or config")
    for path, kind, attrs in spec["objects"]:
        obj = by_path[path]
        if type(obj).__name__ != kind:
            raise ValueError(f"env state: {path} is a {type(obj).__name__}, the saved state is of a {kind}")
        for name, enc in attrs.items():
            vars(obj)[name] = _dec(enc, arrays, vars(obj).get(name))
    for path, physics, data_arrays, time in spec["mujoco"]:
        obj = by_path[path]
        model, data = obj.model, obj.data
        for name, value in _dec(data_arrays, arrays).items():
            current = getattr(data, name, None)
            if isinstance(current, np.ndarray) and current.shape == value.shape and current.dtype == value.dtype:
                np.copyto(current, value)
        mujoco.mj_setState(model, data, _dec(physics, arrays), mujoco.mjtState.mjSTATE_INTEGRATION)
        data.time = _dec(time, arrays)


# ---------------------------------------------------------------- torchrl envs
def _torchrl_buffers(env) -> list:
    """torchrl envs whose own numpy buffers are state too (``LeanVectorEnv``: the last
    observations and success flags, read back for the copies a partial reset leaves alone)."""
    from torchrl.envs import TransformedEnv

    if isinstance(env, TransformedEnv):
        return _torchrl_buffers(env.base_env)
    return [env] if hasattr(type(env), "gym_envs") else []


def _gym_envs(env) -> list:
    """The gymnasium envs inside a torchrl env (``TransformedEnv`` → ``SerialEnv`` /
    ``GymWrapper``, vector env included; any env with a ``gym_envs`` property such as
    ``LeanVectorEnv``), in a fixed order."""
    from torchrl.envs import GymLikeEnv, ParallelEnv, SerialEnv, TransformedEnv

    if isinstance(env, TransformedEnv):
        return _gym_envs(env.base_env)
    if hasattr(type(env), "gym_envs"):
        return list(env.gym_envs)
    if getattr(env, "gym_envs", None) is not None:  # envs/lean.py's LeanVectorEnv: no state besides its copies
        return list(env.gym_envs)
    if isinstance(env, ParallelEnv):
        raise NotImplementedError("env state: ParallelEnv keeps its envs in worker processes; exact resume "
                                  "supports SerialEnv and vector envs (make_env backend 'serial' or 'vector')")
    if isinstance(env, SerialEnv):
        if not getattr(env, "_envs", None):
            env._start_workers()
        return [g for sub in env._envs for g in _gym_envs(sub)]
    if isinstance(env, GymLikeEnv) and hasattr(env, "_env"):
        return [env._env]
    raise NotImplementedError(f"env state: cannot snapshot a {type(env).__name__}")


def env_state(env) -> dict:
    """The state of every gymnasium env inside the torchrl ``env``: ``{"envs": [gym_state, ...]}``.
    torchrl's own transforms keep their per-episode state (``StepCounter``'s ``step_count``,
    ``RewardSum``'s ``episode_reward``) in the tensordicts, i.e. in the collector's carrier
    (:func:`collector_state`); ``ObservationNorm`` and ``ClipTransform`` are static."""
    state = {"envs": [gym_state(g) for g in _gym_envs(env)]}
    holders = _torchrl_buffers(env)
    if holders:
        arrays: list[torch.Tensor] = []
        buffers = [{name: _enc(value, arrays) for name, value in vars(h).items() if isinstance(value, np.ndarray)}
                   for h in holders]
        state["buffers"] = {"json": json.dumps(buffers), "arrays": arrays}
    return state


def set_env_state(env, state: dict) -> None:
    envs = _gym_envs(env)
    if len(envs) != len(state["envs"]):
        raise ValueError(f"env state: {len(state['envs'])} saved envs, this env has {len(envs)}")
    for g, s in zip(envs, state["envs"]):
        set_gym_state(g, s)
    holders = _torchrl_buffers(env)
    if holders or "buffers" in state:
        buffers = json.loads(state["buffers"]["json"]) if "buffers" in state else []
        if len(buffers) != len(holders):
            raise ValueError(f"env state: saved buffers of {len(buffers)} envs, this env has {len(holders)}")
        for h, saved in zip(holders, buffers):
            for name, enc in saved.items():
                vars(h)[name] = _dec(enc, state["buffers"]["arrays"])


# ---------------------------------------------------------------- collectors
def collector_state(collector) -> dict:
    """The pending step of a single-process torchrl ``Collector`` (``_carrier``: the tensordict
    its next batch steps from, flattened into tensors), its trajectory-id pool and its env's
    :func:`env_state`."""
    carrier = collector._carrier
    flat = carrier.flatten_keys(_SEP)
    entries = {}
    for key, value in flat.items():
        if not isinstance(value, torch.Tensor):
            raise NotImplementedError(f"collector state: carrier entry {key!r} is not a tensor "
                                      f"({type(value).__name__})")
        entries[key] = value.detach().clone().cpu()
    return {
        "carrier": entries,
        "carrier_batch_size": list(carrier.batch_size),
        "traj_pool": collector._traj_pool.state_dict()["traj_id"].clone(),
        "env": env_state(collector.env),
    }


def set_collector_state(collector, state: dict) -> None:
    """Restore :func:`collector_state` into a freshly built collector of the same config: its
    env continues from the saved simulators and its next batch steps from the saved carrier."""
    from tensordict import TensorDict

    set_env_state(collector.env, state["env"])
    old = collector._carrier
    carrier = TensorDict({k: v.to(old.device) if old.device is not None else v for k, v in state["carrier"].items()},
                         batch_size=state["carrier_batch_size"], device=old.device).unflatten_keys(_SEP)
    if getattr(collector, "_carrier_has_no_device", False):
        carrier.clear_device_()
    collector._carrier = carrier
    collector._traj_pool.load_state_dict({"traj_id": state["traj_pool"]})
