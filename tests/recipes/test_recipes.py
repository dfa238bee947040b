"""End-to-end smoke tests of recipes/fmirl_ppo.py and recipes/tools/evaluate.py (subprocesses)."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

import conftest
from conftest import ROOT, check_run_dir

RECIPE = ROOT / "recipes" / "fmirl_ppo.py"
TINY = conftest.TINY["fmirl_ppo"]


def run_recipe(args, run_dir, *, timeout=300, env_extra=None):
    """The PPO recipe's tiny run (:data:`conftest.TINY`) with ``args``, in ``run_dir``."""
    return conftest.run_recipe("fmirl_ppo", args, run_dir, timeout=timeout, env_extra=env_extra)


@pytest.fixture(scope="module")
def hopper_demos(tmp_path_factory):
    """A tiny demonstration set for a return task (no shipped Hopper expert needed)."""
    from torchrl_fmirl.data import save_demonstrations
    from torchrl_fmirl.data.collect import collect_episodes
    from torchrl_fmirl.envs import make_env

    env = make_env("hopper", seed=0)
    demos = collect_episodes(env, None, 3, max_steps=100)
    path = tmp_path_factory.mktemp("demos") / "hopper_random"
    save_demonstrations(demos, path, {"task": "hopper", "expert": "random", "command": "test fixture"})
    return path


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
def test_pointmaze_success_task_with_csv_logging(tmp_path):
    run_dir = tmp_path / "maze"
    proc = run_recipe(["task=pointmaze", "collector.total_frames=512", "eval.interval_frames=256",
                       "demos.coverage=0.5", "demos.num_episodes=null"], run_dir)
    assert "final eval" in proc.stdout
    # without a terminal (no progress bar) one line per evaluation, also in the run's log file
    run_log = (run_dir / "fmirl_ppo.log").read_text()
    assert "frames 256/512 |" in proc.stdout and "frames 256/512 |" in run_log and "final eval" in run_log
    from torchrl_fmirl.data import load_demonstrations

    n = load_demonstrations("pointmaze", coverage=0.5).shape[0]
    assert n < load_demonstrations("pointmaze").shape[0]
    assert f"demonstrations pointmaze: {n} transitions" in proc.stdout  # demos.coverage reaches the data
    metrics = check_run_dir(run_dir, "success")
    assert any("eval/success_mean" in r for r in metrics["history"][:-1])  # periodic eval
    scalars = run_dir / "logs" / "fmirl_ppo_pointmaze_s0" / "scalars"
    assert (scalars / "train" / "loss_objective.csv").exists() and (scalars / "disc" / "d_expert.csv").exists()


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
def test_hopper_return_task_with_wandb_offline(tmp_path, hopper_demos):
    run_dir = tmp_path / "hopper"
    run_recipe([
        "task=hopper", f"demos.name={hopper_demos}", "collector.total_frames=512", "logger.backend=wandb",
        "task.max_episode_steps=100",
    ], run_dir)
    check_run_dir(run_dir, "return")
    assert list((run_dir / "wandb").glob("offline-run-*")), "wandb offline run directory missing"


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
def test_reference_code_profile_runs(tmp_path):
    run_recipe(["task=pointmaze", "profile=reference_code", "discriminator.hidden_dim=32",
                "collector.total_frames=256", "reward.num_samples=1"], tmp_path / "ref")
    cfg = (tmp_path / "ref" / "hydra" / "config.yaml").read_text()
    assert "time_sampling: antithetic" in cfg and "fm_bc_coeff: 1.0" in cfg and "normalize: true" in cfg


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
def test_same_seed_same_first_iterations(tmp_path):
    args = ["task=pointmaze", "collector.total_frames=512", "logger.backend=", "seed=3"]
    h1 = json.loads((run_recipe(args, tmp_path / "a") and tmp_path / "a" / "metrics.json").read_text())["history"]
    h2 = json.loads((run_recipe(args, tmp_path / "b") and tmp_path / "b" / "metrics.json").read_text())["history"]
    assert len(h1) == len(h2) == 3
    keys = ("disc/loss_discriminator", "train/loss_objective", "train/loss_fm_regularization",
            "train/learned_reward_mean")
    for r1, r2 in zip(h1[1:], h2[1:]):
        for key in keys:
            assert r1[key] == r2[key], key
    other = ["seed=4" if a == "seed=3" else a for a in args]
    h3 = json.loads((run_recipe(other, tmp_path / "c") and tmp_path / "c" / "metrics.json").read_text())["history"]
    assert all(h3[1][key] != h1[1][key] for key in keys)  # a different seed gives different runs


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
def test_kill_after_first_checkpoint_and_resume(tmp_path):
    run_dir = tmp_path / "resume"
    args = [*TINY, "task=pointmaze", "collector.total_frames=2048", "checkpoint.interval_batches=1",
            "logger.backend=csv", f"hydra.run.dir={run_dir}"]
    env = {**os.environ, "WANDB_MODE": "offline"}
    proc = subprocess.Popen([sys.executable, str(RECIPE), *args], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = run_dir / "checkpoint.pt"
    deadline = time.time() + 240
    while not ckpt.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert ckpt.exists(), "no checkpoint written"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    frames_at_kill = torch.load(ckpt, weights_only=True)["frames"]
    assert 0 < frames_at_kill < 2048
    resumed = subprocess.run([sys.executable, str(RECIPE), "--resume", str(run_dir)], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stdout[-2000:] + resumed.stderr[-2000:]
    assert f"resumed {run_dir} at frame {frames_at_kill}" in resumed.stdout
    history = json.loads((run_dir / "metrics.json").read_text())["history"]
    frames = [r["frames"] for r in history]
    assert frames == list(range(0, 2049, 256))  # no batch lost or repeated
    # killed after the last checkpoint, before the final artefacts: resuming only writes them
    (run_dir / "metrics.json").unlink()
    (run_dir / "student.pt2").unlink()
    again = subprocess.run([sys.executable, str(RECIPE), "--resume", str(run_dir)], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert (run_dir / "student.pt2").exists()
    assert [r["frames"] for r in json.loads((run_dir / "metrics.json").read_text())["history"]] == frames


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
def test_evaluate_recipe_on_saved_student(tmp_path):
    run_dir = tmp_path / "maze"
    run_recipe(["task=pointmaze", "collector.total_frames=256", "logger.backend="], run_dir)
    proc = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "tools" / "evaluate.py"), "--policy", str(run_dir / "student.pt2"),
         "--task", "pointmaze", "--episodes", "2", "--seed", "1"],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["episodes"] == 2
    # the script's numbers are those of the saved student on that env and seed (a check that can
    # fail, unlike 0 <= success <= 1): the same evaluation in this process gives the same result
    from tensordict.nn import TensorDictModule

    from torchrl_fmirl.envs import make_env
    from torchrl_fmirl.training import evaluate_policy, load_student

    policy = TensorDictModule(load_student(run_dir / "student.pt2"), in_keys=["observation"], out_keys=["action"])
    expected = evaluate_policy(make_env("pointmaze", seed=1), policy, 2, max_steps=1000)
    for key in ("success_mean", "success_std", "return_mean", "return_std"):
        assert result[key] == pytest.approx(expected[key], abs=1e-6), key


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
def test_the_discriminator_learns_to_separate_expert_from_agent(tmp_path):
    """A recipe smoke test that asserts learning: after a few iterations the discriminator rates
    the expert's pairs above the agent's (D_expert > D_agent, and its accuracy beats chance)."""
    run_dir = tmp_path / "learn"
    run_recipe(["task=pointmaze", "collector.total_frames=1024", "discriminator.updates_per_batch=16",
                "logger.backend=", "eval.interval_frames=1024"], run_dir)
    history = json.loads((run_dir / "metrics.json").read_text())["history"]
    trained = [r for r in history if "disc/d_expert" in r]
    assert len(trained) == 4
    last = trained[-1]
    assert last["disc/d_expert"] > last["disc/d_agent"] + 0.05, last
    assert (last["disc/accuracy_expert"] + last["disc/accuracy_agent"]) / 2 > 0.6, last


def test_non_finite_loss_saves_state_and_stops_with_a_named_error():
    from tensordict import TensorDict

    from torchrl_fmirl.training.run import (
        NonFiniteLossError,
        guarded_total_loss,
    )

    saved = []
    ok = TensorDict({"loss_a": torch.tensor(1.0), "loss_b": torch.tensor(2.0),
                     "entropy": torch.tensor(float("nan"))}, [])
    assert float(guarded_total_loss(ok, "ppo", 3, lambda: saved.append(1))) == 3.0 and not saved
    bad = TensorDict({"loss_a": torch.tensor(1.0), "loss_fm_regularization": torch.tensor(float("nan"))}, [])
    with pytest.raises(NonFiniteLossError, match=r"ppo: loss_fm_regularization = nan at iteration 7"):
        guarded_total_loss(bad, "ppo", 7, lambda: saved.append(1))
    assert saved == [1]
    with pytest.raises(ValueError, match="no loss_"):
        guarded_total_loss(TensorDict({"entropy": torch.tensor(1.0)}, []), "ppo", 1, lambda: None)


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
@pytest.mark.parametrize("method", ["gail", "drail", "airl", "wail", "vail"])
def test_adversarial_baselines_run_through_the_same_recipe(tmp_path, method):
    run_dir = tmp_path / method
    run_recipe([f"method={method}", "task=pointmaze", "collector.total_frames=512", "logger.backend=csv"], run_dir)
    metrics = check_run_dir(run_dir, "success")
    assert metrics["history"][1]["train/loss_fm_regularization"] == 0.0
    assert (run_dir / "logs" / f"{method}_ppo_pointmaze_s0").exists()
    row = metrics["history"][1]
    expected = {"wail": "disc/loss_gradient_penalty",
                "vail": "disc/loss_bottleneck"}.get(method, "disc/loss_discriminator")
    assert expected in row and all(torch.isfinite(torch.tensor(v)) for k, v in row.items() if k.startswith("disc/"))


PROFILES = ("paper", "reference_code", "fast")
METHODS = ("fmirl", "gail", "drail", "airl", "wail", "vail", "survival")


def _composes_and_validates(task, profile, method):
    sys.path.insert(0, str(ROOT / "tests"))
    from bad_input_cases import compose

    cfg = compose(f"task={task}", f"profile={profile}", f"method={method}")  # with the schema check
    assert cfg.task.name == {"hopper_200_pairs": "hopper"}.get(task, task)
    assert cfg.discriminator.kind == {"fmirl": "fm", "survival": "fm"}.get(method, method)
    if method != "fmirl":
        assert cfg.fm.coeff == 0


def _tasks():
    tasks = sorted(p.stem for p in (ROOT / "recipes" / "config" / "task").glob("*.yaml"))
    assert {"pointmaze", "hopper", "walker2d", "fetch_pick", "hand_rotate", "antgoal"} <= set(tasks)
    return tasks


def test_every_task_profile_and_method_composes_and_validates():
    """Every task with every profile, the methods taken in turn (each method meets every profile
    and three tasks): catches a preset, profile or method group that does not compose or fails the
    schema. The full product is the slow test below."""
    for i, task in enumerate(_tasks()):
        for j, profile in enumerate(PROFILES):
            _composes_and_validates(task, profile, METHODS[(i * len(PROFILES) + j) % len(METHODS)])


@pytest.mark.slow  # 147 Hydra composes: about a minute
def test_every_task_profile_method_combination_composes_and_validates():
    for task in _tasks():
        for profile in PROFILES:
            for method in METHODS:
                _composes_and_validates(task, profile, method)


def test_the_profiles_and_tasks_choose_their_documented_settings():
    sys.path.insert(0, str(ROOT / "tests"))
    from bad_input_cases import compose

    paper = compose("profile=paper")
    ref = compose("profile=reference_code", "task=hopper")
    assert (paper.discriminator.hidden_dim, ref.discriminator.hidden_dim) == (128, 1024)
    assert (paper.reward.type, ref.reward.type) == ("airl", "airl_positive")
    # the fast profile takes the task's reward type: the positive offset where falling ends episodes
    fast = {t: compose(f"task={t}").reward.type for t in ("hopper", "walker2d", "pointmaze", "fetch_pick")}
    assert fast == {"hopper": "airl_positive", "walker2d": "airl_positive", "pointmaze": "airl", "fetch_pick": "airl"}
    assert compose("task=hopper", "method=gail").reward.type == "gail"
    assert ([compose(f"task={t}", "method=drail").reward.type for t in ("hopper", "pointmaze")]
            == ["airl_positive", "airl"])
    assert (paper.fm.coeff, paper.fm.reduction, ref.fm.coeff, ref.fm.reduction) == (2.0, "sum", 0.5, "mean")


@pytest.mark.slow  # subprocess smoke
def test_multirun_gives_each_job_its_own_run_directory(tmp_path):
    """`-m seed=0,1`: Hydra's sweep dir/subdir of the root config, one complete run per job."""
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    proc = subprocess.run([sys.executable, str(RECIPE), "-m", "seed=0,1", *TINY, "collector.total_frames=256",
                           "eval.interval_frames=256", "task.max_episode_steps=20", "discriminator.pretrain_steps=5",
                           f"hydra.sweep.dir={tmp_path}"],
                          capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for job, seed in ((0, 0), (1, 1)):
        metrics = json.loads((tmp_path / f"{job}_seed{seed}" / "metrics.json").read_text())
        assert metrics["summary"]["seed"] == seed
