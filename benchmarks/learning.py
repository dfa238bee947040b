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
- A cell whose ``metrics.json`` exists is skipped; one with a checkpoint (``checkpoint.pt``, or
  only its backup ``checkpoint.prev.pt``) but no ``metrics.json`` is resumed (``--resume RUN_DIR``
  of the recipe); other cells start fresh. A failed cell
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

This file is the command line; the grid's parts are modules beside it, one concept each:
benchmarks/grid_run.py (methods, tasks, cells, their commands, the ``run`` and ``sweep`` runners),
grid_settings.py (settings fingerprints, default configs, the entry the table picks),
grid_records.py (runs from grid folders and results.json, the rows) and grid_report.py (the
``aggregate`` command: table, curves, equal-frames comparison). Their names are importable from
here too. Add a method by adding a :class:`Method` to :data:`METHODS` (grid_run.py).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# the grid's modules, each a concept (benchmarks/ is a folder of scripts, not a package); each public name
# of theirs is importable from here too, as benchmarks/suboptimal.py and the tests import them
sys.path.insert(0, str(Path(__file__).resolve().parent))
from grid_records import (  # noqa: E402, F401
    RUN_FIELDS,
    attempt_start,
    grid_commands,
    group_runs,
    invocation_covers,
    load_runs,
    make_rows,
    mean_std,
    merge_rows,
    pool_runs,
    row_key,
    run_commit,
    run_demo_anchor,
    stored_runs,
)
from grid_report import (  # noqa: E402, F401
    _T3_COLUMNS,
    AT_END,
    AT_START,
    AT_TOLERANCE,
    END,
    PAPER,
    PAPER_TASK_LABELS,
    START,
    TABLE5_METHODS,
    aggregate,
    at_frames_rows,
    at_frames_section,
    budget_text,
    changes_text,
    entry_text,
    first_reaching,
    fmt,
    markdown_section,
    plot_task,
    provenance,
    reach_thresholds,
    report_main,
    score_at,
    shown_path,
    write_section,
)
from grid_run import (  # noqa: E402, F401
    LAUNCHERS,
    METHODS,
    ROOT,
    TASKS,
    GridLock,
    Method,
    budget_name,
    budget_overrides,
    call_logged,
    cell_command,
    cell_dir,
    for_recipe,
    git_commit,
    git_state,
    now_iso,
    parse_extras,
    run_grid,
    run_sweep,
    sweep_command,
)
from grid_settings import (  # noqa: E402, F401
    ACTS_ONLY_WITH,
    LEGACY_DISCRIMINATOR_KEYS,
    MEASUREMENT_KEYS,
    NEUTRAL_ADDITIONS,
    NOT_SETTINGS,
    base_settings,
    canonical_settings,
    command_protocol,
    current_env,
    default_config,
    default_fingerprint,
    pick_for_table,
    run_protocol,
    run_settings,
    settings_fingerprint,
    settings_overrides,
    with_env_entries,
)

sys.path.pop(0)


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
