"""The runs ``benchmarks/learning.py aggregate`` pools and the rows it records: every finished cell
of a grid folder with its score, eval curve, anchors and the grid commands that ran it
(:func:`load_runs`), the runs that earlier aggregates recorded in results.json
(:func:`stored_runs`), the two pooled (:func:`pool_runs`) and grouped into entries of one
settings fingerprint (:func:`group_runs`), and those entries as results.json rows
(:func:`make_rows`) merged into the file (:func:`merge_rows`).

Not a script: benchmarks/learning.py (the command line) imports it by name, with benchmarks/ on
``sys.path``."""
from __future__ import annotations

import datetime as _dt
import json
import os
import shlex
import statistics
from pathlib import Path

from grid_run import METHODS
from grid_settings import base_settings, command_protocol, pick_for_table, run_config, run_protocol, run_settings


# ---------------------------------------------------------------------------------- grid commands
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


# ---------------------------------------------------------------------------------- runs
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

    from omegaconf import OmegaConf

    from torchrl_fmirl.data import demonstration_score, subset_options
    from torchrl_fmirl.training.task import DEMO_ANCHOR

    recorded = summary.get("demo_score"), None
    if summary.get("demo_anchor") == DEMO_ANCHOR:
        return summary.get("demo_score"), DEMO_ANCHOR
    raw = run_config(run_dir) or {}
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


# ---------------------------------------------------------------------------------- results.json rows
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
    another entry (``grid_settings.with_env_entries``)."""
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
