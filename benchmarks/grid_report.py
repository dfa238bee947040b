"""The learning table of ``benchmarks/learning.py aggregate``: the command itself
(:func:`aggregate`: pools the runs, writes the table into docs/results.md, the curves into
docs/img/learning_<task>.png and the rows into docs/results.json, then reruns benchmarks/report.py),
the table beside the paper's numbers (:data:`PAPER`, :func:`markdown_section`), the learning curves
(:func:`plot_task`) and the equal-frames comparison of ``--at-frames`` (:func:`at_frames_rows`,
:func:`at_frames_section`).

Not a script: benchmarks/learning.py (the command line) and benchmarks/report.py import it by
name, with benchmarks/ on ``sys.path``."""
from __future__ import annotations

import argparse
import datetime as _dt
import importlib.util
import json
import os
import shlex
import sys
from pathlib import Path

from grid_records import group_runs, load_runs, make_rows, mean_std, merge_rows, pool_runs, stored_runs
from grid_run import METHODS, ROOT, TASKS, git_commit
from grid_settings import pick_for_table, settings_overrides, with_env_entries

START, END = "<!-- learning-table:start -->", "<!-- learning-table:end -->"
AT_START, AT_END = "<!-- equal-frames:start -->", "<!-- equal-frames:end -->"
AT_TOLERANCE = 0.05  # a run's score "at F frames" is its evaluation within ±5 % of F (PPO batches overshoot)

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


# ---------------------------------------------------------------------------------- the table
def fmt(value: float, metric: str) -> str:
    return f"{value:.3f}" if metric == "success" else f"{value:.1f}"


def changes_text(changes: dict[str, list]) -> str:
    """An entry's ``env_changes`` (``grid_settings.with_env_entries``) as the table names them."""
    return ", ".join(f"{k}={then!r} (now {now!r})" for k, (then, now) in changes.items())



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


def aggregate(args: argparse.Namespace) -> int:
    """``learning.py aggregate``: the runs under ``args.out`` pooled with those recorded in
    results.json (unless ``--only-out``), tabulated, plotted and recorded; then the statistics
    section of benchmarks/report.py rerun on the rows written."""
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


def report_main(argv: list[str]) -> int:
    """``benchmarks/report.py``'s ``main`` (imported here, not at the top: it needs rliable, scipy)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    try:
        import report
    finally:
        sys.path.pop(0)
    return report.main(argv)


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
