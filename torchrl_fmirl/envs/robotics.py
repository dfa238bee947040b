"""Fetch pick-and-place and Shadow-hand block rotation with a noise-scale knob."""
from __future__ import annotations

import dataclasses
import functools
import math

import gymnasium as gym
import numpy as np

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
    spec = dataclasses.replace(gym.spec("FetchPickAndPlace-v4"), entry_point=_fetch_pick_cls())
    env = gym.make(spec, max_episode_steps=horizon, disable_env_checker=True, **kwargs)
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


class _FirstUniform:
    """Proxy of a ``numpy.random.Generator`` whose first ``uniform(-π, π)`` draw is taken on
    ``[low, high)`` instead (the stock hand env's initial z-rotation); other draws pass through."""

    def __init__(self, rng, low: float, high: float):
        self._rng = rng
        self._range: tuple[float, float] | None = (low, high)

    def uniform(self, low=0.0, high=1.0, size=None):
        if self._range is not None and size is None and (low, high) == (-np.pi, np.pi):
            low, high = self._range
            self._range = None
        return self._rng.uniform(low, high, size)

    def __getattr__(self, name):
        return getattr(self._rng, name)


HAND_VARIANTS = ("authors", "stock")


class _IndexedJointReads:
    """gymnasium-robotics' ``mujoco_utils`` module for one env, with ``robot_get_obs`` read
    through index arrays built at its first call.

    The stock function looks every ``robot*`` joint up by name at every observation: on the
    Shadow hand (24 joints) that is 0.7 ms of a 3 ms step. The entries, their order and dtype
    are the same; the other functions pass through.
    """

    def __init__(self, utils):
        self._utils = utils
        self._index: tuple[np.ndarray, np.ndarray] | bool | None = None

    def robot_get_obs(self, model, data, joint_names):
        if self._index is None:
            self._index = self._joint_index(model, joint_names)
        if self._index is False:
            return self._utils.robot_get_obs(model, data, joint_names)
        qpos, qvel = self._index
        return data.qpos[qpos], data.qvel[qvel]

    @staticmethod
    def _joint_index(model, joint_names) -> tuple[np.ndarray, np.ndarray] | bool:
        """``qpos``/``qvel`` indices of the ``robot*`` joints; ``False`` (the stock path) unless
        there are several and all are 1-D (hinge, slide), which the stock function flattens the same way."""
        import mujoco

        qpos, qvel = [], []
        for name in (n for n in joint_names if n.startswith("robot")):
            joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if model.jnt_type[joint] not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                return False
            qpos.append(model.jnt_qposadr[joint])
            qvel.append(model.jnt_dofadr[joint])
        return (np.asarray(qpos), np.asarray(qvel)) if len(qpos) > 1 else False

    def __getattr__(self, name):
        return getattr(self._utils, name)


def _mat2euler(xmat: np.ndarray) -> np.ndarray:
    """``rotations.mat2euler`` of one flat row-major 3×3 matrix, bit for bit.

    The branch is taken on a Python float and the square root is ``math.sqrt`` (IEEE
    square roots are exact, numpy's and libm's alike); the arctangents stay one ``np.arctan2``
    call, as numpy's SIMD arctan2 need not round as libm's ``math.atan2`` does.
    """
    from gymnasium_robotics.utils.rotations import _EPS4

    m00, m01, m02, m10, m11, m12, _, _, m22 = xmat.tolist()
    cy = math.sqrt(m22 * m22 + m12 * m12)
    if cy > _EPS4:
        euler = np.arctan2((m12, -m02, m01), (m22, cy, m00))
        return np.negative(euler, out=euler)
    y, z = np.arctan2((-m02, -m10), (cy, m11))
    return np.array([0.0, -y, -z])


def _goal_distance(goal_a: np.ndarray, goal_b: np.ndarray) -> np.ndarray:
    """gymnasium-robotics' ``goal_distance``, ``np.linalg.norm(goal_a - goal_b, axis=-1)``, as the
    arithmetic that ``norm`` runs for one axis (``sqrt(add.reduce(x * x))``) without its Python
    argument handling."""
    assert goal_a.shape == goal_b.shape
    diff = goal_a - goal_b
    return np.sqrt(np.add.reduce(diff * diff, axis=-1))


@functools.cache
def _fetch_pick_cls():
    """gymnasium-robotics' ``MujocoFetchPickAndPlaceEnv`` with a leaner step (built on first use:
    gymnasium-robotics is imported lazily)."""
    import mujoco
    from gymnasium_robotics.envs.fetch.pick_and_place import MujocoFetchPickAndPlaceEnv

    rot_ctrl = np.array([1.0, 0.0, 1.0, 0.0])  # the stock fixed end-effector rotation (quaternion)

    # the stock class's name: env-state snapshots (training/env_state.py) match objects by class name
    class MujocoFetchPickAndPlaceEnv(MujocoFetchPickAndPlaceEnv):
        """gymnasium-robotics' ``MujocoFetchPickAndPlaceEnv`` whose step gives the stock
        observation, reward, flags and info bit for bit with fewer Python and numpy calls (about
        half the stock step's time outside MuJoCo, ``benchmarks/robot_obs.py``).

        Model ids (sites, the gripper joints, the actuators' joints, the mocap weld) and the
        Jacobian buffers are found once instead of by name at every step; the Euler angles come
        from :func:`_mat2euler`; the goal distance (:func:`_goal_distance`) is computed once per
        step for both the reward and ``is_success``; the action is applied without ``np.split``
        and the 9-vector that ``_set_action`` assembles. Resets are the stock ones (they end in
        this ``_get_obs``). ``mujoco.mj_step`` is still looked up on the module at every step
        (benchmarks time it there).
        """

        def _initialize_simulation(self):
            super()._initialize_simulation()
            m = self.model
            site = functools.partial(mujoco.mj_name2id, m, mujoco.mjtObj.mjOBJ_SITE)
            self._grip_site, self._object_site = site("robot0:grip"), site("object0")
            joints = _IndexedJointReads._joint_index(m, self._model_names.joint_names)
            assert not isinstance(joints, bool), "the Fetch robot joints are hinges and slides"
            self._finger_qpos, self._finger_qvel = joints[0][-2:], joints[1][-2:]  # the stock robot_qpos[-2:]
            self._jac = np.zeros((3, 3, m.nv))  # gripper translation, object translation, object rotation
            self._obs_dt = self.n_substeps * m.opt.timestep
            # ctrl_set_action: actuator i gets the action (biastype 0) or qpos[adr] + action
            self._actuators = [(i, None if m.actuator_biastype[i] == 0 else int(m.jnt_qposadr[m.actuator_trnid[i, 0]]))
                               for i in range(m.nu)]
            # mocap_set_action: the one mocap is moved to the body it is welded to, then by the delta
            welds = [(a, b) for t, a, b in zip(m.eq_type, m.eq_obj1id, m.eq_obj2id) if t == mujoco.mjtEq.mjEQ_WELD]
            assert m.nmocap == 1 and len(welds) == 1, "one mocap welded to the gripper"
            a, b = welds[0]
            self._welded_body = int(b if m.body_mocapid[a] != -1 else a)

        def _set_action(self, action):
            assert action.shape == (4,)
            pos_delta = action[:3] * 0.05  # the dtype of the action, as the stock in-place product
            gripper = 0.0 if self.block_gripper else action[3]
            data = self.data
            for i, qpos_adr in self._actuators[:2]:  # the stock action carries 2 gripper controls
                data.ctrl[i] = gripper if qpos_adr is None else data.qpos[qpos_adr] + gripper
            body = self._welded_body
            data.mocap_pos[0] = data.xpos[body] + pos_delta
            data.mocap_quat[0] = data.xquat[body] + rot_ctrl

        def _get_obs(self):
            if not self.has_object:
                return super()._get_obs()
            m, data, jac, dt = self.model, self.data, self._jac, self._obs_dt
            grip, obj = self._grip_site, self._object_site
            mujoco.mj_jacSite(m, data, jac[0], None, grip)
            mujoco.mj_jacSite(m, data, jac[1], jac[2], obj)
            qvel = data.qvel
            grip_velp = (jac[0] @ qvel) * dt
            object_velp = (jac[1] @ qvel) * dt
            object_velp -= grip_velp
            grip_pos, object_pos = data.site_xpos[grip], data.site_xpos[obj]
            obs = np.concatenate([
                grip_pos, object_pos, object_pos - grip_pos, data.qpos[self._finger_qpos],
                _mat2euler(data.site_xmat[obj]), object_velp, (jac[2] @ qvel) * dt, grip_velp,
                qvel[self._finger_qvel] * dt,
            ])
            return {"observation": obs, "achieved_goal": object_pos.copy(), "desired_goal": self.goal.copy()}

        def step(self, action):
            if np.shape(action) != self.action_space.shape:
                raise ValueError("Action dimension mismatch")
            action = np.asarray(action).clip(self.action_space.low, self.action_space.high)  # np.clip's
            self._set_action(action)
            self._mujoco_step(action)
            self._step_callback()
            if self.render_mode == "human":
                self.render()
            obs = self._get_obs()
            achieved = obs["achieved_goal"]
            distance = _goal_distance(achieved, self.goal)  # compute_reward's and _is_success's
            info = {"is_success": (distance < self.distance_threshold).astype(np.float32)}
            terminated = self.compute_terminated(achieved, self.goal, info)
            truncated = self.compute_truncated(achieved, self.goal, info)
            if self.reward_type == "sparse":
                reward = -(distance > self.distance_threshold).astype(np.float32)
            else:
                reward = -distance
            return obs, reward, terminated, truncated, info

    return MujocoFetchPickAndPlaceEnv


def _hand_block_cls():
    from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate import quat_from_angle_and_axis
    from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate_block import (
        MujocoHandBlockEnv,
    )
    from gymnasium_robotics.utils import rotations

    class NoisyHandBlockEnv(MujocoHandBlockEnv):
        """``MujocoHandBlockEnv`` with the authors' goal range and a noise-scale knob.

        ``variant="stock"``: gymnasium-robotics' sampling, the block's initial
        position noise std × ``noise_scale``. ``variant="authors"``: in addition, the initial
        z-rotation is drawn from ``[−0.1 − (s − 1), 0.1]`` rad instead of the full circle and the
        goal is the settled initial orientation turned by ``[π/3 − (s − 1), π/2 + (s − 1)]`` rad
        about the world z axis (``s = noise_scale``), as the authors' ``--hand-easy`` env.
        """

        def __init__(self, noise_scale: float = 1.0, variant: str = "authors", **kwargs):
            self.noise_scale = noise_scale
            self.variant = variant
            super().__init__(**kwargs)
            self._utils = _IndexedJointReads(self._utils)

        def _reset_sim(self):
            rng = self.np_random  # the property: creates the generator when the env was never seeded
            inner = _FirstUniform(rng, -0.1 - (self.noise_scale - 1), 0.1) if self.variant == "authors" else rng
            self._np_random = _ScaledNormal(inner, self.noise_scale)
            try:
                return super()._reset_sim()
            finally:
                self._np_random = rng

        def _sample_goal(self):
            goal = super()._sample_goal()
            if self.variant == "authors":
                s = self.noise_scale
                angle = self.np_random.uniform(np.pi / 3 - (s - 1), np.pi / 2 + (s - 1))
                settled = self._utils.get_joint_qpos(self.model, self.data, "object:joint")[3:]
                turn = quat_from_angle_and_axis(angle, np.array([0.0, 0.0, 1.0]))
                quat = rotations.quat_mul(turn, settled)
                goal[3:] = quat / np.linalg.norm(quat)
            return goal

    return NoisyHandBlockEnv


class _EndOnSuccess(gym.Wrapper):
    """Terminates the episode at the first step whose ``info["is_success"]`` is true."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, bool(terminated or info.get("is_success", False)), truncated, info


def make_hand_rotate_gym(*, horizon: int = 50, noise_scale: float = 1.0, variant: str = "authors",
                         **kwargs) -> gym.Env:
    """``HandManipulateBlockRotateZ-v1``, as the authors ran it (``variant="authors"``) or stock.

    * ``"authors"`` (default; the env of the paper's Hand-rotate results, the authors'
      ``--hand-easy --hand-dense --hand-end-on-succ``): the block starts within about 0.1 rad
      of the hand's pose and must be turned by 60–90° about +z, to the goal orientation
      (which keeps the block's settled tilt); dense reward ``−angle to the goal``; the episode
      ends on success.
    * ``"stock"``: gymnasium-robotics' env: initial and goal z-rotations uniform on the full
      circle, goal without tilt, sparse reward (0 on success, else −1), no early end.

    ``noise_scale`` (``s``) multiplies the std of the block's initial position noise
    (N(0, 0.005²) m per axis) in both variants; in ``"authors"`` it also widens the initial
    and goal angle ranges by ``s − 1`` rad, as the authors' ``noise_ratio``. Success is
    ``info["is_success"]``: orientation within 0.1 rad of the goal. Dict observation.
    """
    _register_robotics()
    noise_scale = _check_scale(noise_scale)
    if variant not in HAND_VARIANTS:
        raise ValueError(f"variant must be one of {HAND_VARIANTS}, got {variant!r}.")
    if variant == "authors" and noise_scale < 0.8:  # the initial range [-0.1 - (s - 1), 0.1] would be empty
        raise ValueError(f"noise_scale must be >= 0.8 with variant='authors' (it widens the angle ranges by "
                         f"noise_scale - 1 rad), got {noise_scale}.")
    spec = gym.spec("HandManipulateBlockRotateZ-v1")
    kwargs = {**spec.kwargs, **({"reward_type": "dense"} if variant == "authors" else {}), **kwargs}
    env: gym.Env = _hand_block_cls()(noise_scale=noise_scale, variant=variant, **kwargs)
    env = gym.wrappers.OrderEnforcing(env)
    if variant == "authors":
        env = _EndOnSuccess(env)
    return gym.wrappers.TimeLimit(env, max_episode_steps=horizon)
