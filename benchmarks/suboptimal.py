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
finished cells, beside the ID's demonstration return. The runs recorded in results.json by an
earlier aggregate are pooled with the cells under ``--out`` (a cell re-run replaces its record), so
a study spread over sessions whose run folders are gone still adds up; ``--only-out`` uses the
cells alone. The rows go to results.json with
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
               "--extra", f"demos.name={_learning().for_recipe(demos)}", *args.extra]
        print(f"[id{k}] grid: {' '.join(cmd)}", flush=True)
        failed += subprocess.run(cmd).returncode != 0
    return 1 if failed else 0


def study_settings(run_dir: Path, task: str, expert_id: int) -> str | None:
    """The run's settings fingerprint with its demonstration folder named by the ID
    (``suboptimal:<task>_id<k>``), not by the path it had on the machine that ran it: runs of one
    ID made in different study folders (or sessions) then pool."""
    import yaml

    path = run_dir / "hydra" / "config.yaml"
    if not path.is_file():
        return None
    raw = yaml.safe_load(path.read_text()) or {}
    if isinstance(raw.get("demos"), dict):
        raw["demos"] = {**raw["demos"], "name": f"suboptimal:{task}_id{expert_id}"}
    return _learning().settings_fingerprint(raw)


def fresh_runs(out: Path) -> list[dict]:
    """The finished cells under ``out/id<k>/``, each with its ``expert_id``, its
    :func:`study_settings` and its ID's demonstration return."""
    grid = _learning()
    runs = []
    for expert_id, id_dir in sorted((int(p.name[2:]), p) for p in out.glob("id*") if p.name[2:].isdigit()):
        for r in grid.load_runs(id_dir):
            meta_path = demos_dir(out, r["task"], expert_id) / "metadata.json"
            meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
            runs.append({**r, "expert_id": expert_id,
                         "settings": study_settings(Path(r["run_dir"]), r["task"], expert_id),
                         "demo_return_mean": meta.get("return_mean"), "demo_return_std": meta.get("return_std")})
    return runs


def stored_runs(rows: list[dict]) -> list[dict]:
    """The runs recorded in the ``suboptimal`` rows of results.json, so that an aggregate pools
    them with the cells of a later session although their run folders are gone."""
    return [{"task": row["task"], "method": row["method"], "budget": row["budget_name"],
             "settings": row.get("settings"), "metric": row["metric"], "expert_id": row["expert_id"],
             "demo_return_mean": row.get("demo_return_mean"), "demo_return_std": row.get("demo_return_std"),
             "run_dir": None, **{k: r.get(k) for k in _learning().RUN_FIELDS},
             "curve": [tuple(c) for c in r.get("curve") or []]}
            for row in rows if row.get("kind") == "suboptimal" for r in row.get("runs", [])]


def _entry(r: dict) -> tuple:
    return r["expert_id"], r["task"], r["method"], r["budget"], str(r["settings"])


def study_rows(runs: list[dict], commit: str, date: str) -> list[dict]:
    """One ``suboptimal`` row per (ID, task, method, budget, settings) of ``runs``."""
    grid = _learning()
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault(_entry(r), []).append(r)
    rows = []
    for _, seeds in sorted(groups.items(), key=lambda kv: kv[0]):
        seeds.sort(key=lambda r: r["seed"])
        first = seeds[0]
        demo = next((r for r in seeds if r.get("demo_return_mean") is not None), first)  # one set per ID
        mean, std = grid.mean_std([r["score"] for r in seeds])
        rows.append({
            "kind": "suboptimal", "task": first["task"], "method": first["method"], "expert_id": first["expert_id"],
            "demo_return_mean": demo.get("demo_return_mean"), "demo_return_std": demo.get("demo_return_std"),
            "frames": first["frames"], "budget_name": first["budget"], "settings": first["settings"],
            "metric": first["metric"], "seeds": [r["seed"] for r in seeds], "mean": mean, "std": std,
            "commit": commit, "command": [r.get("command") for r in seeds], "date": date,
            "run_commits": sorted({str(r["run_commit"]) for r in seeds}),
            "runs": [{f: r.get(f) for f in grid.RUN_FIELDS} for r in seeds],
        })
    return rows


def markdown_table(rows: list[dict], out: Path, commit: str, date: str) -> str:
    grid = _learning()
    methods = [m for m in grid.METHODS if any(r["method"] == m for r in rows)]
    ids = sorted({r["expert_id"] for r in rows})
    lines = [START, "", f"Final return, mean ± std over seeds (n), per expert ID; the cells under `{out}` with the "
             f"runs recorded in results.json by earlier aggregates, aggregated at `{commit}` on {date} "
             f"(`python benchmarks/suboptimal.py aggregate --out {out}`).", "",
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
    out, json_path = Path(args.out), Path(args.results_json)
    commit, date = grid.git_commit(), _dt.date.today().isoformat()
    fresh = fresh_runs(out)
    existing = json.loads(json_path.read_text()) if json_path.exists() else []
    runs = fresh if args.only_out else grid.pool_runs(stored_runs(existing), fresh,
                                                          key=lambda r: (*_entry(r), r["seed"]))
    if not runs:
        raise SystemExit(f"aggregate: no finished cell under {out}/id<k>/<task>/<method>/<budget>/seed*/"
                         + ("" if args.only_out else f" nor recorded in {json_path}"))
    rows = study_rows(runs, commit, date)
    grid.write_section(Path(args.results_md), markdown_table(rows, out, commit, date), START, END)
    merged = grid.merge_rows(json_path, rows)
    print(f"table: {args.results_md}; rows: {json_path} ({len(rows)} study rows from {len(fresh)} run(s) under "
          f"{out} and {len(runs) - len(fresh)} recorded; {len(merged)} rows in all)")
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
    a.add_argument("--only-out", action="store_true",
                   help="use only the cells under --out, not the runs recorded in --results-json")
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
