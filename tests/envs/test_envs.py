"""Task factories: each builds, steps, and exposes the keys / dims promised by TASKS."""
import gymnasium as gym
import numpy as np
import pytest
import torch

from torchrl_fmirl.envs import TASKS, make_env, make_gym_env, task_spec
from torchrl_fmirl.envs import factory as env_factory
from torchrl_fmirl.experts import FetchPickExpert, PointMazeExpert, make_expert


@pytest.mark.parametrize("seed", [0, None], ids=["seeded", "unseeded"])
@pytest.mark.parametrize("task", sorted(TASKS))
def test_task_builds_and_steps(task, seed):
    """Every task builds, resets and steps with and without a seed (catches a noise proxy that
    wraps gymnasium's generator before the env has created it: an unseeded hand_rotate's reset)."""
    spec = TASKS[task]
    env = make_env(task, seed=seed)
    td = env.rollout(20, break_when_any_done=False)
    assert td["observation"].shape[-1] == spec.obs_dim
    assert td["observation"].dtype == torch.float32
    assert td["next", "observation"].shape == td["observation"].shape
    assert td["action"].shape[-1] == spec.action_dim
    for key in ("reward", "done", "terminated", "truncated", "step_count", "episode_reward"):
        assert ("next", key) in td.keys(True), key
    assert env.observation_spec["observation"].shape[-1] == spec.obs_dim
    has_success = spec.metric == "success"
    assert (("next", "success") in td.keys(True)) == has_success
    if has_success:
        assert td["next", "success"].dtype == torch.bool
        assert td["next", "success"].shape == (20, 1)
        assert td["success"].shape == (20, 1)
        if not td["next", "done"][:-1].any():  # root success at t+1 is next success at t
            assert torch.equal(td["success"][1:], td["next", "success"][:-1])


def test_every_task_has_a_factory():
    for task in TASKS:
        assert callable(getattr(env_factory, f"make_{task}"))
    assert env_factory.make_pointmaze.__name__ == "make_pointmaze"


def test_horizon_truncates():
    env = make_env("pointmaze", seed=0, horizon=7)
    td = env.rollout(100)
    assert td.shape == (7,)
    assert td["next", "truncated"][-1].item() and td["next", "step_count"][-1].item() == 7


def test_generic_gym_id():
    env = make_env("Pendulum-v1", seed=0)
    td = env.rollout(5)
    assert td["observation"].shape == (5, 3) and "success" not in td["next"].keys()
    assert task_spec("Pendulum-v1").metric == "return"


def test_batched_envs():
    env = make_env("pointmaze", num_envs=2, seed=0)
    td = env.rollout(4)
    assert td.batch_size == (2, 4)
    assert td["next", "success"].shape == (2, 4, 1)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="Unknown task"):
        make_env("no_such_task")
    with pytest.raises(ValueError, match="num_envs"):
        make_env("pointmaze", num_envs=0)
    with pytest.raises(ValueError, match="wall"):
        make_env("pointmaze", start_cell=(0, 0))
    with pytest.raises(ValueError, match="same cell"):
        make_env("pointmaze", start_cell=(1, 1), goal_cell=(1, 1))
    with pytest.raises(ValueError, match="noise_scale"):
        make_env("fetch_pick", noise_scale=0.0)
    with pytest.raises(ValueError, match="spawn_noise"):
        make_env("antgoal", spawn_noise=-1.0)


def test_pointmaze_cells():
    env = make_env("pointmaze", seed=0, start_cell=(1, 1), goal_cell=(6, 6))
    obs = env.reset()["observation"]
    assert obs[:2].sub(torch.tensor([-2.5, 2.5])).abs().max() <= 0.26  # ±0.25 cell noise
    assert obs[4:6].sub(torch.tensor([2.5, -2.5])).abs().max() <= 0.26
    pairs = [((1, 1), (6, 6)), ((6, 6), (1, 1))]
    gym_env = make_gym_env("pointmaze", cell_pairs=pairs)
    seen = set()
    for seed in range(8):
        obs = gym_env.reset(seed=seed)[0]
        start, goal = np.sign(obs[:2]), np.sign(obs[4:6])
        assert (start == -goal).all()  # the two pairs are mirror images
        seen.add(tuple(start))
    assert seen == {(-1.0, 1.0), (1.0, -1.0)}


def test_fetch_noise_scale():
    base = make_gym_env("fetch_pick").unwrapped
    wide = make_gym_env("fetch_pick", noise_scale=2.0).unwrapped
    assert wide.obj_range == pytest.approx(2 * base.obj_range)
    assert wide.target_range == pytest.approx(2 * base.target_range)


def test_hand_noise_scale_changes_initial_position():
    a = make_gym_env("hand_rotate").reset(seed=3)[0]
    b = make_gym_env("hand_rotate", noise_scale=20.0).reset(seed=3)[0]
    # object position is observation[54:57]; goal z-rotation is untouched by the knob
    assert not np.allclose(a[54:57], b[54:57])


def _quat_angle(a, b):
    from gymnasium_robotics.utils import rotations

    return 2 * np.arccos(np.clip(rotations.quat_mul(a, rotations.quat_conjugate(b))[0], -1.0, 1.0))


def _object_quat(env):
    base = env.unwrapped
    return base._utils.get_joint_qpos(base.model, base.data, "object:joint")[3:].copy()


@pytest.mark.parametrize("noise_scale", [1.0, 1.5])
def test_hand_authors_variant_turns_the_settled_block_by_60_to_90_degrees(noise_scale):
    # The paper's Hand-rotate is the authors' easy env: start near the hand's pose, goal 60-90
    # degrees further about +z (widened by noise_scale - 1), tilt kept; the stock env's goal is
    # anywhere on the circle and untilted, which no expert here reaches.
    env = make_gym_env("hand_rotate", noise_scale=noise_scale)
    lo, hi = np.pi / 3 - (noise_scale - 1), np.pi / 2 + (noise_scale - 1)
    turns, starts = [], []
    for seed in range(12):
        env.reset(seed=seed)
        turns.append(_quat_angle(env.unwrapped.goal[3:], _object_quat(env)))
        starts.append(_object_quat(env))
    assert lo - 1e-6 <= min(turns) and max(turns) <= hi + 1e-6
    assert max(turns) - min(turns) > 0.5 * (hi - lo)  # drawn over the range, not fixed
    spread = max(_quat_angle(q, starts[0]) for q in starts)
    assert spread < 0.2 + 2 * (noise_scale - 1) + 0.1  # start within ~0.1 rad (+ settling) of one pose
    stock = make_gym_env("hand_rotate", variant="stock")
    stock_starts = [stock.reset(seed=seed) and _object_quat(stock) for seed in range(12)]
    assert max(_quat_angle(q, stock_starts[0]) for q in stock_starts) > 1.0


@pytest.mark.parametrize("variant", ["authors", "stock"])
def test_hand_reward_and_end_on_success(variant):
    env = make_gym_env("hand_rotate", variant=variant)
    env.reset(seed=1)
    _, reward, terminated, _, info = env.step(np.zeros(20))
    if variant == "authors":  # dense: minus the angle to the goal
        assert reward == pytest.approx(-_quat_angle(_object_quat(env), env.unwrapped.goal[3:]), abs=1e-6)
    else:
        assert reward == -1.0 and not info["is_success"]
    base = env.unwrapped  # put the block on its goal: success, and the authors' episode ends
    base._utils.set_joint_qpos(base.model, base.data, "object:joint", base.goal.copy())
    base._utils.set_joint_qvel(base.model, base.data, "object:joint", np.zeros(6))
    base._mujoco.mj_forward(base.model, base.data)
    _, _, terminated, _, info = env.step(np.zeros(20))
    assert info["is_success"] and terminated == (variant == "authors")


@pytest.mark.parametrize("task,knobs", [("hand_rotate", {}), ("hand_rotate", {"variant": "stock"})])
def test_robot_observations_are_gymnasium_roboticss_exactly(task, knobs):
    # the robot joints are read through precomputed indices (faster); a wrong index or order
    # would feed the students a permuted state
    from gymnasium_robotics.utils import mujoco_utils

    fast, stock = make_gym_env(task, **knobs), make_gym_env(task, **knobs)
    assert type(fast.unwrapped._utils).__name__ == "_IndexedJointReads"
    stock.unwrapped._utils = mujoco_utils
    rng = np.random.default_rng(0)
    pairs = [(fast.reset(seed=4)[0], stock.reset(seed=4)[0])]
    for _ in range(60):  # past the end of a 50-step episode: resets too
        action = rng.uniform(-1, 1, fast.action_space.shape)
        (a, _, end_a, cut_a, _), (b, _, end_b, cut_b, _) = fast.step(action), stock.step(action)
        pairs.append((a, b))
        assert (end_a, cut_a) == (end_b, cut_b)
        if end_a or cut_a:
            pairs.append((fast.reset()[0], stock.reset()[0]))
    for a, b in pairs:
        for x, y in ((a[k], b[k]) for k in a) if isinstance(a, dict) else [(a, b)]:
            assert np.array_equal(x, y) and x.dtype == y.dtype


def _assert_bitwise_equal(a, b, where="") -> None:
    """``a`` and ``b`` are the same nested dicts / tuples of the same types, dtypes, shapes and
    bytes (so ``-0.0`` against ``0.0`` or a last-bit difference fails, as ``==`` would not)."""
    assert type(a) is type(b), f"{where}: {type(a)} vs {type(b)}"
    if isinstance(a, dict):
        assert list(a) == list(b), f"{where}: keys {list(a)} vs {list(b)}"
        for k in a:
            _assert_bitwise_equal(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_bitwise_equal(x, y, f"{where}[{i}]")
    else:
        x, y = np.asarray(a), np.asarray(b)
        assert x.dtype == y.dtype and x.shape == y.shape, f"{where}: {x.dtype}{x.shape} vs {y.dtype}{y.shape}"
        assert np.array_equal(x, y) and x.tobytes() == y.tobytes(), f"{where}: {x} vs {y}"


def _step_side_by_side(fast, stock, rng, *, episodes, seed, action_scale=1.5, on_reset=None) -> int:
    """Resets (seeded, then unseeded: the envs' own generators go on) and steps both envs with the
    same random actions, float32 and float64, some outside the action box (clipped), comparing every
    returned value bit for bit; ``on_reset(env)`` is applied to both after each reset. Returns the
    number of steps."""
    shape, steps = fast.action_space.shape, 0
    for episode in range(episodes):
        kwargs = {"seed": seed + episode} if episode % 2 == 0 else {}
        pair = fast.reset(**kwargs), stock.reset(**kwargs)
        if on_reset is not None:
            on_reset(fast, episode), on_reset(stock, episode)
        _assert_bitwise_equal(*pair, f"episode {episode} reset")
        done = False
        while not done:
            action = rng.uniform(-action_scale, action_scale, shape).astype(
                np.float32 if steps % 2 else np.float64)
            a, b = fast.step(action), stock.step(action)
            _assert_bitwise_equal(a, b, f"episode {episode} step {steps}")
            done, steps = a[2] or a[3], steps + 1
    return steps


def _lean_and_stock(monkeypatch, module, cls_factory: str, stock_cls, make, **kwargs):
    """The package's env and the same maker's env with the stock class swapped back in."""
    fast = make(**kwargs)
    monkeypatch.setattr(module, cls_factory, lambda: stock_cls)
    stock = make(**kwargs)
    assert type(fast.unwrapped) is not type(stock.unwrapped) and type(stock.unwrapped) is stock_cls
    assert type(fast.unwrapped).__name__ == stock_cls.__name__  # env-state snapshots match by name
    return fast, stock


def _put_goal_on_object(env, episode):
    if episode % 3 == 2:  # is_success and a 0 (sparse) reward from the start of the episode
        base = env.unwrapped
        base.goal = base._utils.get_site_xpos(base.model, base.data, "object0").copy()


@pytest.mark.parametrize("knobs", [{}, {"noise_scale": 2.0, "reward_type": "dense"}])
def test_fetch_pick_steps_are_gymnasium_roboticss_exactly(knobs, monkeypatch):
    # the Fetch step is gymnasium-robotics' with fewer Python and numpy calls (ids found once, the
    # goal distance computed once, a scalar mat2euler): every observation entry, reward, flag and
    # info value must be the stock env's bit for bit, through resets and successes
    from gymnasium_robotics.envs.fetch.pick_and_place import MujocoFetchPickAndPlaceEnv

    from torchrl_fmirl.envs import robotics

    fast, stock = _lean_and_stock(monkeypatch, robotics, "_fetch_pick_cls", MujocoFetchPickAndPlaceEnv,
                                  robotics.make_fetch_pick_gym, horizon=30, **knobs)
    steps = _step_side_by_side(fast, stock, np.random.default_rng(1), episodes=6, seed=7,
                               on_reset=_put_goal_on_object)
    assert steps == 6 * 30


def test_fetch_mat2euler_is_rotations_exactly():
    from gymnasium_robotics.utils import rotations

    from torchrl_fmirl.envs.robotics import _mat2euler

    rng = np.random.default_rng(0)
    mats = list(rotations.quat2mat(rng.normal(size=(5000, 4))))  # quat2mat normalises
    q = rng.normal(size=(4,))
    for tilt in (np.pi / 2, -np.pi / 2):  # gimbal lock (cy <= 4 eps): the other branch
        for yaw in rng.uniform(-np.pi, np.pi, 50):
            mats.append(rotations.euler2mat(np.array([rng.uniform(-1, 1), tilt, yaw])))
    mats += [np.eye(3), -np.eye(3), rotations.quat2mat(q / np.linalg.norm(q))]
    lock = 0
    for mat in mats:
        mat = np.ascontiguousarray(mat, dtype=np.float64)
        lock += not np.hypot(mat[2, 2], mat[1, 2]) > rotations._EPS4
        _assert_bitwise_equal(_mat2euler(mat.ravel()), rotations.mat2euler(mat), f"{mat}")
    assert lock >= 50


@pytest.mark.parametrize("knobs", [{}, {"terminate_when_unhealthy": True, "progress_reward": 20.0,
                                        "frame_skip": 5}])
def test_antgoal_steps_are_gymnasium_ants_exactly(knobs, monkeypatch):
    # Ant-goal's Ant steps with fewer Python and numpy calls than gymnasium's AntEnv: the
    # observation, reward, flags and the whole info dict must be the stock env's bit for bit
    from gymnasium.envs.mujoco.ant_v5 import AntEnv

    from torchrl_fmirl.envs import ant_goal

    fast, stock = _lean_and_stock(monkeypatch, ant_goal, "_ant_cls", AntEnv, ant_goal.make_antgoal_gym,
                                  horizon=40, **knobs)
    steps = _step_side_by_side(fast, stock, np.random.default_rng(2), episodes=6, seed=3)
    assert steps >= 6


def test_hand_unknown_variant_or_empty_range_is_refused():
    with pytest.raises(ValueError, match="variant"):
        make_gym_env("hand_rotate", variant="easy")
    with pytest.raises(ValueError, match="noise_scale must be >= 0.8"):
        make_gym_env("hand_rotate", noise_scale=0.5)
    make_gym_env("hand_rotate", variant="stock", noise_scale=0.5).reset(seed=0)  # no angle range to empty


def test_antgoal_goal_and_reward():
    env = make_gym_env("antgoal")
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        goal = obs[-2:]
        assert np.linalg.norm(goal) == pytest.approx(5.0) and goal[1] >= 0
        obs, reward, *_ , info = env.step(env.action_space.sample())
        assert reward == pytest.approx(-info["distance"])
        assert np.linalg.norm(obs[:2] - goal) == pytest.approx(info["distance"])


def test_antgoal_progress_reward_pays_for_the_distance_walked():
    plain, shaped = make_gym_env("antgoal"), make_gym_env("antgoal", progress_reward=20.0)
    _, info = plain.reset(seed=4)
    shaped.reset(seed=4)
    start = info["distance"]
    for _ in range(3):
        action = np.full(8, 0.3)
        _, r_plain, *_, info_plain = plain.step(action)
        _, r_shaped, *_, info_shaped = shaped.step(action)
        assert info_plain["distance"] == pytest.approx(info_shaped["distance"])  # same dynamics
        assert r_shaped == pytest.approx(r_plain + 20.0 * (start - info_plain["distance"]))
        start = info_plain["distance"]
    with pytest.raises(ValueError, match="progress_reward"):
        make_gym_env("antgoal", progress_reward=-1.0)


def test_antgoal_steps_last_the_authors_0_1_seconds():
    # 50 steps of 0.1 s: Ant-v5's own 0.05 s would leave half the time to walk to the goal
    env = make_gym_env("antgoal")
    assert env.unwrapped.dt == pytest.approx(0.1) and env.unwrapped.frame_skip == 10
    env.reset(seed=0)
    before = env.unwrapped.data.time
    env.step(np.zeros(8))
    assert env.unwrapped.data.time - before == pytest.approx(0.1)  # simulated time per step
    assert make_gym_env("antgoal", frame_skip=5).unwrapped.dt == pytest.approx(0.05)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="frame_skip"):
            make_gym_env("antgoal", frame_skip=bad)


def test_env_settings_are_the_builders_defaults_under_the_knobs():
    from torchrl_fmirl.envs import env_settings

    settings = env_settings("antgoal", progress_reward=20.0)
    assert settings["frame_skip"] == 10 and settings["progress_reward"] == 20.0 and settings["horizon"] == 50
    assert env_settings("hopper") == {"horizon": 1000}
    # every documented knob of a task is a builder argument with that default
    for name, spec in TASKS.items():
        assert {k: env_settings(name)[k] for k in spec.knobs} == spec.knobs, name


def _flipped_antgoal_step(**kwargs):
    env = make_gym_env("antgoal", **kwargs)
    env.reset(seed=0)
    ant = env.unwrapped
    qpos, qvel = ant.data.qpos.copy(), ant.data.qvel.copy()
    qpos[2] = 1.5  # torso above Ant's healthy height range (0.2, 1.0)
    ant.set_state(qpos, qvel)
    return env.step(np.zeros(env.action_space.shape))


def test_antgoal_does_not_pay_a_learner_to_fall():
    # With a reward of -distance, ending the episode on an unhealthy Ant makes falling the
    # best policy: by default the episode goes on; the stock rule is one knob away.
    _, _, terminated, truncated, _ = _flipped_antgoal_step()
    assert not terminated and not truncated
    _, _, terminated, _, _ = _flipped_antgoal_step(terminate_when_unhealthy=True)
    assert terminated


def test_registered_gym_ids():
    env = gym.make(TASKS["antgoal"].gym_id)
    assert env.observation_space.shape == (TASKS["antgoal"].obs_dim,)


def test_pointmaze_expert_succeeds():
    env = make_env("pointmaze", seed=7)
    expert = PointMazeExpert.from_env(env)
    for _ in range(4):
        td = env.rollout(400, expert)
        assert td["next", "success"][-1].item()


def test_fetch_expert_succeeds():
    env = make_env("fetch_pick", seed=7)
    expert = make_expert("fetch_pick", "scripted", env)
    assert isinstance(expert, FetchPickExpert)
    for _ in range(3):
        td = env.rollout(50, expert)
        assert td["next", "success"][-1].item()


def test_expert_rejects_wrong_observation():
    with pytest.raises(ValueError, match="6-dim"):
        PointMazeExpert()(make_env("Pendulum-v1").reset())
    with pytest.raises(ValueError, match="No 'planner' expert for 'hopper'"):
        make_expert("hopper", "planner", None)
    with pytest.raises(ValueError, match="No expert"):  # a task without any expert
        make_expert("Pendulum-v1", "planner", None)


def test_parse_knobs_reads_json_values_and_rejects_malformed_items():
    from torchrl_fmirl.envs import parse_knobs

    assert parse_knobs(["noise_scale=2.25", "horizon=100", "reward_type=dense", "cell_pairs=[[[1,1],[1,2]]]"]) == {
        "noise_scale": 2.25, "horizon": 100, "reward_type": "dense", "cell_pairs": [[[1, 1], [1, 2]]]}
    assert parse_knobs(None) == {}
    for bad in ("noise_scale", "=2"):
        with pytest.raises(ValueError, match="KEY=VALUE"):
            parse_knobs([bad])


def test_eval_expert_recipe_passes_knobs_to_the_env():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[2] / "recipes" / "tools" / "eval_expert.py"
    spec = importlib.util.spec_from_file_location("eval_expert", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main(["--task", "fetch_pick", "--expert", "scripted", "--num-episodes", "2", "--knob", "horizon=7"])
    assert out["knobs"] == {"horizon": 7} and out["transitions"] == 14  # 2 episodes truncated at 7 steps
    with pytest.raises(ValueError, match="noise_scale"):
        module.main(["--task", "fetch_pick", "--expert", "scripted", "--num-episodes", "1", "--knob", "noise_scale=-1"])
