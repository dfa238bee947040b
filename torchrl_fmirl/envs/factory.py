"""``make_env``: the torchrl env of a task (one factory per paper task)."""
from __future__ import annotations

import gymnasium as gym
import torch
from torchrl.data import Categorical
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    EnvBase,
    GymEnv,
    GymWrapper,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
    default_info_dict_reader,
)
from torchrl.envs.common import seed_generator

from torchrl_fmirl.envs.registry import TASKS, _register, task_spec

__all__ = [
    "ENV_BACKENDS",
    "VectorGymEnv",
    "make_antgoal",
    "make_env",
    "make_fetch_pick",
    "make_hand_rotate",
    "make_hopper",
    "make_pointmaze",
    "make_walker2d",
]


def _gym_env(task: str, knobs: dict, device) -> GymEnv:
    """One (unbatched) :class:`GymEnv` of ``task``, reading ``success`` from the info dict."""
    spec = task_spec(task)
    _register(spec)  # generic ids are registered on first use (also in worker processes)
    env = GymEnv(spec.gym_id, device=device, **knobs)
    if spec.success_key is not None:
        reader = default_info_dict_reader(
            ["success"], spec={"success": Categorical(2, shape=(1,), dtype=torch.bool)}
        )
        env.set_info_dict_reader(reader)
    return env


ENV_BACKENDS = ("serial", "parallel", "vector", "lean")


def _gym_single(task: str, knobs: dict) -> gym.Env:
    """The gymnasium env that :func:`_gym_env`'s ``GymEnv`` wraps (the same ``gym.make`` of the
    task's registered id, the same wrappers)."""
    spec = task_spec(task)
    _register(spec)
    return gym.make(spec.gym_id, **knobs)


class _GymMaker:
    """Picklable gymnasium constructor for the sub-envs of :class:`VectorGymEnv`."""

    def __init__(self, task: str, knobs: dict):
        self.task, self.knobs = task, knobs

    def __call__(self) -> gym.Env:
        return _gym_single(self.task, self.knobs)


class VectorGymEnv(GymWrapper):
    """``num_envs`` copies of a task as ONE torchrl env: gymnasium's ``SyncVectorEnv`` (autoreset
    disabled: torchrl resets finished copies with a reset mask) under one :class:`GymWrapper`,
    instead of a :class:`SerialEnv` of ``num_envs`` :class:`GymEnv` (one torchrl env per copy:
    about half the frames/s on Hopper, `benchmarks/speed.py`).

    The same transitions as ``SerialEnv`` for the same seed: :meth:`set_seed` seeds copy ``i``
    with the ``i``-th seed of ``SerialEnv``'s chain (``seed``, ``seed_generator(seed)``, ...)
    and returns the next one, finished copies are reset unseeded (their own RNG goes on), and the
    keys, specs and ``success`` entry are those of the ``SerialEnv``.
    """

    def __init__(self, task: str, num_envs: int, knobs: dict | None = None, device="cpu", **kwargs):
        spec = task_spec(task)
        knobs = dict(knobs or {})
        venv = gym.vector.SyncVectorEnv([_GymMaker(task, knobs) for _ in range(num_envs)],
                                        autoreset_mode=gym.vector.AutoresetMode.DISABLED)
        super().__init__(venv, device=device, **kwargs)  # kwargs: what GymWrapper's metaclass adds
        if spec.success_key is not None:
            self.set_info_dict_reader(default_info_dict_reader(
                ["success"], spec={"success": Categorical(2, shape=(num_envs, 1), dtype=torch.bool)}))

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        if seed is None:
            return super().set_seed(seed, static_seed=static_seed)
        seeds = []
        for _ in range(self.batch_size[0]):
            seeds.append(int(seed))
            if not static_seed:
                seed = seed_generator(seed)
        self.reset(seed=seeds)
        return seed


class _EnvMaker:
    """Picklable ``create_env_fn`` for :class:`SerialEnv` / :class:`ParallelEnv`."""

    def __init__(self, task: str, knobs: dict, device):
        self.task, self.knobs, self.device = task, knobs, device

    def __call__(self) -> GymEnv:
        return _gym_env(self.task, self.knobs, self.device)


def make_env(
    task: str,
    *,
    num_envs: int = 1,
    seed: int | None = None,
    device="cpu",
    parallel: bool = False,
    backend: str | None = None,
    **knobs,
) -> EnvBase:
    """The torchrl env of ``task``.

    Output keys (``B = []`` if ``num_envs == 1`` else ``[num_envs]``):

    * ``"observation"``: ``float32[*B, obs_dim]`` (dict observations flattened as
      ``concat(observation, desired_goal)``);
    * ``"action"``: ``float32[*B, action_dim]``;
    * ``("next", "reward")``, ``"done"``, ``"terminated"``, ``"truncated"``: ``[*B, 1]``;
    * ``"step_count"``: ``int64[*B, 1]`` (truncates at the task's horizon);
    * ``"episode_reward"``: ``float32[*B, 1]``, the running episode return (``RewardSum``);
    * ``"success"``: ``bool[*B, 1]`` for tasks with a success test (at the root after
      reset, in ``"next"`` after each step).

    Args:
        task: one of :data:`TASKS` (``hopper``, ``walker2d``, ``pointmaze``, ``fetch_pick``,
            ``hand_rotate``, ``antgoal``) or any gymnasium id (generic: return metric).
        num_envs: number of copies; above 1 they are batched with :class:`SerialEnv`
            (or :class:`ParallelEnv` if ``parallel``, or one :class:`VectorGymEnv` if
            ``backend="vector"``).
        seed: seeds the env (copy ``i`` gets ``seed + i``).
        device: device of the env's tensors.
        parallel: use worker processes for ``num_envs > 1`` (``backend="parallel"``).
        backend: ``"serial"`` (the default), ``"parallel"``, ``"vector"`` (gymnasium's
            ``SyncVectorEnv`` under one torchrl wrapper, :class:`VectorGymEnv`) or ``"lean"``
            (:class:`~torchrl_fmirl.envs.lean.LeanVectorEnv`: one ``EnvBase`` doing the
            transforms' work inline, no ``TransformedEnv``); ``vector`` and ``lean`` give the
            transitions of ``"serial"`` for the same seed, faster; ignored for ``num_envs == 1``.
        **knobs: task knobs (``TASKS[task].knobs``) and ``horizon``; anything else goes to
            the underlying gymnasium builder.
    """
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}.")
    spec = task_spec(task)
    horizon = knobs.get("horizon", spec.horizon)
    if horizon is not None and horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}.")
    backend = backend or ("parallel" if parallel else "serial")
    if backend not in ENV_BACKENDS:
        raise ValueError(f"env backend must be one of {ENV_BACKENDS}, got {backend!r}.")
    if num_envs > 1 and backend == "lean":  # the transforms' work inline (envs/lean.py)
        from torchrl_fmirl.envs.lean import LeanVectorEnv

        env = LeanVectorEnv(task, num_envs, knobs, device=device)
        if seed is not None:
            env.set_seed(seed)
        return env
    if num_envs == 1:
        base = _gym_env(task, knobs, device)
    elif backend == "vector":
        base = VectorGymEnv(task, num_envs, knobs, device)
    else:
        batched = ParallelEnv if backend == "parallel" else SerialEnv
        base = batched(num_envs, _EnvMaker(task, knobs, device), device=device)
    env = TransformedEnv(
        base, Compose(DoubleToFloat(), StepCounter(max_steps=horizon), RewardSum())
    )
    if seed is not None:
        env.set_seed(seed)
    return env


def _factory(task: str):
    def factory(*, num_envs: int = 1, seed: int | None = None, device="cpu", **knobs):
        return make_env(task, num_envs=num_envs, seed=seed, device=device, **knobs)

    spec = TASKS[task]
    factory.__name__ = f"make_{task}"
    factory.__doc__ = (
        f"``make_env({task!r}, ...)``: {spec.env_id}, horizon {spec.horizon}, metric "
        f"{spec.metric}, observation {spec.obs_dim}, action {spec.action_dim}. "
        f"Knobs: {spec.knobs or 'none'} and ``horizon``."
    )
    return factory


make_hopper = _factory("hopper")
make_walker2d = _factory("walker2d")
make_pointmaze = _factory("pointmaze")
make_fetch_pick = _factory("fetch_pick")
make_hand_rotate = _factory("hand_rotate")
make_antgoal = _factory("antgoal")


def parse_knobs(items) -> dict:
    """``["noise_scale=2.0", "horizon=100"]`` -> ``{"noise_scale": 2.0, "horizon": 100}`` for
    command lines (values are read as JSON when they parse, else kept as strings)."""
    import json

    knobs = {}
    for item in items or ():
        key, sep, text = str(item).partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise ValueError(f"A knob must look like KEY=VALUE, got {item!r}.")
        try:
            knobs[key] = json.loads(text)
        except json.JSONDecodeError:
            knobs[key] = text
    return knobs

