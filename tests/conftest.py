"""What the tests share: the recipes' configs (:func:`compose_recipe`, also the ``compose`` fixture),
their smallest runs (:data:`TINY`), a recipe run in a subprocess (:func:`run_recipe`) and a small
FM teacher (:func:`make_disc`). Test modules import them from here (``from conftest import ...``;
tests/ is on ``sys.path``), one definition each."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import torchrl_fmirl.training  # noqa: F401  (registers the recipes' config groups in Hydra's ConfigStore)

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "recipes" / "config"


def compose_recipe(*overrides: str, recipe: str = "fmirl_ppo", check: bool = False):
    """``recipe``'s Hydra config with ``overrides``, composed as its command line would (the YAML
    tree plus the ConfigStore groups); with ``check``, also validated by the recipe's schema
    (:func:`~torchrl_fmirl.training.config_schema.check_config`), as the recipe does first."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name=recipe, overrides=list(overrides))
    if check:
        from torchrl_fmirl.training.config_schema import check_config

        check_config(cfg, recipe)
    return cfg


@pytest.fixture
def compose():
    """:func:`compose_recipe`."""
    return compose_recipe


# The smallest run of each recipe that still goes through every part of it (a couple of batches or a few
# dozen steps, 32-unit networks, one-episode evaluations): the subprocess smokes start from it and add
# their own overrides after it (a later key wins). The PPO recipe's discriminator keys are FM-IRL's;
# :func:`run_recipe` fits them to the method's kind (:func:`for_method`).
TINY = {
    "fmirl_ppo": [  # pointmaze unless a test names another task
        "task=pointmaze", "collector.frames_per_batch=256", "env.num_envs=2", "ppo.epochs=2",
        "ppo.num_minibatches=4", "ppo.hidden_sizes=[32,32]", "discriminator.hidden_dim=32",
        "discriminator.num_layers=2", "discriminator.updates_per_batch=2", "discriminator.batch_size=64",
        "reward.num_samples=4", "fm.steps=4", "fm.num_generated=64", "fm.pool_size=256", "eval.episodes=1",
        "eval.final_episodes=2",
    ],
    "fmirl_sac": [  # no task: each test names one
        "collector.frames_per_batch=100", "sac.init_random_frames=100", "sac.utd=0.5", "sac.batch_size=64",
        "sac.hidden_sizes=[32,32]", "sac.buffer_size=2000", "discriminator.hidden_dim=32",
        "discriminator.num_layers=2", "discriminator.updates_per_batch=2", "discriminator.batch_size=64",
        "discriminator.pretrain_steps=5", "reward.num_samples=4", "fm.steps=4", "fm.pool_size=256",
        "eval.episodes=1", "eval.final_episodes=1", "checkpoint.interval_batches=2",
    ],
    "bc": [
        "train.steps=40", "train.batch_size=64", "network.hidden_dim=32", "network.num_layers=1", "fp.steps=4",
        "dp.num_steps=8", "eval.interval_steps=20", "eval.episodes=1", "eval.final_episodes=2",
        "task.max_episode_steps=30", "checkpoint.interval_steps=20",
    ],
    "fm_policy_rl": [
        "task=pointmaze", "collector.total_frames=256", "collector.frames_per_batch=128", "env.num_envs=2",
        "optim.epochs=2", "optim.num_minibatches=2", "policy.steps=4", "policy.hidden_dim=32",
        "critic.hidden_sizes=[32,32]", "eval.episodes=1", "eval.final_episodes=1", "eval.interval_frames=128",
    ],
}

METHOD_KINDS = {"fmirl": "fm", "survival": "fm", "drail": "drail", "gail": "gail", "airl": "airl", "wail": "wail",
                "vail": "vail"}
# wandb offline and silent: a smoke never reaches the network, whatever the logger backend
RECIPE_ENV = {"WANDB_MODE": "offline", "WANDB_SILENT": "true"}


def for_method(overrides: list[str], args: list[str]) -> list[str]:
    """``overrides`` fitted to the discriminator kind ``args`` select (``method=...``): each kind's
    section refuses another kind's keys, so the FM teacher's size keys become a small MLP
    (``discriminator.hidden_sizes=[32]``) for the MLP kinds and its other own keys are dropped."""
    from dataclasses import fields

    from torchrl_fmirl.training import DISCRIMINATOR_CONFIGS

    method = next((a.split("=", 1)[1] for a in args if a.startswith("method=")), "fmirl")
    own = {f.name for f in fields(DISCRIMINATOR_CONFIGS[METHOD_KINDS[method]])}
    kept = [o for o in overrides if not o.startswith("discriminator.") or o.split("=")[0].split(".", 1)[1] in own]
    if "hidden_sizes" in own and len(kept) < len(overrides):
        kept.append("discriminator.hidden_sizes=[32]")
    return kept


def run_recipe(recipe: str, args: list[str], run_dir: Path | None = None, *, tiny: bool = True, timeout: int = 300,
               env_extra: dict | None = None, root: Path = ROOT, check: bool = True) -> subprocess.CompletedProcess:
    """``python recipes/<recipe>.py [TINY[recipe]] args hydra.run.dir=<run_dir>`` in a subprocess from
    ``root`` (the checkout), with :data:`RECIPE_ENV`; ``tiny`` puts the recipe's :data:`TINY` first
    (fitted to the method's kind), ``run_dir`` is left out for a ``--resume`` (which names its own).
    With ``check``, a non-zero exit fails the test with the run's last output."""
    cmd = [sys.executable, str(root / "recipes" / f"{recipe}.py"),
           *(for_method(TINY[recipe], args) if tiny else []), *args]
    if run_dir is not None and "--resume" not in args:
        cmd.append(f"hydra.run.dir={run_dir}")
    env = {**os.environ, **RECIPE_ENV, **(env_extra or {})}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=root)  # noqa: PLW1510
    if check:
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def check_run_dir(run_dir: Path, metric: str) -> dict:
    """The artefacts of a finished PPO-recipe run in ``run_dir`` (checkpoint, exported student, metrics with
    the env record, the demonstrations' digest and the untrained evaluation); returns its metrics.json."""
    import json

    for name in ("checkpoint.pt", "student.pt2", "metrics.json", "learning_curve.png", "hydra/config.yaml"):
        assert (run_dir / name).exists(), name
    metrics = json.loads((run_dir / "metrics.json").read_text())
    final = metrics["summary"]["final"]
    assert f"eval/{metric}_mean" in final
    from torchrl_fmirl.envs import env_settings, task_spec

    # the env as built, defaults included (no knobs given here): what tells a later default change apart
    task = metrics["summary"]["task"]
    assert metrics["summary"]["env"] == {"gym_id": task_spec(task).gym_id, "knobs": {},
                                         "settings": json.loads(json.dumps(env_settings(task)))}
    demos = metrics["summary"]["demos"]  # which files it trained on: the set's manifest digest
    assert len(demos["manifest_sha256"]) == 64 and demos["name"]
    assert metrics["history"][-1]["frames"] >= 512
    assert metrics["history"][0]["frames"] == 0 and f"eval/{metric}_mean" in metrics["history"][0]  # untrained
    row = metrics["history"][1]
    for key in ("train/loss_objective", "train/loss_fm_regularization", "disc/d_expert", "disc/accuracy_agent",
                "time/fps", "train/learned_reward_mean"):
        assert key in row, key
    # the exported student loads with plain torch and acts on raw observations
    student = torch.export.load(str(run_dir / "student.pt2")).module()
    obs_dim = torch.load(run_dir / "checkpoint.pt", weights_only=True)["discriminator"]["observation_loc"].shape[0]
    act = student(torch.zeros(5, obs_dim))
    assert act.shape[0] == 5 and torch.isfinite(act).all()
    return metrics


def load_benchmark(script: str, name: str | None = None):
    """``benchmarks/<script>.py`` as a module (the folder is scripts, not a package), registered in
    ``sys.modules`` under ``name`` (default ``<script>_benchmark``) so that every test module that
    loads it shares one copy (and its dataclasses pickle)."""
    import importlib.util

    name = name or f"{script}_benchmark"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{script}.py")
    module = sys.modules.setdefault(name, importlib.util.module_from_spec(spec))
    spec.loader.exec_module(module)
    return module


def make_disc(observation_dim: int, action_dim: int, **kwargs):
    """A small FM teacher for unit tests (a 32-unit, 2-layer field unless ``kwargs`` say otherwise;
    the other keyword arguments go to :class:`~torchrl_fmirl.FlowMatchingDiscriminator`)."""
    from torchrl_fmirl.modules import FlowMatchingDiscriminator

    return FlowMatchingDiscriminator(observation_dim, action_dim, **{"hidden_dim": 32, "num_layers": 2, **kwargs})


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    yield


def pytest_configure(config):
    # the tests' networks are tiny: one thread is as fast and avoids oversubscribing the two
    # cores when other processes (recipe subprocesses, background runs) share the machine
    torch.set_num_threads(1)


@pytest.fixture
def broken_compile(monkeypatch):
    """``torch.compile`` as where inductor cannot compile (e.g. no C++ compiler): the compiled
    function raises when called."""
    def compile_that_fails(fn, **kwargs):
        def run(*args, **kw):
            raise RuntimeError("no C++ compiler")
        return run

    monkeypatch.setattr(torch, "compile", compile_that_fails)
