"""Learning benchmark: a grid of method × task × seed at a frame budget, run one cell
after another as recipe subprocesses, resumable, then aggregated into the Table 3 layout of the
paper, learning curves and a JSON record.

    # run (or continue) a grid; each cell is one recipe run in OUT/<task>/<method>/<budget>/seed<k>
    python benchmarks/learning.py run --tasks pointmaze hopper --methods fmirl gail drail fp \\
        --seeds 0 1 2 --frames 1000000 --out runs/grid
    nohup python benchmarks/learning.py run --tasks pointmaze --methods fmirl gail drail fp \\
        --seeds 0 --out runs/grid > /dev/null 2>&1 &          # in the background; log: runs/grid/grid.log

    # the same grid as Hydra multiruns (one per method) on a launcher, its jobs side by side:
    # joblib (local processes, --jobs per core; pip install "torchrl_fmirl[sweep]"), ray (RAY_ADDRESS or a
    # local Ray; pip install "torchrl_fmirl[ray-sweep]"), submitit_slurm;
    # the cells land in the same folders (aggregate pools them alike), and a rerun after a kill skips
    # the finished jobs and continues the others from their checkpoints (the recipes' resume=auto)
    python benchmarks/learning.py sweep --tasks pointmaze hopper --methods fmirl gail drail fp \
        --seeds 0 1 2 --frames 1000000 --launcher joblib --jobs 2 --out runs/grid

    # table into docs/results.md (between the learning-table markers), curves into
    # docs/img/learning_<task>.png, rows merged into docs/results.json
    python benchmarks/learning.py aggregate --out runs/grid

    # several grid folders at once (e.g. one per background runner, one per core), plus every RL
    # method's evaluation at equal frame counts and when each seed first scored >= 0.9 x the
    # demonstrations (per task: a return and a success rate need their own thresholds)
    python benchmarks/learning.py aggregate --out runs/grid runs/grid_sac --at-frames 100000 300000 \\
        --at-tasks hopper pointmaze --reach hopper=2814 pointmaze=0.9

    python benchmarks/learning.py list                        # methods and tasks known to the grid

    # CIs over seeds, normalized scores, IQMs, P(improvement), performance profiles: from
    # docs/results.json alone, into docs/results.md's report section (aggregate also runs it)
    python benchmarks/learning.py report                      # = python benchmarks/report.py

``run``:
- ``--frames N`` sets ``collector.total_frames=N`` of the RL recipes; without it each recipe's
  embedded default budget of the task is used (pointmaze: 204,800 frames). The BC baselines (FP,
  DP) never touch the env: their budget is ``train.steps`` (``--bc-steps N``, default the recipe's
  15,000 gradient steps), recorded as such in the cell and in results.json.
- ``--extra key=value`` is passed to every cell; ``--extra m1,m2:key=value`` only to the cells of
  methods m1, m2 (the recipes have different config keys: ``ppo.*`` does not exist in bc.py's).
- A cell whose ``metrics.json`` exists is skipped; one with a ``checkpoint.pt`` but no
  ``metrics.json`` is resumed (``--resume RUN_DIR`` of the recipe); other cells start fresh. A failed cell
  is recorded (``cell.json``: status, return code, output tail) and the grid goes on; rerunning
  the same command retries it. The exit status is 1 if any cell failed.
- Cells run strictly one at a time (a lock file ``OUT/.grid.lock`` refuses a second runner on the
  same OUT). Progress goes to ``OUT/grid.log``, each recipe's stdout/stderr to
  ``<cell>/recipe.log``; every invocation is appended to ``OUT/grid.json``.

``aggregate``: pools the finished runs under ``--out`` with the runs recorded in results.json by
earlier aggregates (run directories do not outlive a machine; each ``final`` row keeps every seed's
score, eval curve, command, commit and the grid commands that ran it, ``grid_commands``, which the
table's *Produced by* block lists), a fresh run replacing a recorded one of the same cell.
Runs are pooled only within one *settings* fingerprint (a hash of the run's composed config without
seed, logging, checkpointing, device and speed switches: ``run_settings``; a run whose recorded env,
``summary.env``, the current code builds differently for its knobs gets an entry of its own,
listed with what differs, recomputed at every aggregate: ``with_env_entries``); per task and method the
table shows the entry of the current default settings (the cell's config composed without
``--extra``; failing that, the entry with the fewest overrides of it, the evaluation's episode
counts and intervals not counted; then the newest: ``pick_for_table``), and every other entry (studies,
older profiles, other budgets, rows recorded before per-run records) is listed under it, labelled.
``--only-out`` ignores the record.
Each run also keeps ``untrained_score`` and ``demo_score`` with its ``demo_anchor`` (its
``metrics.json`` summary's; ``demo_score`` is the level of the episodes the run trained on,
recomputed from its ``hydra/config.yaml`` for runs that recorded the whole set's mean:
``run_demo_anchor``; BC runs have no untrained student: null; null too for runs recorded before the fields, for which
benchmarks/report.py falls back on the eval curve's frame-0 point and the demonstrations'
metadata), each row its ``protocol`` (``paper`` where the run's composed config, or for older
records its command, sets ``protocol=paper``; else ``ours``); ``current`` is picked per protocol.
After the rows are merged, ``aggregate`` reruns benchmarks/report.py on them (where rliable is
installed), so that the statistics section always describes the rows beside it.
Final score of a run = ``summary.final["eval/<metric>_mean"]`` of its metrics.json
(the last evaluation, ``eval.final_episodes`` episodes); a results.json row's ``frames`` is the
runs' ``summary.frames`` (BC: the grid's ``--frames``, null without it, next to ``train_steps``
and ``budget``); a table entry is mean ± std over seeds
(population std, ddof = 0; 0 for one seed) of those scores. Curves: mean ± std over seeds of
``eval/<metric>_mean`` at each evaluated frame count (BC: a horizontal line at its final score,
as the paper's Figure 3). ``--at-frames F ...`` (``--at-tasks T ...`` to restrict it) adds a table
(between ``<!-- equal-frames:start/end -->``) of each RL
method's evaluation at F frames (the evaluation within ±5 % of F; a run that has none there is left
out), with ``--reach [TASK=]X ...`` each seed's first evaluated frame count scoring >= X (per task,
e.g. ``--reach hopper=2814 pointmaze=0.9``; a bare X for the tasks without their own); its rows go to
results.json with ``"kind": "at_frames"``. ``--results-md``, ``--img-dir`` and ``--results-json`` redirect the
three outputs (the tests write into a temporary folder). Only the section between
``<!-- learning-table:start -->`` and ``<!-- learning-table:end -->`` of the markdown file is
rewritten (appended if missing).

Add a method by adding a :class:`Method` to :data:`METHODS`.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import functools
import hashlib
import importlib.util
import json
import os
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TASKS = tuple(sorted(p.stem for p in (ROOT / "recipes" / "config" / "task").glob("*.yaml")))
START, END = "<!-- learning-table:start -->", "<!-- learning-table:end -->"
AT_START, AT_END = "<!-- equal-frames:start -->", "<!-- equal-frames:end -->"
AT_TOLERANCE = 0.05  # a run's score "at F frames" is its evaluation within ±5 % of F (PPO batches overshoot)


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

# The paper's numbers (mean ± std over 4 seeds, or a bare mean), transcribed from
# the paper's Table 3 for the IL methods, Table 5 (Maze2d,
# learned reward) for the online-updated FM policies. Missing entries print as "—".
PAPER_TASK_LABELS = {"antgoal": "Ant-goal", "pointmaze": "Maze2d", "hand_rotate": "Hand-rotate",
                     "fetch_pick": "Fetch-pick", "hopper": "Hopper", "walker2d": "Walker2d"}
_T3_COLUMNS = ("antgoal", "pointmaze", "hand_rotate", "fetch_pick", "hopper", "walker2d")
_T3 = {  # one row per method, as the paper prints it (the long rows waive E501)
    "drail": "0.7142 ± 0.0160 | 0.7780 ± 0.0373 | 0.7775 ± 0.2847 | 0.7052 ± 0.3538 | 3182.60 ± 85.25 | 3122.69 ± 764.43",  # noqa: E501
    "gail": "0.6465 ± 0.0542 | 0.6902 ± 0.0826 | 0.9317 ± 0.0541 | 0.2798 ± 0.3316 | 2921.73 ± 243.64 | 1698.25 ± 411.42",  # noqa: E501
    "wail": "0.6127 ± 0.0153 | 0.2978 ± 0.0785 | 0.2370 ± 0.3830 | 0.0000 | 2609.28 ± 814.05 | 1729.20 ± 984.86",
    "vail": "0.7662 ± 0.0365 | 0.6360 ± 0.0382 | 0.5694 ± 0.2960 | 0.8539 ± 0.0551 | 2878.04 ± 286.72 | 1156.52 ± 221.67",  # noqa: E501
    "airl": "0.5467 ± 0.0246 | 0.8239 ± 0.0241 | 0.4595 ± 0.1993 | 0.0000 | 7.86 ± 2.91 | −5.27 ± 1.18",
    "dp": "0.8212 ± 0.0135 | 0.5618 ± 0.0268 | 0.9068 ± 0.0136 | 0.8298 ± 0.0127 | 1433.21 ± 131.03 | 2204.41 ± 226.28",
    "fp": "0.8334 ± 0.0222 | 0.5420 ± 0.0207 | 0.9032 ± 0.0188 | 0.5460 ± 0.0367 | 1950.41 ± 170.32 | 2384.81 ± 187.98",
    "fmirl": "0.8225 ± 0.0284 | 0.8731 ± 0.0331 | 0.9794 ± 0.0150 | 0.9984 ± 0.0023 | 3358.95 ± 72.31 | 4164.24 ± 62.19",  # noqa: E501
}
PAPER: dict[tuple[str, str], str] = {
    (method, task): cell.strip() for method, row in _T3.items() for task, cell in zip(_T3_COLUMNS, row.split("|"))
}
PAPER.update({("fm_a2c", "pointmaze"): "0.095 (Table 5)", ("fm_ppo", "pointmaze"): "0.125 (Table 5)",
              ("fpo", "pointmaze"): "0.053 (Table 5)"})


# ---------------------------------------------------------------------------------- the grid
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


def cell_command(run_dir: Path, task: str, method: str, seed: int, frames: int | None, bc_steps: int | None,
                 extras: list[str]) -> tuple[list[str], str]:
    """(argv, mode) for one cell: mode is ``fresh``, ``resume`` or ``skip``."""
    m = METHODS[method]
    if (run_dir / "metrics.json").exists():
        return [], "skip"
    script = str(ROOT / m.recipe)
    if (run_dir / "checkpoint.pt").exists():
        return [sys.executable, script, "--resume", for_recipe(run_dir)], "resume"
    budget = []
    if m.budget == "frames" and frames is not None:
        budget = [f"collector.total_frames={frames}"]
    elif m.budget == "steps" and bc_steps is not None:
        budget = [f"train.steps={bc_steps}"]
    argv = [sys.executable, script, *m.overrides, f"task={task}", f"seed={seed}", *budget, *extras,
            f"hydra.run.dir={for_recipe(run_dir)}"]
    return argv, "fresh"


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


def run_grid(args: argparse.Namespace, argv: list[str]) -> int:
    """Run the cells of ``args`` one after another (``argv``: the grid's own command line, recorded)."""
    extras = parse_extras(args.extra, args.methods)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    state = git_state()
    log_path = out / "grid.log"
    cells = [(t, m, s) for t in args.tasks for m in args.methods for s in args.seeds]
    failed = 0

    def log(msg: str) -> None:
        line = f"[{now_iso()}] {msg}"
        print(line, flush=True)
        with log_path.open("a") as f:
            f.write(line + "\n")

    with GridLock(out):
        manifest = out / "grid.json"
        record = json.loads(manifest.read_text()) if manifest.exists() else {"invocations": []}
        record["invocations"].append({"date": now_iso(), "argv": ["python", "benchmarks/learning.py", *argv],
                                       "root": str(ROOT), **state})
        manifest.write_text(json.dumps(record, indent=1))
        log(f"grid: {len(cells)} cells ({len(args.tasks)} tasks x {len(args.methods)} methods x "
            f"{len(args.seeds)} seeds), frames={args.frames}, bc_steps={args.bc_steps}, out={out}, "
            f"code: {ROOT} at {state['commit']}{' with uncommitted changes' if state['dirty'] else ''}")
        env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
               "WANDB_SILENT": "true", "PYTHONUNBUFFERED": "1"}
        for i, (task, method, seed) in enumerate(cells, 1):
            m = METHODS[method]
            run_dir = cell_dir(out, task, method, seed, args.frames, args.bc_steps)
            cmd, mode = cell_command(run_dir, task, method, seed, args.frames, args.bc_steps, extras[method])
            tag = f"[{i}/{len(cells)}] {task} {method} seed{seed}"
            if mode == "skip":
                log(f"{tag}: done before, skipped ({run_dir})")
                continue
            run_dir.mkdir(parents=True, exist_ok=True)
            cell_file = run_dir / "cell.json"
            info = json.loads(cell_file.read_text()) if cell_file.exists() else {"attempts": []}
            info.update({"task": task, "method": method, "seed": seed, "recipe": m.recipe, "budget_kind": m.budget,
                         "frames": args.frames, "train_steps": args.bc_steps if m.budget == "steps" else None})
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


# ---------------------------------------------------------------------------------- sweep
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
    budget = []
    if m.budget == "frames" and args.frames is not None:
        budget = [f"collector.total_frames={args.frames}"]
    elif m.budget == "steps" and args.bc_steps is not None:
        budget = [f"train.steps={args.bc_steps}"]
    launcher = [f"hydra/launcher={args.launcher}"]
    if args.launcher == "joblib":
        launcher.append(f"hydra.launcher.n_jobs={args.jobs}")
    name = budget_name(m, args.frames, args.bc_steps)
    return [sys.executable, str(ROOT / m.recipe), "-m", *m.overrides, "task=" + ",".join(args.tasks),
            "seed=" + ",".join(str(s) for s in args.seeds), *budget, *extras, "resume=auto", *launcher,
            f"hydra.sweep.dir={for_recipe(Path(args.out).resolve())}",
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
    log_path = out / "grid.log"

    def log(msg: str) -> None:
        line = f"[{now_iso()}] {msg}"
        print(line, flush=True)
        with log_path.open("a") as f:
            f.write(line + "\n")

    failed = 0
    with GridLock(out):
        manifest = out / "grid.json"
        record = json.loads(manifest.read_text()) if manifest.exists() else {"invocations": []}
        started = now_iso()
        record["invocations"].append({"date": started, "argv": ["python", "benchmarks/learning.py", *argv],
                                       "root": str(ROOT), **state})
        manifest.write_text(json.dumps(record, indent=1))
        env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
               "WANDB_SILENT": "true", "PYTHONUNBUFFERED": "1"}
        for method in args.methods:
            m = METHODS[method]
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
                    info.update({"task": task, "method": method, "seed": seed, "recipe": m.recipe,
                                 "budget_kind": m.budget, "frames": args.frames,
                                 "train_steps": args.bc_steps if m.budget == "steps" else None})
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


# ---------------------------------------------------------------------------------- aggregate
# config paths that do not change what a run learns: where it runs, how fast, what it logs; and
# task.demo_episodes, task.demo_subsample, task.fast and task.paper_protocol, defaults of demos.num_episodes,
# demos.subsample, the fast profile's reward offset and clip and protocol=paper's demos, whose own keys
# hold the values used
NOT_SETTINGS = ("seed", "resume", "device", "compile", "threads", "logger", "checkpoint", "hydra", "speed", "export",
                "collector.backend", "collector.num_workers", "task.demo_episodes", "task.demo_subsample",
                "task.fast", "task.paper_protocol")

# keys added after runs were recorded, with the value that does what a config without them did:
# left out of the fingerprint at that value, so runs from before and after the key pool
NEUTRAL_ADDITIONS = {"demos.subsample": None, "demos.subsample_seed": 0, "demos.fraction": None,
                     "demos.fraction_seed": 0, "protocol": "ours", "network.time_embedding": "sinusoidal"}
# keys that act only where another is set (the subset's seed without a subset): left out while it is null
ACTS_ONLY_WITH = {"demos.subsample_seed": "demos.subsample", "demos.fraction_seed": "demos.fraction"}


# discriminator keys of the flat section older runs recorded, under their per-kind names
LEGACY_DISCRIMINATOR_KEYS = {"mlp_hidden_sizes": "hidden_sizes", "airl_state_only": "state_only",
                             "airl_shaping_hidden_sizes": "shaping_hidden_sizes", "vail_latent_dim": "latent_dim",
                             "vail_information_constraint": "information_constraint", "vail_beta_lr": "beta_lr",
                             "vail_beta_init": "beta_init"}


def canonical_settings(cfg: dict) -> dict:
    """``cfg`` as the settings that act on the run, the same for a config written before and after
    the per-kind ``discriminator`` sections: that section holds its kind's keys only (the flat
    section's keys of other kinds, which that kind never read, are left out; missing ones take
    the kind's defaults), and the SAC recipe's config has no ``ppo`` section (it was unused)."""
    from torchrl_fmirl.training import DISCRIMINATOR_CONFIGS
    from torchrl_fmirl.training.components import discriminator_section

    cfg = dict(cfg)
    section = cfg.get("discriminator")
    if isinstance(section, dict) and section.get("kind", "fm") in DISCRIMINATOR_CONFIGS:
        own = {f.name for f in dataclasses.fields(DISCRIMINATOR_CONFIGS[section.get("kind", "fm")])}
        renamed = {LEGACY_DISCRIMINATOR_KEYS.get(k, k): v for k, v in section.items()}
        cfg["discriminator"] = discriminator_section({"discriminator": {k: v for k, v in renamed.items() if k in own}})
    if "sac" in cfg:
        cfg.pop("ppo", None)
    return cfg


def settings_fingerprint(raw: dict) -> str:
    """The fingerprint of a composed, unresolved recipe config (as Hydra writes it to
    ``hydra/config.yaml``): interpolations resolved where they can be, :func:`canonical_settings`,
    :data:`NOT_SETTINGS` left out, hashed."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    raw = dict(raw)
    raw.pop("hydra", None)
    try:  # e.g. demos.num_episodes: ${oc.select:task.demo_episodes,null} -> its value
        cfg = OmegaConf.to_container(OmegaConf.create(raw), resolve=True)
    except OmegaConfBaseException:  # a recipe's own resolver (fm_policy_rl's `lower`): as written
        cfg = raw
    cfg = canonical_settings(cfg)

    def lookup(dotted: str):
        node = cfg
        for part in dotted.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        return node

    demos = cfg.get("demos")
    if isinstance(demos, dict) and demos.get("fraction_seed") is not None and demos["fraction_seed"] == cfg.get("seed"):
        demos["fraction_seed"] = "run seed"  # protocol=paper draws each seed's share with its own seed: one setting
    inert = [k for k, needs in ACTS_ONLY_WITH.items() if lookup(needs) is None]
    for dotted in (*NOT_SETTINGS, *NEUTRAL_ADDITIONS, *inert):
        parent, _, leaf = dotted.rpartition(".")
        node = lookup(parent) if parent else cfg
        if isinstance(node, dict) and leaf in node:
            if dotted in NOT_SETTINGS or dotted in inert or node[leaf] == NEUTRAL_ADDITIONS[dotted]:
                node.pop(leaf)
    return hashlib.sha1(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:8]


def run_settings(run_dir: Path) -> str | None:
    """A short fingerprint of the run's composed config (``hydra/config.yaml``,
    :func:`settings_fingerprint`): two runs with the same fingerprint differ only in seed and
    plumbing, so their scores may be pooled. ``None`` when the run directory has no config."""
    import yaml

    path = run_dir / "hydra" / "config.yaml"
    if not path.is_file():
        return None
    return settings_fingerprint(yaml.safe_load(path.read_text()) or {})


def current_env(task: str, knobs: dict) -> dict | None:
    """The env record (``summary.env``: gym id, knobs, builder settings) that a run of ``task``
    with ``knobs`` would write with the code as it is now; ``None`` for a task it no longer builds."""
    from omegaconf import OmegaConf

    from torchrl_fmirl.training.task import run_env_settings

    try:
        return run_env_settings(OmegaConf.create({"task": {"name": task}, "env": {"knobs": knobs}}))
    except Exception:  # noqa: BLE001  (a task, gym id or knob this code no longer builds)
        return None


def with_env_entries(runs: list[dict]) -> list[dict]:
    """``runs`` with the settings of each run built with another env than the code builds now for
    its knobs (``env_record_changes`` of its recorded ``env``) suffixed ``+env<digest of that env>`` and
    its ``env_changes`` set, so that :func:`group_runs` keeps such runs apart: the config holds only
    the knobs given, so a changed builder default leaves the fingerprint as it was. Runs without
    a record are taken to be of the current env. Recomputed at every aggregate from the runs'
    records (stored in results.json too), so a later change of a default separates runs that
    were pooled before it."""
    from torchrl_fmirl.training.task import env_record_changes

    knobs: dict[tuple, dict] = {}
    for r in runs:  # an entry's runs share their knobs: the config (and so the fingerprint) holds them
        if r.get("env"):
            knobs.setdefault((r["task"], r["settings"]), r["env"].get("knobs") or {})
    now = {key: current_env(key[0], k) for key, k in knobs.items()}
    out = []
    for r in runs:
        changes = env_record_changes(r.get("env"), now.get((r["task"], r["settings"])))
        if changes:
            digest = hashlib.sha1(json.dumps(r["env"], sort_keys=True).encode()).hexdigest()[:6]
            r = {**r, "settings": f"{r['settings']}+env{digest}", "env_changes": changes}
        out.append(r)
    return out


def changes_text(changes: dict[str, list]) -> str:
    return ", ".join(f"{k}={then!r} (now {now!r})" for k, (then, now) in changes.items())


def budget_overrides(method: Method, budget: str) -> list[str]:
    """The override a cell folder's budget part (:func:`budget_name`) stands for."""
    if budget == "default":
        return []
    n = budget.removeprefix(method.budget)
    if not n.isdigit():
        raise ValueError(f"budget {budget!r} is not {method.budget}<N> nor 'default' for {method.label}")
    return [f"collector.total_frames={n}" if method.budget == "frames" else f"train.steps={n}"]


@functools.cache
def _default_config(task: str, method: str, budget: str, extras: tuple[str, ...] = ()) -> str:
    """The config a grid cell of (task, method, budget) composes with ``--extra extras`` (none: the
    cell's default), as JSON (unresolved, like ``hydra/config.yaml``), and its config-group
    choices under ``"__choices__"``; cached: composing takes a fraction of a second."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import torchrl_fmirl.training  # noqa: F401  (registers the discriminator config groups the recipes use)

    m = METHODS[method]
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose(Path(m.recipe).stem, overrides=[*m.overrides, f"task={task}", *budget_overrides(m, budget),
                                                      *extras], return_hydra_config=True)
    choices = OmegaConf.to_container(cfg.hydra.runtime.choices, resolve=False)
    raw = OmegaConf.to_container(cfg, resolve=False)
    raw.pop("hydra", None)
    return json.dumps({**raw, "__choices__": choices})


_DEFAULT_FAILURES: set[tuple[str, str, str, tuple[str, ...]]] = set()


def default_config(task: str, method: str, budget: str, extras: tuple[str, ...] = ()) -> dict | None:
    """:func:`_default_config` as a dict; ``None`` (with a warning, once) when the current recipes
    cannot compose it, e.g. a task or budget recorded by an older grid."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        return json.loads(_default_config(task, method, budget, tuple(extras)))
    except (HydraException, OmegaConfBaseException, ValueError) as err:
        if (task, method, budget, tuple(extras)) not in _DEFAULT_FAILURES:
            _DEFAULT_FAILURES.add((task, method, budget, tuple(extras)))
            print(f"warning: no default config for {task}/{method}/{budget}"
                  + (f" with {' '.join(extras)}" if extras else "") + f": {type(err).__name__}: {err}",
                  file=sys.stderr)
        return None


def default_fingerprint(task: str, method: str, budget: str, extras: tuple[str, ...] = ()) -> str | None:
    """:func:`settings_fingerprint` of :func:`default_config` (``None`` where that is): with
    ``extras``, the fingerprint the runs of that cell with ``--extra extras`` record."""
    cfg = default_config(task, method, budget, extras)
    if cfg is None:
        return None
    cfg.pop("__choices__")
    return settings_fingerprint(cfg)


# overrides that change how a run is measured, not what it learns: a run that only sets these is
# still a run of the default settings for the table (its fingerprint differs, so it is not pooled)
MEASUREMENT_KEYS = ("eval.interval_frames", "eval.interval_steps", "eval.episodes", "eval.final_episodes",
                    "eval.num_envs")


def settings_overrides(task: str, method: str, budget: str, command: str | None) -> list[str] | None:
    """The overrides of a run's ``command`` that set something other than the current default
    of its grid cell (:func:`default_config`), parsed with Hydra's override grammar: the grid's
    own ``task``/``seed``/budget/``hydra`` overrides, the method's fixed ones,
    :data:`NOT_SETTINGS`, :data:`MEASUREMENT_KEYS` and overrides that restate a default (a value,
    or a config group's default option) are left out; a deletion or an override that does not
    parse counts. ``None`` when this cannot be told (no command, or no default config)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    cfg = default_config(task, method, budget)
    if not command or cfg is None:
        return None
    choices = cfg.pop("__choices__")
    m = METHODS[method]
    own = {o.split("=", 1)[0] for o in (*m.overrides, *budget_overrides(m, budget))} | {"task", "seed"}
    resolved = OmegaConf.create(cfg)
    try:
        tokens = shlex.split(command)
    except ValueError:  # recorded unquoted: an apostrophe in a value
        tokens = command.split()
    script = next((i for i, t in enumerate(tokens) if t.endswith(".py")), 0)
    parser = OverridesParser.create()
    def ignored(key: str) -> bool:
        return (key in own or key == "hydra" or key.startswith(("hydra.", "hydra/")) or key in MEASUREMENT_KEYS
                or any(key == k or key.startswith(k + ".") for k in NOT_SETTINGS))

    extra = []
    for token in tokens[script + 1:]:
        if token.startswith("-") or ignored(token.split("=", 1)[0].lstrip("+~").split("@", 1)[0]):
            continue
        try:
            override = parser.parse_overrides([token])[0]
        except HydraException:
            extra.append(token)
            continue
        key = override.key_or_group
        if override.is_delete():
            extra.append(token)
            continue
        value = override.value()
        group = f"{key}@{override.package}" if override.package else key
        if group in choices:
            same = choices[group] == value
        else:
            try:
                current = OmegaConf.select(resolved, key, default=KeyError)
                if OmegaConf.is_config(current):
                    current = OmegaConf.to_container(current, resolve=True)
                same = current is not KeyError and current == value
            except OmegaConfBaseException:
                same = False
        if not same:
            extra.append(token)
    return extra


def attempt_start(attempt: dict) -> _dt.datetime | None:
    """When a cell's attempt started: its ``started`` field, or, for records written before the
    runner kept it, its ``date`` (the end) less its ``minutes``, 1 s of rounding allowed for."""
    if attempt.get("started"):
        return _dt.datetime.fromisoformat(attempt["started"])
    if not attempt.get("date"):
        return None
    end = _dt.datetime.fromisoformat(attempt["date"])
    return end - _dt.timedelta(minutes=attempt.get("minutes") or 0) + _dt.timedelta(seconds=1)


def invocation_covers(argv: list[str], task: str | None, method: str | None, seed: int | None) -> bool:
    """Whether a grid invocation's ``--tasks``/``--methods``/``--seeds`` include this cell (a flag
    left out, or a coordinate not known, does not exclude it)."""
    given: dict[str, list[str]] = {}
    flag = None
    for token in argv:
        if token.startswith("--"):
            flag = token
            given.setdefault(flag, [])
        elif flag is not None:
            given[flag].append(token)
    return all(value is None or flag not in given or str(value) in given[flag]
               for flag, value in (("--tasks", task), ("--methods", method), ("--seeds", seed)))


def grid_commands(cell: dict, invocations: list[dict]) -> list[str]:
    """The grid invocations (``grid.json``) that ran ``cell``'s attempts: for each attempt, the
    latest invocation naming the cell that started at or before the attempt did; distinct, in
    order. (An attempt's ``date`` is when it ended, which is when the next invocation of a
    sequential queue starts.)"""
    ordered = sorted(((_dt.datetime.fromisoformat(inv["date"]), inv) for inv in invocations
                      if inv.get("date") and invocation_covers(inv["argv"], cell.get("task"), cell.get("method"),
                                                               cell.get("seed"))),
                     key=lambda pair: pair[0])
    found = []
    for attempt in cell.get("attempts") or []:
        start = attempt_start(attempt)
        before = [inv for date, inv in ordered if start is not None and date <= start]
        if before:
            found.append(shlex.join(before[-1]["argv"]))
    return list(dict.fromkeys(found))


def load_runs(out: Path) -> list[dict]:
    """Every finished cell under ``out``: its coordinates, settings, final score and eval curve,
    and the grid commands that ran it."""
    grid_json = out / "grid.json"
    invocations = json.loads(grid_json.read_text())["invocations"] if grid_json.exists() else []
    runs = []
    for metrics_path in sorted(out.glob("*/*/*/seed*/metrics.json")):
        run_dir = metrics_path.parent
        task, method, budget = run_dir.parts[-4:-1]
        if method not in METHODS:
            continue
        metrics = json.loads(metrics_path.read_text())
        summary = metrics["summary"]
        metric = summary["metric"]
        key = f"eval/{metric}_mean"
        if key not in summary.get("final", {}):
            continue
        m = METHODS[method]
        cell = json.loads((run_dir / "cell.json").read_text()) if (run_dir / "cell.json").exists() else {}
        if m.budget == "steps":
            frames = cell.get("frames")  # the grid's frame budget it was compared at (BC uses none)
            curve = []
        else:
            frames = summary.get("frames")
            curve = [(r["frames"], r[key]) for r in metrics["history"] if key in r]
        runs.append({
            "task": task, "method": method, "budget": budget, "settings": run_settings(run_dir),
            "env": summary.get("env"), "protocol": run_protocol(run_dir, summary.get("command")),
            # the normalization anchors of benchmarks/report.py (BC runs have no untrained student: None)
            "untrained_score": summary.get("untrained_score"),
            **dict(zip(("demo_score", "demo_anchor"), run_demo_anchor(run_dir, summary))),
            "seed": summary.get("seed"), "metric": metric,
            "score": float(summary["final"][key]), "frames": frames, "train_steps": summary.get("steps"),
            "command": summary.get("command"), "curve": curve, "run_dir": str(run_dir),
            "run_commit": run_commit(cell), "run_date": ((cell.get("attempts") or [{}])[-1].get("date") or "")[:10],
            "grid_commands": grid_commands(cell, invocations),
        })
    return runs


RUN_FIELDS = ("seed", "score", "frames", "train_steps", "command", "curve", "run_commit", "run_date", "env",
              "grid_commands", "untrained_score", "demo_score", "demo_anchor")


def command_protocol(commands) -> str:
    """``paper`` when a recipe command (a string, or a list of them) sets ``protocol=paper``, else
    ``ours`` (the default, and what every run recorded before the ``protocol`` group was)."""
    for command in [commands] if isinstance(commands, str) else commands or []:
        try:
            tokens = shlex.split(command or "")
        except ValueError:
            tokens = (command or "").split()
        if any(t.lstrip("+") == "protocol=paper" for t in tokens):
            return "paper"
    return "ours"


def run_demo_anchor(run_dir: Path, summary: dict) -> tuple[float | None, str | None]:
    """The run's ``(demo_score, demo_anchor)``: as recorded when its summary says the score covers
    the episodes it trained on (``demo_anchor``, ``torchrl_fmirl.training.task.DEMO_ANCHOR``);
    for a run recorded before that, recomputed from its composed config (``hydra/config.yaml``:
    ``demos``, with the summary's ``metric``; :func:`torchrl_fmirl.data.demonstration_score`), so
    that a run on one episode is normalized by that episode; otherwise (no config, a ``demos``
    section that does not resolve, a set without the metric) the recorded whole-set mean and
    ``None`` (benchmarks/report.py does not mix the two within a task). A run directory is data:
    only the interpolations the recipes' ``demos`` sections use are resolved (``${seed}``,
    ``${task.*}``, ``${oc.select:task.*,...}``), never ``oc.env`` or another resolver."""
    import re

    import yaml
    from omegaconf import OmegaConf

    from torchrl_fmirl.data import demonstration_score, subset_options
    from torchrl_fmirl.training.task import DEMO_ANCHOR

    recorded = summary.get("demo_score"), None
    if summary.get("demo_anchor") == DEMO_ANCHOR:
        return summary.get("demo_score"), DEMO_ANCHOR
    path = run_dir / "hydra" / "config.yaml"
    raw = (yaml.safe_load(path.read_text()) or {}) if path.is_file() else {}
    metric = summary.get("metric")
    if not (isinstance(raw, dict) and isinstance(raw.get("demos"), dict) and isinstance(raw.get("task"), dict)
            and metric in ("return", "success")):
        return recorded
    heads = re.findall(r"\$\{([^}:,$]*)", json.dumps(raw["demos"]))
    if not all(h == "seed" or h == "oc.select" or h.startswith("task.") for h in heads):
        return recorded
    try:
        demos = OmegaConf.to_container(OmegaConf.create(raw).demos, resolve=True)
        return demonstration_score(demos["name"], metric, **subset_options(demos)), DEMO_ANCHOR
    except Exception:  # noqa: BLE001  (a config or a set this code cannot read: the recorded value stays)
        return recorded


def run_protocol(run_dir: Path, command: str | None) -> str:
    """The run's data regime: its composed config's ``protocol`` (``hydra/config.yaml``), or, for a
    run without one, :func:`command_protocol` of its command."""
    import yaml

    path = run_dir / "hydra" / "config.yaml"
    cfg = (yaml.safe_load(path.read_text()) or {}) if path.is_file() else {}
    if isinstance(cfg, dict) and cfg.get("protocol") in ("ours", "paper"):
        return cfg["protocol"]
    return command_protocol(command)


def stored_runs(rows: list[dict]) -> list[dict]:
    """The runs recorded in results.json rows (``final`` rows carry each seed's score and eval
    curve), so that a later aggregate pools them with new runs although their run directories
    are gone. Rows written before runs were recorded carry none."""
    runs = []
    for row in rows:
        if row.get("kind", "final") != "final" or "runs" not in row:
            continue
        for r in row["runs"]:
            runs.append({"task": row["task"], "method": row["method"], "budget": row["budget_name"],
                         "settings": base_settings(row.get("settings")), "metric": row["metric"], "run_dir": None,
                         "protocol": row.get("protocol") or command_protocol(r.get("command")),
                         **{k: r.get(k) for k in RUN_FIELDS},
                         "curve": [tuple(p) for p in r.get("curve") or []]})
            if r.get("grid_commands"):  # records before `invocation_covers` may name the next cell's command
                runs[-1]["grid_commands"] = [c for c in r["grid_commands"] if invocation_covers(
                    shlex.split(c), row["task"], row["method"], r.get("seed"))]
    return runs


def base_settings(settings: str | None) -> str | None:
    """A recorded entry's settings fingerprint without the env suffix of :func:`with_env_entries`
    (which every aggregate recomputes)."""
    return settings.split("+env")[0] if settings else settings


def _cell_key(r: dict) -> tuple:
    return r["task"], r["method"], r["budget"], r["settings"], r["seed"]


def pool_runs(stored: list[dict], fresh: list[dict], key=_cell_key) -> list[dict]:
    """``stored`` runs plus ``fresh`` ones; a fresh run replaces a stored run of the same cell
    (``key``: task, method, budget, settings and seed), aggregated again or re-run."""
    fresh_keys = {key(r) for r in fresh}
    return [r for r in stored if key(r) not in fresh_keys] + fresh


def run_commit(cell: dict) -> str | None:
    """The commit the run's last attempt ran at (``+dirty``: with uncommitted changes)."""
    last = (cell.get("attempts") or [{}])[-1]
    return last.get("commit") and last["commit"] + ("+dirty" if last.get("dirty") else "")


def mean_std(values: list[float]) -> tuple[float, float]:
    return statistics.fmean(values), statistics.pstdev(values) if len(values) > 1 else 0.0


def group_runs(runs: list[dict]) -> dict[tuple[str, str, str, str | None], list[dict]]:
    """Runs by (task, method, budget, settings): the seeds of one entry."""
    groups: dict[tuple[str, str, str, str | None], list[dict]] = {}
    for r in runs:
        groups.setdefault((r["task"], r["method"], r["budget"], r["settings"]), []).append(r)
    for runs_ in groups.values():
        runs_.sort(key=lambda r: r["seed"])
    return groups


def fmt(value: float, metric: str) -> str:
    return f"{value:.3f}" if metric == "success" else f"{value:.1f}"


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def make_rows(groups, commit: str, date: str) -> list[dict]:
    """One ``final`` row per entry (task, method, budget, settings), with each seed's run (score,
    curve, command, commit) so a later aggregate can pool new seeds with it; ``current``: the
    entry shown in the table for its (task, method), see :func:`pick_for_table`, picked within each
    ``protocol`` (a ``protocol=paper`` entry is the current one of its regime, never a study of the
    default one: benchmarks/report.py reports each protocol's current entries apart)."""
    protocols = {runs[0].get("protocol") or "ours" for runs in groups.values()}
    picked = {id(runs) for protocol in protocols for _, runs in pick_for_table(
        {k: v for k, v in groups.items() if (v[0].get("protocol") or "ours") == protocol}).values()}
    rows = []
    for (task, method, budget, settings), runs in sorted(groups.items(), key=lambda kv: tuple(map(str, kv[0]))):
        mean, std = mean_std([r["score"] for r in runs])
        m = METHODS[method]
        frames = runs[0]["frames"]
        row = {"task": task, "method": method, "seeds": [r["seed"] for r in runs], "frames": frames,
               "budget_name": budget, "settings": settings, "current": id(runs) in picked,
               "protocol": runs[0].get("protocol") or "ours",  # one per entry: the fingerprint holds it
               "metric": runs[0]["metric"], "mean": mean, "std": std, "commit": commit,
               "command": [r["command"] for r in runs], "date": date,
               "run_commits": sorted({r["run_commit"] for r in runs if r["run_commit"]}),
               "runs": [{k: r.get(k) for k in RUN_FIELDS} for r in runs]}
        if m.budget == "steps":
            row["train_steps"] = runs[0]["train_steps"]
            row["budget"] = f"train.steps={runs[0]['train_steps']} (demonstrations only, no env frames)"
        rows.append(row)
    return rows


def pick_for_table(groups) -> dict[tuple[str, str], tuple[str, list[dict]]]:
    """Per (task, method), the entry shown in the table: first one whose settings are the
    current defaults of its grid cell (its fingerprint equals :func:`default_config`'s), then the
    one with the fewest overrides of those defaults (:func:`settings_overrides`; measurement-only
    overrides such as ``eval.final_episodes`` do not count), then the newest (latest run date),
    the largest budget (frames, then BC steps), the most seeds, and last the settings
    fingerprint, so that the pick never depends on the order of ``groups``. Other entries stay in
    results.json and in the list under the table, labelled."""
    def rank(key: tuple, runs: list[dict]) -> tuple:
        task, method, budget, settings = key
        is_default = settings is not None and settings == default_fingerprint(task, method, budget)
        extra = settings_overrides(task, method, budget, runs[0].get("command"))
        return (is_default, not runs[0].get("env_changes"), -(len(extra) if extra is not None else 1_000),
                max(r["run_date"] or "" for r in runs),
                runs[0]["frames"] or 0, runs[0]["train_steps"] or 0, len(runs), str(settings))

    best: dict[tuple[str, str], tuple[str, list[dict]]] = {}
    ranks: dict[tuple[str, str], tuple] = {}
    for key, runs in groups.items():
        task, method, budget, _ = key
        r = rank(key, runs)
        if (task, method) not in best or r > ranks[(task, method)]:
            best[(task, method)], ranks[(task, method)] = (budget, runs), r
    return best


def entry_text(runs: list[dict]) -> str:
    mean, std = mean_std([r["score"] for r in runs])
    return f"{fmt(mean, runs[0]['metric'])} ± {fmt(std, runs[0]['metric'])} (n={len(runs)})"


def budget_text(runs: list[dict]) -> str:
    r = runs[0]
    if METHODS[r["method"]].budget == "steps":
        return f"{r['train_steps']:,} BC gradient steps on the demonstrations"
    return f"{r['frames']:,} frames"


def provenance(runs: list[dict]) -> str:
    commits = sorted({x["run_commit"] for x in runs if x["run_commit"]})
    dates = sorted({x["run_date"] for x in runs if x["run_date"]})
    settings, changes = runs[0]["settings"], runs[0].get("env_changes")
    return (f"runs at {', '.join(f'`{c}`' for c in commits) or 'unknown commit'}, "
            f"{', '.join(dates) or 'unknown date'}" + (f", settings `{settings}`" if settings else "")
            + (f"; their env: {changes_text(changes)}" if changes else ""))


TABLE5_METHODS = ("fm_a2c", "fm_ppo", "fpo")


def shown_path(path: Path | str) -> str:
    """``path`` as the docs show it: relative to this repository, or for a grid folder elsewhere (a
    worktree's, another checkout's) from its ``runs/`` component on, so no machine path is written."""
    p = Path(path).resolve()
    if p.is_relative_to(ROOT):
        return str(p.relative_to(ROOT))
    parts = p.parts
    return str(Path(*parts[len(parts) - 1 - parts[::-1].index("runs"):])) if "runs" in parts else p.name


def markdown_section(groups, outs: list[Path], commit: str, date: str, img_rel: str,
                     legacy: list[dict] = ()) -> str:
    """The learning table of the entries :func:`pick_for_table` picks, their budgets and
    provenance, and every other entry (``legacy``: results.json rows without per-run records)."""
    best = pick_for_table(groups)
    tasks = [t for t in _T3_COLUMNS if any(k[0] == t for k in best)] + sorted(
        {k[0] for k in best} - set(_T3_COLUMNS))
    methods = [m for m in METHODS if any(k[1] == m for k in best)]
    run_commits = sorted({r["run_commit"] for runs in groups.values() for r in runs if r["run_commit"]})
    lines = [START, "## Learning benchmark (`benchmarks/learning.py`)", "",
             "Final score (success rate or return of the deterministic policy, the recipe's last evaluation) "
             "as mean ± std over seeds (population std; n = number of seeds), beside the paper's Table 3 "
             "(4 seeds, each method's full budget of millions of frames)"
             + (" and Table 5 for the FM policies" if any(m in TABLE5_METHODS for m in methods) else "")
             + ". Our budgets are much smaller: see the budget lines below the table.", "",
             f"Produced by (runs at commit(s) {', '.join(f'`{c}`' for c in run_commits) or 'unknown'}; "
             f"aggregated at `{commit}` on {date}):", "", "```"]
    # the grid commands of the entries in the table, recorded with each run (stored runs keep theirs)
    shown_runs = [r for _, runs in best.values() for r in runs]
    commands = list(dict.fromkeys(c for r in shown_runs for c in r.get("grid_commands") or []))
    lines += commands or ["(no grid.json: runs made outside the runner)"]
    unrecorded = sum(1 for r in shown_runs if not r.get("grid_commands"))
    if commands and unrecorded:
        lines.append(f"# and {unrecorded} run(s) without a grid command on record (recorded before the runner kept "
                     "it, or their record named another cell's): each task's section names it, results.json each "
                     "run's recipe command")
    lines += [f"python benchmarks/learning.py aggregate --out {' '.join(shlex.quote(shown_path(o)) for o in outs)}",
              "```", ""]
    header = ["method"] + [f"{PAPER_TASK_LABELS.get(t, t)} (ours) | {PAPER_TASK_LABELS.get(t, t)} (paper)"
                           for t in tasks]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "---|" * (1 + 2 * len(tasks)))
    for method in methods:
        cells = [METHODS[method].label]
        for task in tasks:
            entry = best.get((task, method))
            cells += [entry_text(entry[1]) if entry else "—", PAPER.get((method, task), "—")]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Budgets of our entries:", ""]
    for task in tasks:
        parts = [f"{METHODS[method].label}: {budget_text(best[(task, method)][1])} "
                 f"({provenance(best[(task, method)][1])})" for method in methods if (task, method) in best]
        lines.append(f"- {PAPER_TASK_LABELS.get(task, task)}: " + "; ".join(parts) + ".")
    shown = {id(runs) for _, runs in best.values()}
    others = [(k, runs) for k, runs in sorted(groups.items(), key=lambda kv: tuple(map(str, kv[0])))
              if id(runs) not in shown]
    if others or legacy:
        lines += ["", "Other entries (older settings or other budgets; not in the table above):", ""]
        for (task, method, budget, _), runs in others:
            extra = settings_overrides(task, method, budget, runs[0].get("command"))
            with_extra = f" with `{' '.join(extra)}`" if extra else ""
            lines.append(f"- {PAPER_TASK_LABELS.get(task, task)}, {METHODS[method].label}{with_extra}: "
                         f"{entry_text(runs)}, {budget_text(runs)} ({provenance(runs)})")
        for row in legacy:
            n = len(row.get("seeds") or []) or "?"
            budget = row.get("budget") or (f"{row['frames']:,} frames" if row.get("frames") else "—")
            metric = row.get("metric", "return")
            lines.append(f"- {PAPER_TASK_LABELS.get(row['task'], row['task'])}, "
                         f"{METHODS[row['method']].label if row['method'] in METHODS else row['method']}: "
                         f"{fmt(row['mean'], metric)} ± {fmt(row.get('std', 0.0), metric)} (n={n}), {budget} "
                         f"(aggregated at `{row.get('commit')}`, {row.get('date')}; recorded without per-run "
                         "settings, i.e. before 2026-12-16: earlier profiles and data, see the sections below)")
    lines += [""] + [f"![learning curves {t}]({img_rel}/learning_{t}.png)" for t in tasks] + [END]
    return "\n".join(lines)


def write_section(md_path: Path, section: str, start: str = START, end: str = END) -> None:
    text = md_path.read_text() if md_path.exists() else ""
    if start in text and end in text:
        head, rest = text.split(start, 1)
        tail = rest.split(end, 1)[1]
        text = head + section + tail
    else:
        text = (text.rstrip("\n") + "\n\n" if text else "") + section + "\n"
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text(text)


def plot_task(task: str, groups, path: Path) -> Path:
    """Mean ± std over seeds of the eval metric against frames, one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    best = {k: v for k, v in pick_for_table(groups).items() if k[0] == task}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    max_frames = max([f for (_, runs) in best.values() for r in runs for f, _ in r["curve"]] or [1])
    metric = next(iter(best.values()))[1][0]["metric"]
    for method in METHODS:
        if (task, method) not in best:
            continue
        runs = best[(task, method)][1]
        label = f"{METHODS[method].label} (n={len(runs)})"
        if METHODS[method].budget == "steps":  # BC: no env frames, a horizontal line
            mean, std = mean_std([r["score"] for r in runs])
            xs, ms, ss = [0, max_frames], [mean, mean], [std, std]
            style = {"linestyle": "--"}
        else:
            by_frame: dict[int, list[float]] = {}
            for r in runs:
                for f, v in r["curve"]:
                    by_frame.setdefault(f, []).append(v)
            xs = sorted(by_frame)
            ms = [mean_std(by_frame[f])[0] for f in xs]
            ss = [mean_std(by_frame[f])[1] for f in xs]
            style = {"marker": "o", "markersize": 3}
        (line,) = ax.plot(xs, ms, label=label, **style)
        lo, hi = [m - s for m, s in zip(ms, ss)], [m + s for m, s in zip(ms, ss)]
        if metric == "success":
            lo, hi = [max(0.0, v) for v in lo], [min(1.0, v) for v in hi]
        ax.fill_between(xs, lo, hi, alpha=0.15, color=line.get_color())
    ax.set_xlabel("env frames")
    ax.set_ylabel(f"eval {metric} (mean ± std over seeds)")
    ax.set_title(f"{PAPER_TASK_LABELS.get(task, task)}: learning curves")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def row_key(r: dict) -> tuple:
    """What makes two results.json rows the same entry (a new aggregate replaces it); the
    sub-optimal study's rows also by their expert ID."""
    return (r.get("task"), r.get("method"), r.get("kind", "final"), r.get("frames"), r.get("budget_name"),
            r.get("settings"), r.get("expert_id"))


def merge_rows(path: Path, rows: list[dict], rederived: bool = False) -> list[dict]:
    """Existing rows of ``path`` with those of the same entry (:func:`row_key`: task, method,
    kind, frames, budget, settings) replaced. kind: ``final``, a run's last evaluation, the
    default; ``at_frames``, its evaluation at ``frames`` of a longer run. Rows of other settings
    (older profiles) are kept: they are labelled by their ``settings`` and ``current`` fields.
    ``rederived``: ``rows`` were made from every run the ``final`` rows with per-run records
    hold (an aggregate that pools the record), so those rows all go, also where a run moved to
    another entry (:func:`with_env_entries`)."""
    existing = json.loads(path.read_text()) if path.exists() else []
    fresh = {row_key(r) for r in rows}
    merged = [r for r in existing if row_key(r) not in fresh
              and not (rederived and r.get("kind", "final") == "final" and "runs" in r)] + rows
    merged.sort(key=lambda r: (r["task"], r["method"], r["frames"] or 0, str(r.get("settings"))))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(merged, indent=1, ensure_ascii=False) + "\n")
    os.replace(tmp, path)
    return merged


def aggregate(args: argparse.Namespace) -> int:
    outs = [Path(o) for o in args.out]
    missing = [str(o) for o in outs if not o.is_dir()]
    if missing:
        raise SystemExit(f"aggregate: no grid folder {', '.join(missing)}")
    md_path, img_dir, json_path = Path(args.results_md), Path(args.img_dir), Path(args.results_json)
    existing = json.loads(json_path.read_text()) if json_path.exists() else []
    fresh = [r for out in outs for r in load_runs(out)]
    runs = with_env_entries(fresh if args.only_out else pool_runs(stored_runs(existing), fresh))
    if not runs:
        raise SystemExit(f"aggregate: no finished run (metrics.json) under {', '.join(map(str, outs))}"
                         "/<task>/<method>/<budget>/seed*/")
    # rows from before per-run records: listed under the table, never pooled
    legacy = [] if args.only_out else [r for r in existing if r.get("kind", "final") == "final" and "runs" not in r]
    groups = group_runs(runs)
    commit, date = git_commit(), _dt.date.today().isoformat()
    img_rel = os.path.relpath(img_dir, md_path.parent)
    write_section(md_path, markdown_section(groups, outs, commit, date, img_rel, legacy))
    for task in sorted({k[0] for k in groups}):
        print(f"curves: {plot_task(task, groups, img_dir / f'learning_{task}.png')}")
    rows = make_rows(groups, commit, date)
    if args.at_frames:
        at_groups = {k: v for k, v in groups.items() if not args.at_tasks or k[0] in args.at_tasks}
        at_rows = at_frames_rows(at_groups, args.at_frames, args.reach, commit, date)
        write_section(md_path, at_frames_section(at_rows, outs, commit, date), AT_START, AT_END)
        rows += at_rows
    merged = merge_rows(json_path, rows, rederived=not args.only_out)
    print(f"table: {md_path}; rows: {json_path} ({len(merged)} in all, {len(rows)} from {len(fresh)} run(s) under "
          f"{', '.join(map(str, outs))}" + ("" if args.only_out else f" and {len(runs) - len(fresh)} recorded in "
                                             f"{json_path.name}") + ")")
    # the statistics section is a function of results.json: regenerated with it, so that it never
    # describes other rows than the file beside it (tests/benchmarks/test_report.py checks the committed pair)
    if importlib.util.find_spec("rliable") is None:
        print("statistics: rliable is not installed (pip install -e '.[bench]'): run python benchmarks/report.py "
              "once it is", file=sys.stderr)
    else:
        report_main(["--results-json", str(json_path), "--results-md", str(md_path), "--img-dir", str(img_dir)])
    return 0


# ------------------------------------------------------------------------- equal-frames comparison
def score_at(curve: list[tuple[int, float]], frames: int) -> float | None:
    """A run's evaluation at ``frames`` (the one closest to it within ±AT_TOLERANCE), or None."""
    near = [(abs(f - frames), v) for f, v in curve if abs(f - frames) <= AT_TOLERANCE * frames]
    return min(near)[1] if near else None


def first_reaching(curve: list[tuple[int, float]], threshold: float) -> int | None:
    """The first evaluated frame count whose score is >= ``threshold`` (None: never)."""
    return next((f for f, v in sorted(curve) if v >= threshold), None)


def reach_thresholds(values: list[str]) -> dict[str | None, float]:
    """``--reach``'s values, each ``X`` (every task without its own) or ``TASK=X``, as
    ``{task or None: X}``: one number cannot serve a return (thousands) and a success rate (0–1)."""
    out: dict[str | None, float] = {}
    for value in values:
        task, _, number = value.rpartition("=")
        if task and task not in TASKS:
            raise ValueError(f"--reach {value}: unknown task {task!r}; known: {', '.join(TASKS)}")
        try:
            out[task or None] = float(number)
        except ValueError:
            raise ValueError(f"--reach {value}: expected X or TASK=X with a number X") from None
    return out


def at_frames_rows(groups, frames_list: list[int], reach: dict[str | None, float], commit: str,
                   date: str) -> list[dict]:
    """Per (task, method) of the RL recipes (the longest budget run) and per F in ``frames_list``:
    mean ± std over seeds of each run's evaluation at F; where ``reach`` (:func:`reach_thresholds`)
    has a threshold for the task, each seed's first frame count scoring >= it."""
    rows = []
    for (task, method), (budget, runs) in sorted(pick_for_table(groups).items()):
        if METHODS[method].budget != "frames":
            continue
        for frames in frames_list:
            scored = [(r, score_at(r["curve"], frames)) for r in runs]
            scored = [(r, v) for r, v in scored if v is not None]
            if not scored:
                continue
            mean, std = mean_std([v for _, v in scored])
            row = {"task": task, "method": method, "kind": "at_frames", "frames": frames,
                   "seeds": sorted(r["seed"] for r, _ in scored), "metric": runs[0]["metric"], "mean": mean,
                   "std": std, "run_frames": runs[0]["frames"], "budget": budget, "budget_name": budget,
                   "settings": runs[0]["settings"], "protocol": runs[0].get("protocol") or "ours",
                   "commit": commit, "date": date,
                   "command": [r["command"] for r, _ in sorted(scored, key=lambda x: x[0]["seed"])],
                   "run_commits": sorted({r["run_commit"] for r, _ in scored if r["run_commit"]})}
            threshold = reach.get(task, reach.get(None))
            if threshold is not None:
                row["reach"] = threshold
                row["first_frames_reaching"] = {str(r["seed"]): first_reaching(r["curve"], threshold)
                                                for r, _ in scored}
            rows.append(row)
    return rows


def at_frames_section(rows: list[dict], outs: list[Path], commit: str, date: str) -> str:
    frames_list = sorted({r["frames"] for r in rows})
    lines = [AT_START, "## At equal frames (`benchmarks/learning.py aggregate --at-frames`)", "",
             f"Each run's evaluation at F frames (the one within ±{AT_TOLERANCE:.0%} of F: a PPO batch "
             "overshoots F by up to one batch), mean ± std over seeds (n); each method's longest run. "
             f"Aggregated at `{commit}` on {date} from {', '.join(f'`{shown_path(o)}`' for o in outs)}.", ""]
    for task in sorted({r["task"] for r in rows}):
        task_rows = [r for r in rows if r["task"] == task]
        methods = [m for m in METHODS if any(r["method"] == m for r in task_rows)]
        reach = task_rows[0].get("reach")
        lines += [f"**{PAPER_TASK_LABELS.get(task, task)}** ({task_rows[0]['metric']})", "",
                  "| method | " + " | ".join(f"{f:,} frames" for f in frames_list)
                  + (f" | first frames with score ≥ {reach:g} (per seed)" if reach is not None else "") + " |",
                  "|" + "---|" * (1 + len(frames_list) + (reach is not None))]
        for method in methods:
            by_f = {r["frames"]: r for r in task_rows if r["method"] == method}
            cells = [METHODS[method].label]
            for f in frames_list:
                r = by_f.get(f)
                cells.append("—" if r is None else
                             f"{fmt(r['mean'], r['metric'])} ± {fmt(r['std'], r['metric'])} (n={len(r['seeds'])})")
            if reach is not None:
                last = by_f[max(by_f)]
                firsts = last["first_frames_reaching"]
                cells.append(", ".join(
                    f"s{s}: {'not within ' + format(last['run_frames'], ',') if v is None else format(v, ',')}"
                    for s, v in sorted(firsts.items(), key=lambda kv: int(kv[0]))))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    lines.append(AT_END)
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- CLI
def positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run (or continue) a grid of method x task x seed")
    r.add_argument("--tasks", nargs="+", required=True, metavar="TASK", help=f"of: {', '.join(TASKS)}")
    r.add_argument("--methods", nargs="+", required=True, metavar="METHOD", help=f"of: {', '.join(METHODS)}")
    r.add_argument("--seeds", nargs="+", type=int, default=[0])
    r.add_argument("--frames", type=positive_int, default=None,
                   help="collector.total_frames of the RL recipes (default: each recipe's task default)")
    r.add_argument("--bc-steps", type=positive_int, default=None,
                   help="train.steps of the BC baselines fp/dp (default: the recipe's 15000)")
    r.add_argument("--out", default="runs/grid")
    r.add_argument("--extra", nargs="*", default=[], metavar="[METHODS:]KEY=VALUE",
                   help="overrides for every cell, or for the comma-separated METHODS only")
    w = sub.add_parser("sweep", help="the same grid as Hydra multiruns on a launcher (joblib: jobs side by side)")
    for action in r._actions[1:]:  # run's options, the same meaning
        w._add_action(action)
    w.add_argument("--launcher", choices=sorted(LAUNCHERS), default="joblib",
                   help="hydra/launcher of the multiruns (joblib: local processes; ray: RAY_ADDRESS or a local "
                        "Ray; submitit_slurm: a SLURM cluster, hydra.launcher.* via --extra)")
    w.add_argument("--jobs", type=positive_int, default=os.cpu_count() or 1,
                   help="joblib: jobs at once (default: one per core)")
    a = sub.add_parser("aggregate", help="table, learning curves and JSON rows from a grid folder")
    a.add_argument("--out", nargs="+", default=["runs/grid"], help="one or more grid folders")
    a.add_argument("--at-frames", nargs="*", type=positive_int, default=[], metavar="F",
                   help="also tabulate every RL method's evaluation at these frame counts (equal-frames comparison)")
    a.add_argument("--at-tasks", nargs="*", default=[], metavar="TASK", help="with --at-frames: only these tasks")
    a.add_argument("--reach", nargs="*", default=[], metavar="[TASK=]X",
                   help="with --at-frames: each seed's first evaluated frame count scoring >= X, per task "
                        "(TASK=X) or for every task without its own (X)")
    a.add_argument("--only-out", action="store_true",
                   help="use only the runs under --out, not those recorded in --results-json")
    a.add_argument("--results-md", default=str(ROOT / "docs" / "results.md"))
    a.add_argument("--img-dir", default=str(ROOT / "docs" / "img"))
    a.add_argument("--results-json", default=str(ROOT / "docs" / "results.json"))
    sub.add_parser("list", help="known methods and tasks")
    sub.add_parser("report", add_help=False,
                   help="the statistics section from results.json alone: python benchmarks/report.py, whose options "
                        "it takes (--help lists them)")
    return p


def report_main(argv: list[str]) -> int:
    """``benchmarks/report.py``'s ``main`` (imported here, not at the top: it needs rliable, scipy)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    try:
        import report
    finally:
        sys.path.pop(0)
    return report.main(argv)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["report"]:  # every option is report.py's: passed on as given
        return report_main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "list":
        for name, m in METHODS.items():
            print(f"{name:10s} {m.label:12s} {m.recipe} {' '.join(m.overrides)} (budget: {m.budget})")
        print("tasks:", " ".join(TASKS))
        return 0
    if args.command in ("run", "sweep"):
        bad_t = [t for t in args.tasks if t not in TASKS]
        bad_m = [m for m in args.methods if m not in METHODS]
        if bad_t:
            parser.error(f"unknown task(s) {bad_t}; known: {', '.join(TASKS)}")
        if bad_m:
            parser.error(f"unknown method(s) {bad_m}; known: {', '.join(METHODS)}")
        if len(set(args.seeds)) != len(args.seeds):
            parser.error(f"--seeds: repeated seed in {args.seeds}")
        return run_grid(args, argv) if args.command == "run" else run_sweep(args, argv)
    try:
        args.reach = reach_thresholds(args.reach)
    except ValueError as err:
        parser.error(str(err))
    return aggregate(args)


if __name__ == "__main__":
    sys.exit(main())
