"""Sub-optimal-expert study: FM-IRL, DRAIL and GAIL, each trained on the demonstrations of one
sub-optimal expert (IDs 1 … 5, weakest first), as in the paper's robustness study on Walker2d.

    # run (or continue): per ID, its demonstrations, then a learning grid of method x seed
    python benchmarks/suboptimal.py run --ids 1 2 3 4 5 --methods fmirl drail gail --seeds 0 1 \\
        --frames 300000 --out runs/suboptimal
    # table between <!-- suboptimal:start/end --> of docs/results.md, rows into docs/results.json
    python benchmarks/suboptimal.py aggregate --out runs/suboptimal

``run``, per ID ``k``:

1. ``OUT/demos/<task>_id<k>``: ``--episodes`` episodes (seed 0) of the expert
   ``make_expert(task, "sac_id<k>")``, written once by ``recipes/tools/collect_demos.py`` (a
   folder that exists is reused);
2. ``benchmarks/learning.py run`` in ``OUT/id<k>`` with ``demos.name=<that folder>``: the same
   resumable, one-cell-at-a-time grid (``--extra`` is passed on).

``aggregate``: per ID and method, the final score (mean ± std over seeds, population std) of the
finished cells, beside the ID's demonstration return. The rows go to results.json with
``"kind": "suboptimal"`` and ``expert_id``: the learning table never pools them (their
demonstrations are not the task's shipped set).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import functools
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
START, END = "<!-- suboptimal:start -->", "<!-- suboptimal:end -->"


@functools.cache
def _learning():
    """benchmarks/learning.py as a module (the benchmarks folder is not a package)."""
    spec = importlib.util.spec_from_file_location("fmirl_learning_grid", ROOT / "benchmarks" / "learning.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, mod)
    spec.loader.exec_module(mod)
    return mod


def demos_dir(out: Path, task: str, expert_id: int) -> Path:
    return out / "demos" / f"{task}_id{expert_id}"


def ensure_demonstrations(out: Path, task: str, expert_id: int, episodes: int) -> Path:
    """The ID's demonstration folder, collected with ``collect_demos.py`` unless it exists."""
    path = demos_dir(out, task, expert_id).resolve()
    if (path / "metadata.json").is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, str(ROOT / "recipes" / "tools" / "collect_demos.py"), "--task", task,
           "--expert", f"sac_id{expert_id}", "--num-episodes", str(episodes), "--seed", "0", "--output", str(path)]
    print(f"[id{expert_id}] demonstrations: {' '.join(cmd)}", flush=True)
    subprocess.run(cmd, check=True)
    return path


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    failed = 0
    for k in args.ids:
        demos = ensure_demonstrations(out, args.task, k, args.episodes)
        budget = [] if args.frames is None else ["--frames", str(args.frames)]
        cmd = [sys.executable, str(ROOT / "benchmarks" / "learning.py"), "run", "--tasks", args.task,
               "--methods", *args.methods, "--seeds", *map(str, args.seeds), *budget, "--out", str(out / f"id{k}"),
               "--extra", f"demos.name={demos}", *args.extra]
        print(f"[id{k}] grid: {' '.join(cmd)}", flush=True)
        failed += subprocess.run(cmd).returncode != 0
    return 1 if failed else 0


def study_rows(out: Path, commit: str, date: str) -> list[dict]:
    """One ``suboptimal`` row per (ID, method, settings) of the finished cells under ``out``."""
    grid = _learning()
    rows = []
    for expert_id, id_dir in sorted((int(p.name[2:]), p) for p in out.glob("id*") if p.name[2:].isdigit()):
        runs = grid.load_runs(id_dir)
        for (task, method, budget, settings), seeds in sorted(grid.group_runs(runs).items(), key=lambda kv: kv[0][1]):
            meta_path = demos_dir(out, task, expert_id) / "metadata.json"
            meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
            mean, std = grid.mean_std([r["score"] for r in seeds])
            rows.append({
                "kind": "suboptimal", "task": task, "method": method, "expert_id": expert_id,
                "demo_return_mean": meta.get("return_mean"), "demo_return_std": meta.get("return_std"),
                "frames": seeds[0]["frames"], "budget_name": budget, "settings": settings,
                "metric": seeds[0]["metric"], "seeds": [r["seed"] for r in seeds], "mean": mean, "std": std,
                "commit": commit, "date": date, "run_commits": sorted({str(r["run_commit"]) for r in seeds}),
                "runs": [{f: r.get(f) for f in grid.RUN_FIELDS} for r in seeds],
            })
    return rows


def markdown_table(rows: list[dict], out: Path, commit: str, date: str) -> str:
    grid = _learning()
    methods = [m for m in grid.METHODS if any(r["method"] == m for r in rows)]
    ids = sorted({r["expert_id"] for r in rows})
    lines = [START, "", f"Final return, mean ± std over seeds (n), per expert ID; from `{out}`, aggregated at "
             f"`{commit}` on {date} (`python benchmarks/suboptimal.py aggregate --out {out}`).", "",
             "| expert ID | demonstrations' return | " + " | ".join(grid.METHODS[m].label for m in methods) + " |",
             "|---|---|" + "---|" * len(methods)]
    for k in ids:
        at = {r["method"]: r for r in rows if r["expert_id"] == k}
        first = next(iter(at.values()))
        demo = (f"{first['demo_return_mean']:,.0f} ± {first['demo_return_std']:,.0f}"
                if first.get("demo_return_mean") is not None else "—")
        cells = [f"{at[m]['mean']:,.1f} ± {at[m]['std']:,.1f} (n={len(at[m]['seeds'])})" if m in at else "—"
                 for m in methods]
        lines.append(f"| {k} | {demo} | " + " | ".join(cells) + " |")
    frames = sorted({r["frames"] for r in rows if r.get("frames")})
    lines += ["", "Frames per run: " + (", ".join(f"{f:,}" for f in frames) or "—") + ".", "", END]
    return "\n".join(lines)


def aggregate(args: argparse.Namespace) -> int:
    grid = _learning()
    out = Path(args.out)
    commit, date = grid.git_commit(), _dt.date.today().isoformat()
    rows = study_rows(out, commit, date)
    if not rows:
        raise SystemExit(f"aggregate: no finished cell under {out}/id<k>/<task>/<method>/<budget>/seed*/")
    grid.write_section(Path(args.results_md), markdown_table(rows, out, commit, date), START, END)
    merged = grid.merge_rows(Path(args.results_json), rows)
    print(f"table: {args.results_md}; rows: {args.results_json} ({len(rows)} study rows, {len(merged)} in all)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="demonstrations per expert ID, then a grid of method x seed per ID")
    r.add_argument("--task", default="walker2d", help="a task with shipped sac_id<k> experts")
    r.add_argument("--ids", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    r.add_argument("--methods", nargs="+", default=["fmirl", "drail", "gail"])
    r.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    r.add_argument("--frames", type=int, default=None, help="collector.total_frames (default: the task's)")
    r.add_argument("--episodes", type=int, default=25, help="demonstration episodes per ID")
    r.add_argument("--out", default="runs/suboptimal")
    r.add_argument("--extra", nargs="*", default=[], metavar="[METHODS:]KEY=VALUE",
                   help="passed to benchmarks/learning.py run --extra")
    a = sub.add_parser("aggregate", help="table and JSON rows from a study folder")
    a.add_argument("--out", default="runs/suboptimal")
    a.add_argument("--results-md", default=str(ROOT / "docs" / "results.md"))
    a.add_argument("--results-json", default=str(ROOT / "docs" / "results.json"))
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "run":
        if any(k < 1 for k in args.ids) or args.episodes < 1:
            raise SystemExit("--ids must be >= 1 and --episodes >= 1")
        return run(args)
    return aggregate(args)


if __name__ == "__main__":
    sys.exit(main())
