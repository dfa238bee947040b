"""Fetch pick-and-place and Shadow-hand block rotation with a noise-scale knob."""
from __future__ import annotations

import gymnasium as gym

__all__ = ["make_fetch_pick_gym", "make_hand_rotate_gym"]


def _register_robotics() -> None:
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)


def _check_scale(noise_scale: float) -> float:
    noise_scale = float(noise_scale)
    if not noise_scale > 0:
        raise ValueError(f"noise_scale must be > 0, got {noise_scale}.")
    return noise_scale


def make_fetch_pick_gym(*, horizon: int = 50, noise_scale: float = 1.0, **kwargs) -> gym.Env:
    """``FetchPickAndPlace-v4`` with ``obj_range`` and ``target_range`` × ``noise_scale``.

    The stock ranges are 0.15 m (uniform half-widths of the initial object xy offset and of
    the goal offset from the initial gripper position); both are read at every reset.
    Dict observation; success is ``info["is_success"]`` (object within 5 cm of the goal).
    """
    _register_robotics()
    noise_scale = _check_scale(noise_scale)
    env = gym.make(
        "FetchPickAndPlace-v4", max_episode_steps=horizon, disable_env_checker=True, **kwargs
    )
    base = env.unwrapped
    base.obj_range = base.obj_range * noise_scale
    base.target_range = base.target_range * noise_scale
    return env


class _ScaledNormal:
    """Proxy of a ``numpy.random.Generator`` whose ``normal`` draws have ``scale × factor``."""

    def __init__(self, rng, factor: float):
        self._rng = rng
        self._factor = factor

    def normal(self, loc=0.0, scale=1.0, size=None):
        return self._rng.normal(loc, scale * self._factor, size)

    def __getattr__(self, name):
        return getattr(self._rng, name)


def _hand_block_cls():
    from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate_block import (
        MujocoHandBlockEnv,
    )

    class NoisyHandBlockEnv(MujocoHandBlockEnv):
        """``MujocoHandBlockEnv`` whose initial object-position noise std is × ``noise_scale``."""

        def __init__(self, noise_scale: float = 1.0, **kwargs):
            self.noise_scale = noise_scale
            super().__init__(**kwargs)

        def _reset_sim(self):
            rng = self.np_random  # the property: creates the generator when the env was never seeded
            self._np_random = _ScaledNormal(rng, self.noise_scale)
            try:
                return super()._reset_sim()
            finally:
                self._np_random = rng

    return NoisyHandBlockEnv


def make_hand_rotate_gym(*, horizon: int = 50, noise_scale: float = 1.0, **kwargs) -> gym.Env:
    """``HandManipulateBlockRotateZ-v1`` with the initial object-position noise × ``noise_scale``.

    What is scaled: the stock env perturbs the block's initial position by N(0, 0.005²) m
    per axis (its only sampled *scale*); ``noise_scale`` multiplies that std. The initial
    and goal z-rotations are uniform over the full circle (−π, π] in the stock env, so they
    cannot be widened and are left as they are. ``noise_scale=1`` is the stock env.
    Dict observation; success is ``info["is_success"]`` (z-rotation within 0.1 rad).
    """
    _register_robotics()
    noise_scale = _check_scale(noise_scale)
    spec = gym.spec("HandManipulateBlockRotateZ-v1")
    env = _hand_block_cls()(noise_scale=noise_scale, **{**spec.kwargs, **kwargs})
    env = gym.wrappers.OrderEnforcing(env)
    return gym.wrappers.TimeLimit(env, max_episode_steps=horizon)
