"""The learning grid and its runners, for ``benchmarks/learning.py run`` and ``sweep``: the methods
(:data:`METHODS`) and tasks (:data:`TASKS`) a grid is made of, where each cell's run lives
(:func:`cell_dir`), the recipe command that starts or continues it (:func:`cell_command`), and the
two runners: :func:`run_grid` (one cell after another, a lock per grid folder, ``cell.json`` and
``grid.json`` records) and :func:`run_sweep` (one Hydra multirun per method on a launcher).

Not a script: benchmarks/learning.py (the command line) and benchmarks/report.py import it by
name, with benchmarks/ on ``sys.path``."""
from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import importlib.util
import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TASKS = tuple(sorted(p.stem for p in (ROOT / "recipes" / "config" / "task").glob("*.yaml")))


@dataclasses.dataclass(frozen=True)
class Method:
    """One row of the grid: which recipe runs it, with which fixed overrides.

    budget: ``frames`` (``collector.total_frames`` of an RL recipe) or ``steps`` (``train.steps``
    of the demonstrations-only BC recipe). A killed cell continues with ``recipe --resume RUN_DIR``."""

    label: str
    recipe: str
    overrides: tuple[str, ...] = ()
    budget: str = "frames"


METHODS: dict[str, Method] = {  # in the row order of the paper's Table 3, then the others
    "drail": Method("DRAIL", "recipes/fmirl_ppo.py", ("method=drail",)),
    "gail": Method("GAIL", "recipes/fmirl_ppo.py", ("method=gail",)),
    "wail": Method("WAIL", "recipes/fmirl_ppo.py", ("method=wail",)),
    "vail": Method("VAIL", "recipes/fmirl_ppo.py", ("method=vail",)),
    "airl": Method("AIRL", "recipes/fmirl_ppo.py", ("method=airl",)),
    "dp": Method("DP", "recipes/bc.py", ("policy=dp",), budget="steps"),
    "fp": Method("FP", "recipes/bc.py", ("policy=fp",), budget="steps"),
    "fmirl": Method("FM-IRL", "recipes/fmirl_ppo.py", ("method=fmirl",)),
    "fmirl_sac": Method("FM-IRL-SAC", "recipes/fmirl_sac.py", ("method=fmirl",)),
    "fmirl_beta0": Method("FM-IRL β=0", "recipes/fmirl_ppo.py",
                          ("method=fmirl", "fm.coeff=0", "algorithm=fmirl_beta0")),  # no regularizer
    # the rest of the paper's β ablation (its Figure 8: β in {0, 0.5, 1, 2}; 2 is `fmirl`'s under the
    # fast and paper profiles, reference_code has 0.5)
    "fmirl_beta05": Method("FM-IRL β=0.5", "recipes/fmirl_ppo.py",
                           ("method=fmirl", "fm.coeff=0.5", "algorithm=fmirl_beta05")),
    "fmirl_beta1": Method("FM-IRL β=1", "recipes/fmirl_ppo.py",
                          ("method=fmirl", "fm.coeff=1", "algorithm=fmirl_beta1")),
    # constant reward = reward.offset, no discriminator: what "don't fall" alone teaches
    "survival": Method("Survival bonus (control)", "recipes/fmirl_ppo.py", ("method=survival",)),
    "fm_ppo": Method("FM-PPO", "recipes/fm_policy_rl.py", ("algo=fm_ppo", "reward=learned")),
    "fm_a2c": Method("FM-A2C", "recipes/fm_policy_rl.py", ("algo=fm_a2c", "reward=learned")),
    "fpo": Method("FPO", "recipes/fm_policy_rl.py", ("algo=fpo", "reward=learned")),
}


# ---------------------------------------------------------------------------------- cells
def parse_extras(extras: list[str], methods: list[str]) -> dict[str, list[str]]:
    """``key=value`` (all methods) or ``m1,m2:key=value`` (those methods) → method → overrides."""
    out: dict[str, list[str]] = {m: [] for m in methods}
    for item in extras:
        if "=" not in item:
            raise SystemExit(f"--extra {item!r}: expected key=value or method[,method]:key=value")
        key = item.split("=", 1)[0]
        if ":" in key:
            names, override = item.split(":", 1)
            targets = [n for n in names.split(",") if n]
            unknown = [n for n in targets if n not in METHODS]
            if unknown:
                raise SystemExit(f"--extra {item!r}: unknown method(s) {unknown}; known: {', '.join(METHODS)}")
            for n in targets:
                if n in out:
                    out[n].append(override)
        else:
            for m in methods:
                out[m].append(item)
    return out


def budget_name(method: Method, frames: int | None, bc_steps: int | None) -> str:
    """The cell folder's budget part: ``frames<N>``/``steps<N>`` or ``default`` (the recipe's)."""
    n = frames if method.budget == "frames" else bc_steps
    return f"{method.budget}{n}" if n is not None else "default"


def budget_overrides(method: Method, budget: str) -> list[str]:
    """The override a cell folder's budget part (:func:`budget_name`) stands for."""
    if budget == "default":
        return []
    n = budget.removeprefix(method.budget)
    if not n.isdigit():
        raise ValueError(f"budget {budget!r} is not {method.budget}<N> nor 'default' for {method.label}")
    return [f"collector.total_frames={n}" if method.budget == "frames" else f"train.steps={n}"]


def cell_dir(out: Path, task: str, method: str, seed: int, frames: int | None, bc_steps: int | None) -> Path:
    return out / task / method / budget_name(METHODS[method], frames, bc_steps) / f"seed{seed}"


def for_recipe(path: Path) -> str:
    """``path`` as the recipe subprocess (cwd = the repository root) must see it."""
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def git_state() -> dict:
    """The repository's short commit and whether tracked files differ from it."""
    def git(*a: str) -> str:
        return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    try:
        return {"commit": git("rev-parse", "--short", "HEAD"), "dirty": bool(git("status", "--porcelain", "-uno"))}
    except (OSError, subprocess.CalledProcessError):
        return {"commit": "unknown", "dirty": None}


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def cell_command(run_dir: Path, task: str, method: str, seed: int, frames: int | None, bc_steps: int | None,
                 extras: list[str]) -> tuple[list[str], str]:
    """(argv, mode) for one cell: mode is ``fresh``, ``resume`` or ``skip``. A folder that holds a
    run by the recipes' own test (``torchrl_fmirl.training.run_dir.holds_a_run``: a checkpoint, or
    only the backup ``checkpoint.prev.pt`` the newest was set aside for) is resumed: a fresh
    command there would be refused."""
    from torchrl_fmirl.training.run_dir import holds_a_run

    m = METHODS[method]
    if (run_dir / "metrics.json").exists():
        return [], "skip"
    script = str(ROOT / m.recipe)
    if holds_a_run(run_dir):
        return [sys.executable, script, "--resume", for_recipe(run_dir)], "resume"
    budget = budget_overrides(m, budget_name(m, frames, bc_steps))
    argv = [sys.executable, script, *m.overrides, f"task={task}", f"seed={seed}", *budget, *extras,
            f"hydra.run.dir={for_recipe(run_dir)}"]
    return argv, "fresh"


# ---------------------------------------------------------------------------------- the runners
class GridLock:
    """``OUT/.grid.lock`` holding the runner's pid: one runner per grid folder."""

    def __init__(self, out: Path):
        self.path = out / ".grid.lock"

    def __enter__(self):
        if self.path.exists():
            try:
                pid = int(self.path.read_text().strip() or 0)
                os.kill(pid, 0)
            except (ValueError, ProcessLookupError):
                pass  # stale lock of a dead runner
            except PermissionError:
                raise SystemExit(f"{self.path}: another grid runner (pid {pid}) uses this folder") from None
            else:
                if pid != os.getpid():
                    raise SystemExit(f"{self.path}: another grid runner (pid {pid}) uses this folder")
        self.path.write_text(str(os.getpid()))
        return self

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def call_logged(cmd: list[str], log_file: Path, label: str, env: dict) -> int:
    """Run ``cmd`` from the repository root, its output appended to ``log_file`` under a
    ``=== <date> <label><command>`` line; returns its exit status."""
    with log_file.open("a") as f:
        f.write(f"\n=== {now_iso()} {label}{shlex.join(cmd)}\n")
        f.flush()
        return subprocess.call(cmd, cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def grid_logger(log_path: Path) -> Callable[[str], None]:
    """``log(msg)``: ``msg`` with the time, printed and appended to ``log_path`` (``OUT/grid.log``)."""
    def log(msg: str) -> None:
        line = f"[{now_iso()}] {msg}"
        print(line, flush=True)
        with log_path.open("a") as f:
            f.write(line + "\n")
    return log


def record_invocation(out: Path, argv: list[str], state: dict) -> str:
    """Append this runner's command line (``argv``: its arguments) and code state to
    ``OUT/grid.json``, which ``aggregate`` reads to name the grid command behind each run; returns
    the invocation's date."""
    manifest = out / "grid.json"
    record = json.loads(manifest.read_text()) if manifest.exists() else {"invocations": []}
    date = now_iso()
    record["invocations"].append({"date": date, "argv": ["python", "benchmarks/learning.py", *argv],
                                  "root": str(ROOT), **state})
    manifest.write_text(json.dumps(record, indent=1))
    return date


def recipe_env() -> dict:
    """The environment of the recipe subprocesses: one thread unless ``OMP_NUM_THREADS`` says
    otherwise, wandb silent, output unbuffered (the logs show a run as it goes)."""
    return {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
            "WANDB_SILENT": "true", "PYTHONUNBUFFERED": "1"}


def cell_info(info: dict, task: str, method: str, seed: int, frames: int | None, bc_steps: int | None) -> dict:
    """``info`` (a cell's ``cell.json``) with the cell's coordinates and budget set."""
    m = METHODS[method]
    info.update({"task": task, "method": method, "seed": seed, "recipe": m.recipe, "budget_kind": m.budget,
                 "frames": frames, "train_steps": bc_steps if m.budget == "steps" else None})
    return info


def run_grid(args: argparse.Namespace, argv: list[str]) -> int:
    """Run the cells of ``args`` one after another (``argv``: the grid's own command line, recorded)."""
    extras = parse_extras(args.extra, args.methods)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    state = git_state()
    log = grid_logger(out / "grid.log")
    cells = [(t, m, s) for t in args.tasks for m in args.methods for s in args.seeds]
    failed = 0

    with GridLock(out):
        record_invocation(out, argv, state)
        log(f"grid: {len(cells)} cells ({len(args.tasks)} tasks x {len(args.methods)} methods x "
            f"{len(args.seeds)} seeds), frames={args.frames}, bc_steps={args.bc_steps}, out={out}, "
            f"code: {ROOT} at {state['commit']}{' with uncommitted changes' if state['dirty'] else ''}")
        env = recipe_env()
        for i, (task, method, seed) in enumerate(cells, 1):
            run_dir = cell_dir(out, task, method, seed, args.frames, args.bc_steps)
            cmd, mode = cell_command(run_dir, task, method, seed, args.frames, args.bc_steps, extras[method])
            tag = f"[{i}/{len(cells)}] {task} {method} seed{seed}"
            if mode == "skip":
                log(f"{tag}: done before, skipped ({run_dir})")
                continue
            run_dir.mkdir(parents=True, exist_ok=True)
            cell_file = run_dir / "cell.json"
            info = cell_info(json.loads(cell_file.read_text()) if cell_file.exists() else {"attempts": []},
                             task, method, seed, args.frames, args.bc_steps)
            log(f"{tag}: {mode} -> {run_dir}")
            t0, started = time.time(), now_iso()
            rc = call_logged(cmd, run_dir / "recipe.log", f"{mode}: ", env)
            minutes = (time.time() - t0) / 60
            ok = rc == 0 and (run_dir / "metrics.json").exists()
            attempt = {"date": now_iso(), "started": started, "mode": mode, "argv": cmd, "returncode": rc,
                       "minutes": round(minutes, 3),
                       **state}
            if not ok:
                failed += 1
                tail = (run_dir / "recipe.log").read_text().splitlines()[-20:]
                attempt["output_tail"] = tail
                log(f"{tag}: FAILED (exit {rc}, {minutes:.1f} min); see {run_dir / 'recipe.log'}")
            else:
                log(f"{tag}: finished in {minutes:.1f} min")
            info["attempts"].append(attempt)
            info["status"] = "done" if ok else "failed"
            cell_file.write_text(json.dumps(info, indent=1))
        log(f"grid finished: {failed} failed cell(s)")
    return 1 if failed else 0


# Hydra launchers a sweep can run its jobs on (hydra/launcher=<name>): joblib (local processes, the
# default), basic (one after another, in this process), ray (a Ray cluster: RAY_ADDRESS, or a local
# one), submitit_local / submitit_slurm (a SLURM cluster); each a hydra-*-launcher package
LAUNCHERS = {"joblib": "hydra-joblib-launcher", "basic": None, "ray": "hydra-ray-launcher",
             "submitit_local": "hydra-submitit-launcher", "submitit_slurm": "hydra-submitit-launcher"}


def sweep_command(args: argparse.Namespace, method: str, extras: list[str]) -> list[str]:
    """The Hydra multirun (``-m``) of one method's cells: every task x seed of ``args`` as a job
    whose run directory is the grid's cell folder (``OUT/<task>/<method>/<budget>/seed<N>``, as
    :func:`cell_dir`), with ``resume=auto`` so that rerunning the sweep after a kill skips the
    finished jobs and continues the others from their checkpoints."""
    m = METHODS[method]
    name = budget_name(m, args.frames, args.bc_steps)
    launcher = [f"hydra/launcher={args.launcher}"]
    if args.launcher == "joblib":
        launcher.append(f"hydra.launcher.n_jobs={args.jobs}")
    return [sys.executable, str(ROOT / m.recipe), "-m", *m.overrides, "task=" + ",".join(args.tasks),
            "seed=" + ",".join(str(s) for s in args.seeds), *budget_overrides(m, name), *extras, "resume=auto",
            *launcher, f"hydra.sweep.dir={for_recipe(Path(args.out).resolve())}",
            "hydra.sweep.subdir=${hydra.runtime.choices.task}/" + f"{method}/{name}/seed${{seed}}"]


def run_sweep(args: argparse.Namespace, argv: list[str]) -> int:
    """The grid as Hydra multiruns on a launcher (one per method; its jobs run side by side:
    ``--launcher joblib --jobs 2`` on two cores). The cells land where :func:`run_grid` puts them,
    each with its ``cell.json``, so ``aggregate`` pools them alike; finished cells are skipped."""
    package = LAUNCHERS[args.launcher]
    if package is not None:
        plugin = f"hydra_plugins.hydra_{args.launcher.split('_')[0]}_launcher"
        if importlib.util.find_spec(plugin) is None:
            raise SystemExit(f"--launcher {args.launcher} needs the {package} package: pip install {package}")
    extras = parse_extras(args.extra, args.methods)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    state = git_state()
    log = grid_logger(out / "grid.log")

    failed = 0
    with GridLock(out):
        started = record_invocation(out, argv, state)
        env = recipe_env()
        for method in args.methods:
            cmd = sweep_command(args, method, extras[method])
            dirty = " with uncommitted changes" if state["dirty"] else ""
            log(f"sweep {method}: {len(args.tasks)} task(s) x {len(args.seeds)} seed(s) on hydra/launcher="
                f"{args.launcher}, code: {ROOT} at {state['commit']}{dirty}")
            t0 = time.time()
            rc = call_logged(cmd, out / "sweep.log", "", env)
            minutes = (time.time() - t0) / 60
            for task in args.tasks:
                for seed in args.seeds:
                    run_dir = cell_dir(out, task, method, seed, args.frames, args.bc_steps)
                    cell_file = run_dir / "cell.json"
                    info = json.loads(cell_file.read_text()) if cell_file.exists() else {"attempts": []}
                    ok = (run_dir / "metrics.json").exists()
                    if info.get("status") == "done" and ok:
                        continue  # finished by an earlier invocation: skipped by this one
                    if not run_dir.is_dir():
                        run_dir.mkdir(parents=True)
                    cell_info(info, task, method, seed, args.frames, args.bc_steps)
                    info["attempts"].append({"date": now_iso(), "started": started, "mode": "sweep", "argv": cmd,
                                             "returncode": rc, "minutes": round(minutes, 3), **state})
                    info["status"] = "done" if ok else "failed"
                    cell_file.write_text(json.dumps(info, indent=1))
                    if not ok:
                        failed += 1
                        log(f"{task} {method} seed{seed}: FAILED (sweep exit {rc}); see {out / 'sweep.log'} and "
                            f"{run_dir}")
            log(f"sweep {method}: exit {rc} after {minutes:.1f} min")
        log(f"sweep finished: {failed} failed cell(s)")
    return 1 if failed else 0
