"""The recipes as an installed package: recipes/ is installed as ``torchrl_fmirl.recipes`` (configs as
package data) with console commands (pyproject's ``[project.scripts]``). The slow tests install a wheel
of this checkout into a fresh venv and run the commands from a folder outside the checkout."""
import ast
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _pyproject() -> dict:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_wheel_lists_every_package():
    """The package list is explicit (a folder mapped with package-dir is not discovered): it must name
    every package under torchrl_fmirl/ and recipes/, or the wheel silently lacks it."""
    from setuptools import find_packages

    tool = _pyproject()["tool"]["setuptools"]
    assert tool["package-dir"] == {"torchrl_fmirl.recipes": "recipes"}
    found = {*find_packages(str(ROOT), include=["torchrl_fmirl", "torchrl_fmirl.*"]),
             *("torchrl_fmirl." + p for p in find_packages(str(ROOT), include=["recipes", "recipes.*"]))}
    assert sorted(tool["packages"]) == sorted(found)
    assert tool["package-data"]["torchrl_fmirl.recipes.config"] == ["**/*.yaml"]


def test_every_recipe_and_tool_is_a_console_command():
    scripts = _pyproject()["project"]["scripts"]
    targets = {}
    for name, target in scripts.items():
        module, _, func = target.partition(":")
        assert name.startswith("fmirl-") and module.startswith("torchrl_fmirl.recipes.") and func == "cli", target
        path = ROOT / "recipes" / Path(*module.split(".")[2:]).with_suffix(".py")
        tree = ast.parse(path.read_text())
        assert any((isinstance(n, ast.FunctionDef) and n.name == "cli")
                   or (isinstance(n, ast.Assign) and any(getattr(t, "id", None) == "cli" for t in n.targets))
                   for n in tree.body), f"{path}: no cli"
        targets[path.relative_to(ROOT).as_posix()] = name
    files = {p.relative_to(ROOT).as_posix() for p in [*ROOT.glob("recipes/*.py"), *ROOT.glob("recipes/tools/*.py")]
             if p.name != "__init__.py"}
    assert set(targets) == files
    assert targets["recipes/fmirl_ppo.py"] == "fmirl-ppo"
    assert targets["recipes/tools/train_expert.py"] == "fmirl-train-expert"


# ----------------------------------------------------------------------------- installed from a wheel

@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(venv, work)``: a fresh venv outside the checkout with a wheel of this checkout installed
    (``--no-deps``, no network); the dependencies (torch, torchrl, hydra, ...) are this environment's,
    made visible behind the venv's own site-packages. ``work`` is an empty folder to run in."""
    from importlib.metadata import PackageNotFoundError, version

    def at_least(dist, wanted):
        try:
            return tuple(int(x) for x in version(dist).split(".")[:2]) >= wanted
        except (PackageNotFoundError, ValueError):  # not installed, or not a plain-numbers version
            return False

    if not (at_least("setuptools", (70, 1)) and at_least("pip", (22, 3))):
        pytest.skip("building and installing the wheel offline needs setuptools >= 70.1 (the dev extra) "
                    "and pip >= 22.3")
    base = tmp_path_factory.mktemp("install")
    assert not base.resolve().is_relative_to(ROOT)  # run outside the checkout: nothing found through the cwd
    src = base / "src"  # a copy, so the build writes nothing into the checkout (build/, *.egg-info)
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv*", "venv", "runs", "outputs", "multirun", "wandb", "build", "dist", "*.egg-info",
        "__pycache__", ".*_cache"))
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(base / "dist"),
          str(src)], timeout=300)
    (wheel,) = (base / "dist").glob("torchrl_fmirl-*.whl")
    venv = base / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)], timeout=300)
    python = venv / "bin" / "python"
    # installed before the dependencies are made visible, so pip does not see this environment's
    # (editable) torchrl_fmirl as already installed
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", "--no-index",
          str(wheel)], timeout=300)
    site = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip()
    ours = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    (Path(site) / "zz_test_dependencies.pth").write_text("".join(f"{p}\n" for p in ours))
    work = base / "work"
    work.mkdir()
    return venv, work


def _run(cmd, timeout=600, **kwargs):
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)  # noqa: PLW1510
    assert proc.returncode == 0, f"{cmd}\n" + proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def _command(venv: Path, work: Path, *args, timeout=600):
    """``venv/bin/<args[0]> args[1:]`` in ``work``, without this process' PYTHONPATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env.update({"WANDB_MODE": "offline", "WANDB_SILENT": "true", "OMP_NUM_THREADS": "1"})
    return _run([str(venv / "bin" / args[0]), *args[1:]], timeout=timeout, cwd=work, env=env)


@pytest.mark.slow  # wheel + venv + two tiny training runs in subprocesses
def test_installed_commands_train_the_default_and_a_user_task(installed):
    import yaml
    from omegaconf import OmegaConf

    import conftest

    TINY = conftest.TINY["fmirl_ppo"]

    venv, work = installed
    where = _command(venv, work, "python", "-c", "import torchrl_fmirl.recipes.fmirl_ppo as m; print(m.__file__)")
    assert Path(where.stdout.strip()).is_relative_to(venv)  # the installed copy, not the checkout

    # 1. `fmirl-ppo`: the embedded default (Hopper's 200 pairs, profile fast), a tiny budget; run directory in the cwd
    _command(venv, work, "fmirl-ppo", *(o for o in TINY if not o.startswith("task=")), "collector.total_frames=256")
    (metrics,) = work.glob("runs/fmirl_ppo/hopper/*/metrics.json")
    run_dir = metrics.parent
    summary = json.loads(metrics.read_text())["summary"]
    assert summary["task"] == "hopper" and summary["frames"] == 256
    sources = yaml.safe_load((run_dir / "hydra" / "hydra.yaml").read_text())["hydra"]["runtime"]["config_sources"]
    main = next(s for s in sources if s["provider"] == "main")
    assert main == {"path": "torchrl_fmirl.recipes.config", "schema": "pkg", "provider": "main"}  # package data

    # 2. a user's own task preset in their own folder: `fmirl-ppo --config-dir <tasks> task=tiny_maze`
    tasks = work.parent / "my_tasks"
    (tasks / "task").mkdir(parents=True)
    (tasks / "task" / "tiny_maze.yaml").write_text(
        "name: pointmaze            # a task name or gymnasium id; demos.name defaults to it\n"
        "metric: success\n"
        "num_envs: 2\n"
        "frames_per_batch: 256\n"
        "total_frames: 256\n"
        "eval_interval: 256\n"
        "max_episode_steps: 100\n"
        "reference_code: {reward_type: airl}   # profile=fast reads the reward type from here\n")
    user_run = work / "user_run"
    preset_keys = ("task=", "collector.frames_per_batch=", "env.num_envs=")  # from the preset this time
    overrides = [o for o in TINY if not o.startswith(preset_keys)]
    _command(venv, work, "fmirl-ppo", "--config-dir", str(tasks), "task=tiny_maze", *overrides,
             f"hydra.run.dir={user_run}")
    cfg = OmegaConf.to_container(OmegaConf.load(user_run / "hydra" / "config.yaml"), resolve=True)
    assert cfg["task"]["max_episode_steps"] == 100 and cfg["env"]["num_envs"] == 2
    assert cfg["collector"]["total_frames"] == 256 and cfg["reward"]["type"] == "airl"
    assert json.loads((user_run / "metrics.json").read_text())["summary"]["frames"] == 256

    # 3. --resume of that run finds its task again when the command names its --config-dir (a recorded
    # one is never taken on its own: presets can set hydra.* keys); the run is complete, so it goes
    # straight to the final artefacts
    (user_run / "metrics.json").unlink()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    unnamed = subprocess.run([str(venv / "bin" / "fmirl-ppo"), "--resume", str(user_run)], capture_output=True,
                             text=True, timeout=600, cwd=work, env=env)  # noqa: PLW1510
    assert unnamed.returncode != 0 and f"--resume {user_run} --config-dir {tasks}" in unnamed.stderr
    _command(venv, work, "fmirl-ppo", "--resume", str(user_run), "--config-dir", str(tasks))
    assert json.loads((user_run / "metrics.json").read_text())["summary"]["frames"] == 256
    assert (user_run / "student.safetensors").is_file()


@pytest.mark.slow
def test_import_layers_hold_for_the_installed_recipes(installed):
    """In a checkout the recipes lie outside torchrl_fmirl/ and are not scanned; installed they are, as
    the top layer of pyproject's contract."""
    venv, work = installed
    code = ("import sys, grimp, torchrl_fmirl; from importlinter.cli import lint_imports; "
            "assert 'torchrl_fmirl.recipes.tools.train_expert' in grimp.build_graph('torchrl_fmirl').modules; "
            f"print(torchrl_fmirl.__file__); sys.exit(lint_imports(config_filename={str(ROOT / 'pyproject.toml')!r}, "
            "no_cache=True))")
    proc = _command(venv, work, "python", "-c", code)
    assert Path(proc.stdout.splitlines()[0]).is_relative_to(venv) and "2 kept, 0 broken" in proc.stdout
