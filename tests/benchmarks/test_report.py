"""benchmarks/report.py: the statistics section of docs/results.md, computed from results.json alone.

A synthetic results.json (3 tasks x 4 standard methods x 3 seeds, an extra seed, a method on one
task only, ablations, a protocol=paper pair, non-current, legacy and at_frames rows, runs recorded
with and without their normalization anchors) is reported into tmp_path, and every printed
statistic is recomputed here by hand; :func:`report.trace_check` is run on it, on a report with
a planted wrong statistic, and on the committed docs/results.md + docs/results.json. The embedded
default's table likewise: synthetic rows at the fingerprints of its comparison plus one of another
reward offset, :func:`report.embedded_check` on planted faults and on the committed pair, and the
comparison's overrides against the preset they stand for; the README's summary of it from the same
rows, :func:`report.summary_check` on planted faults and on the committed README."""
import dataclasses
import json
import math
import re
import statistics
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from conftest import load_benchmark

pytest.importorskip("rliable")

ROOT = Path(__file__).resolve().parents[2]


report = load_benchmark("report")
learning = load_benchmark("learning")

# the anchors of the synthetic rows, by construction (not by the report's rules):
# hopper: every RL run records untrained_score 100 and demo_score 3100; pointmaze: rows from before
# those fields, so U = the mean of the RL curves' frame-0 points (0, .1, .2 per method: 0.1) and
# D = the shipped set's success_mean (1.0); antgoal: recorded 0 and 1
ANCHORS = {"hopper": (100.0, 3100.0), "pointmaze": (0.1, 1.0), "antgoal": (0.0, 1.0)}
SCORES = {  # task -> method -> per-seed scores (seeds 0, 1, ...)
    "hopper": {"fmirl": [3000, 2900, 3050, 2000], "drail": [2500, 1500, 2800], "gail": [1200, 2200, 1800],
               "fp": [2950, 3010, 2990], "wail": [500, 700, 600], "fmirl_beta0": [3000]},
    "pointmaze": {"fmirl": [0.75, 0.65, 0.85], "drail": [0.85, 1.0, 0.85], "gail": [0.15, 0.35, 0.05],
                  "fp": [0.4, 0.48, 0.38]},
    "antgoal": {"fmirl": [0.45, 0.25, 0.25], "drail": [0.25, 0.1, 0.15], "gail": [0.0, 0.0, 0.05],
                "fp": [0.3, 0.45, 0.55], "survival": [0.0, 0.05, 0.0]},
}
PAPER_SCORES = {"fmirl": [1000.0, 1100.0], "gail": [900.0, 950.0]}  # hopper, protocol=paper
METRIC = {"hopper": "return", "pointmaze": "success", "antgoal": "success"}
AGGREGATE_METHODS = ["fmirl", "drail", "gail", "fp"]  # wail is on hopper only
TASK_ORDER = ["antgoal", "pointmaze", "hopper"]  # the paper's column order


CURVE_SHAPE = (0.5, 0.8, 1.1, 0.9)  # the intermediate evaluations, as fractions of the final score


def _run(task: str, method: str, seed: int, score: float, *, paper: bool = False) -> dict:
    bc = learning.METHODS[method].budget == "steps"
    command = (f"python {learning.METHODS[method].recipe} task={task} seed={seed}"
               + (" protocol=paper" if paper else ""))
    run = {"seed": seed, "score": score, "frames": None if bc else 1000, "train_steps": 100 if bc else None,
           "command": command, "curve": [], "run_commit": "abc1234", "run_date": "2026-12-20", "env": None,
           "grid_commands": []}
    if task == "pointmaze":  # recorded before untrained_score / demo_score: no such keys
        if not bc:
            run["curve"] = [[0, [0.0, 0.1, 0.2][seed]], [1000, score]]
        return run
    if not bc:
        # the recorded untrained_score is what counts, not the curve's start; six evaluations, so the
        # last five (the endpoint table) differ from the final one
        run["curve"] = [[0, 7.0], *[[200 * i, score * f] for i, f in enumerate(CURVE_SHAPE, 1)], [1000, score]]
        run["untrained_score"] = 50.0 if paper else ANCHORS[task][0]
    else:
        run["untrained_score"] = None  # BC: no untrained student
    run["demo_score"] = 3000.0 if paper else ANCHORS[task][1]
    return run


def _row(task: str, method: str, runs: list[dict], *, current=True, protocol: str | None = "ours",
         settings: str = "s") -> dict:
    scores = [r["score"] for r in runs]
    row = {"task": task, "method": method, "seeds": [r["seed"] for r in runs], "frames": 1000,
           "budget_name": "frames1000", "settings": f"{settings}{task}{method}", "current": current,
           "metric": METRIC[task], "mean": statistics.fmean(scores), "std": statistics.pstdev(scores),
           "commit": "abc1234", "command": [r["command"] for r in runs], "date": "2026-12-20", "runs": runs}
    if protocol is not None:
        row["protocol"] = protocol
    return row


def synthetic_rows() -> list[dict]:
    rows = []
    for task, methods in SCORES.items():
        for method, scores in methods.items():
            runs = [_run(task, method, s, float(v)) for s, v in enumerate(scores)]
            rows.append(_row(task, method, runs, protocol=None if task == "pointmaze" else "ours"))
    for method, scores in PAPER_SCORES.items():  # gail's row: protocol only in its commands (an older row)
        runs = [_run("hopper", method, s, v, paper=True) for s, v in enumerate(scores)]
        rows.append(_row("hopper", method, runs, protocol="paper" if method == "fmirl" else None, settings="p"))
    # rows the report must not read: a non-current entry, a legacy row, an equal-frames row
    rows.append(_row("hopper", "fmirl", [_run("hopper", "fmirl", 0, 10.0)], current=False, settings="old"))
    rows.append({"task": "hopper", "method": "gail", "frames": 301056, "metric": "return", "mean": 5.0, "std": 1.0,
                 "seeds": [0, 1, 2], "commit": "0b001ec", "date": "2026-12-15"})
    rows.append({**_row("hopper", "drail", [_run("hopper", "drail", 0, 20.0)]), "kind": "at_frames"})
    return rows


@pytest.fixture
def fast_bootstrap(monkeypatch):
    monkeypatch.setattr(report, "BOOTSTRAP_REPS", 300)  # the statistics are the same functions; fewer draws


def write_report(tmp_path: Path, rows: list[dict], name: str = "docs") -> str:
    docs = tmp_path / name
    docs.mkdir(exist_ok=True)
    (docs / "results.json").write_text(json.dumps(rows))
    (docs / "results.md").write_text("# Measured results\n\nkeep me\n")
    assert report.main(["--results-json", str(docs / "results.json"), "--results-md", str(docs / "results.md"),
                        "--img-dir", str(docs / "img")]) == 0
    md = (docs / "results.md").read_text()
    assert md.startswith("# Measured results\n\nkeep me\n")
    return report.section_of(md)


def protocol_part(section: str, protocol: str) -> str:
    return section.split(f"### Protocol `{protocol}`")[1].split("### Protocol")[0]


def table(text: str, header: str) -> list[list[str]]:
    """The rows (cells) of every table under ``header`` in ``text``."""
    rows, inside = [], False
    for line in text.splitlines():
        if line == header:
            inside = True
        elif inside and line.startswith("|---"):
            continue
        elif inside and line.startswith("|"):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
        else:
            inside = False
    return rows


def interval_tokens(cell: str) -> tuple[str, str]:
    return re.fullmatch(r"\[(-?[\d.]+), (-?[\d.]+)\]", cell).groups()


def interval(cell: str) -> tuple[float, float]:
    lo, hi = interval_tokens(cell)
    return float(lo), float(hi)


def t_ci(values) -> tuple[float, float]:
    return stats.t.interval(0.95, len(values) - 1, loc=np.mean(values), scale=stats.sem(values))


def normalized(task: str, scores) -> list[float]:
    u, d = ANCHORS[task]
    return [(s - u) / (d - u) for s in scores]


def close(cell: str, value: float) -> bool:
    decimals = len(cell.split(".")[1]) if "." in cell else 0
    return abs(float(cell) - value) <= 0.5 * 10.0 ** -decimals + 1e-9


LABEL_TASK = {learning.PAPER_TASK_LABELS[t]: t for t in SCORES}
LABEL_METHOD = {m.label: k for k, m in learning.METHODS.items()}


def test_per_task_means_cis_and_normalized_scores_are_those_of_the_seeds(tmp_path, fast_bootstrap):
    """(a) Catches a spread that is not the Student-t 95 % CI of the mean (the std, a z interval,
    ddof 0), a normalization with another anchor than the untrained student's and the
    demonstrations' scores (each run's own, BC's missing one, a curve point where
    untrained_score was recorded), and rows of other kinds, entries or protocols read as current."""
    section = write_report(tmp_path, synthetic_rows())
    ours = protocol_part(section, "ours")
    cells = table(ours, report.H_TASKS)
    expected = {(t, m) for t, ms in SCORES.items() for m in ms}
    assert {(LABEL_TASK[c[0]], LABEL_METHOD[c[1]]) for c in cells} == expected  # standard + ablation tables
    for task_l, method_l, n, seeds, mean, ci, norm_mean, norm_ci in cells:
        task, method = LABEL_TASK[task_l], LABEL_METHOD[method_l]
        scores = SCORES[task][method]
        assert int(n) == len(scores) and seeds == ", ".join(map(str, range(len(scores))))
        assert close(mean, np.mean(scores)), (task, method, mean)
        assert close(norm_mean, np.mean(normalized(task, scores))), (task, method, norm_mean)
        if len(scores) == 1:
            assert ci == norm_ci == "no CI (n=1)"
            continue
        for got, want in zip(interval_tokens(ci), t_ci(scores)):
            assert close(got, want), (task, method, ci)
        for got, want in zip(interval_tokens(norm_ci), t_ci(normalized(task, scores))):
            assert close(got, want), (task, method, norm_ci)
    anchors = {LABEL_TASK[c[0]]: (float(c[2]), float(c[4])) for c in table(ours, report.H_ANCHORS)}
    assert set(anchors) == set(ANCHORS)
    assert all(anchors[t] == pytest.approx(ANCHORS[t], abs=1e-3) for t in ANCHORS)
    # the protocol=paper runs: their own table and anchors, never in ours
    paper = table(protocol_part(section, "paper"), report.H_TASKS)
    assert [(c[1], c[4]) for c in paper] == [("FM-IRL", "1050.0"), ("GAIL", "925.0")]
    assert close(paper[0][6], np.mean([(s - 50) / (3000 - 50) for s in PAPER_SCORES["fmirl"]]))


def matrix(method: str) -> np.ndarray:
    """The report's rule: every entry's first n seeds, n the fewest of any aggregate entry (3)."""
    return np.array([[normalized(t, SCORES[t][method])[i] for t in TASK_ORDER] for i in range(3)])


def test_iqms_lie_within_the_normalized_scores_and_repeat_exactly(tmp_path, fast_bootstrap):
    """(b) Catches an IQM of raw instead of normalized scores (Hopper's thousands), of another
    statistic than the 25 %-trimmed mean, over other seeds than the stated rule's (hopper FM-IRL's
    seed 3 must be left out), and bootstrap intervals that change from one run to the next."""
    rows = synthetic_rows()
    first, second = write_report(tmp_path, rows), write_report(tmp_path, rows)
    assert first == second  # the same command on the same rows: the same section, to the last digit
    ours = protocol_part(first, "ours")
    assert "3 run(s) per task and method (the first 3 seed(s) of each entry; left out: Hopper FM-IRL seed(s) 3)" in ours
    assert "Left out: WAIL (only on Hopper)." in ours
    iqm_rows = {LABEL_METHOD[c[0]]: c for c in table(ours, report.H_IQM)}
    assert list(iqm_rows) == AGGREGATE_METHODS
    for method, (_, shape, point, ci) in iqm_rows.items():
        scores = matrix(method)
        assert shape == "3 × 3"
        assert scores.min() - 5e-4 <= float(point) <= scores.max() + 5e-4
        assert close(point, stats.trim_mean(scores, 0.25, axis=None))
        lo, hi = interval(ci)
        assert scores.min() - 5e-4 <= lo <= float(point) <= hi <= scores.max() + 5e-4
    poi = {LABEL_METHOD[c[0]]: c for c in table(ours, report.H_POI)}
    assert list(poi) == ["drail", "gail", "fp"]
    for b, cells in poi.items():
        x, y = matrix("fmirl"), matrix(b)
        want = np.mean([np.mean([(xi > yi) + 0.5 * (xi == yi) for xi in x[:, j] for yi in y[:, j]])
                        for j in range(x.shape[1])])
        assert close(cells[1], want)
        lo, hi = interval(cells[2])
        assert cells[3] == ("FM-IRL better" if lo > 0.5 else "FM-IRL worse" if hi < 0.5 else "not separated")
    assert poi["gail"][3] == "FM-IRL better"  # every FM-IRL run above every GAIL run of its task
    # the paper protocol (2 seeds, one task, FM-IRL and GAIL only) is aggregated on its own
    paper_iqm = {LABEL_METHOD[c[0]]: c for c in table(protocol_part(first, "paper"), report.H_IQM)}
    assert paper_iqm["fmirl"][1] == "2 × 1"
    img = tmp_path / "docs" / "img"
    for name in ("report_iqm_ours.png", "report_profile_ours.png", "report_profile_paper.png"):
        assert (img / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"(img/{name})" in first  # linked relative to the markdown file


def test_each_protocol_rule_and_fallback_is_stated(tmp_path, fast_bootstrap, monkeypatch):
    """Catches a protocol without rows printed as empty tables (or left out), ablations pooled
    into the paper methods' statistics, one seed given a zero-width interval, and the learning
    benchmark's ``report`` subcommand not being the same report."""
    rows = [r for r in synthetic_rows() if "paper" not in json.dumps(r)]
    section = write_report(tmp_path, rows)
    assert "No rows yet: results.json holds no current final row with `protocol=paper`." in section
    ours = protocol_part(section, "ours")
    ablations = ours.split("#### Ablations and controls (per task only)")[1]
    assert {c[1] for c in table(ablations, report.H_TASKS)} == {"FM-IRL β=0", "Survival bonus (control)"}
    assert "| Hopper | FM-IRL β=0 | 1 | 0 | 3000.0 | no CI (n=1) |" in ablations
    assert "Survival" not in ours.split("#### Across tasks")[1].split("#### Ablations")[0]
    assert "9 runs: 0 recorded, 9 from the eval curve's start | 1.000 | metadata.json `success_mean`" in ours
    assert "| Hopper | return | 100.0 | 14 runs: 14 recorded, 0 from the eval curve's start | 3100.0 |" in ours
    docs = tmp_path / "docs"
    monkeypatch.setitem(sys.modules, "report", report)  # learning.py imports it by name: this copy, its reps
    assert learning.main(["report", "--results-json", str(docs / "results.json"), "--results-md",
                          str(docs / "results.md"), "--img-dir", str(docs / "img")]) == 0
    assert report.section_of((docs / "results.md").read_text()) == section


def test_probability_of_improvement_is_rliables():
    """The vectorized P(X > Y) the bootstrap calls must be rliable's (Mann-Whitney U / n_x n_y, ties ½)."""
    from rliable import metrics

    rng = np.random.default_rng(0)
    for _ in range(20):
        x, y = rng.integers(0, 3, (3, 4)).astype(float), rng.integers(0, 3, (2, 4)).astype(float)
        assert report.probability_of_improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y))
    assert report.probability_of_improvement(x, x) == 0.5


def _wrong_ci(values):
    if len(values) < 2:
        return None
    m, s = statistics.fmean(values), statistics.stdev(values)
    return report.Interval(m - s, m + s)  # mean ± std


def _best_score_as_demonstrations(anchor_of):
    def wrong(entries):
        a = anchor_of(entries)
        return report.Anchor(a.untrained, a.runs, a.recorded, max(s for e in entries for s in e.scores), a.demo_from)
    return wrong


def test_the_endpoint_table_holds_the_mean_of_each_run_s_last_evaluations(tmp_path, fast_bootstrap):
    """Catches a last-evaluations mean over another window (the whole curve, the final point alone),
    a CI that is not over the runs' means, and an entry listed whose runs have fewer evaluations
    (the maze rows' two-point curves, BC)."""
    section = write_report(tmp_path, synthetic_rows())
    cells = table(protocol_part(section, "ours"), report.H_ENDPOINT)
    listed = {(LABEL_TASK[c[0]], LABEL_METHOD[c[1]]) for c in cells}
    assert listed == {(t, m) for t in ("hopper", "antgoal") for m in SCORES[t]
                      if m in report.STANDARD and learning.METHODS[m].budget == "frames"}
    for task_l, method_l, n, final, final_ci, last, last_ci in cells:
        scores = SCORES[LABEL_TASK[task_l]][LABEL_METHOD[method_l]]
        lasts = [s * np.mean([*CURVE_SHAPE, 1.0]) for s in scores]  # the last 5 of 6 points: the shape and the final
        assert int(n) == len(scores) and close(final, np.mean(scores)) and close(last, np.mean(lasts))
        if len(scores) > 1:
            pairs = [*zip(interval_tokens(last_ci), t_ci(lasts)), *zip(interval_tokens(final_ci), t_ci(scores))]
            for got, want in pairs:
                assert close(got, want), (task_l, method_l, last_ci, final_ci)


@pytest.mark.parametrize("planted", ["none", "std for CI", "anchor", "IQM as mean", "P reversed", "edited cell",
                                     "stale rows", "final as the last evaluations"])
def test_trace_check_derives_every_number_and_flags_a_wrong_one(tmp_path, fast_bootstrap, monkeypatch, planted):
    """(c) Every number of the section's tables is recomputed from the rows by
    :func:`report.trace_check` (which shares no statistic with the report); a report computing a
    wrong statistic, a hand-edited cell, or a section left behind by new rows fails it."""
    rows = synthetic_rows()
    if planted == "std for CI":
        monkeypatch.setattr(report, "t_interval", _wrong_ci)
    if planted == "anchor":
        monkeypatch.setattr(report, "task_anchor", _best_score_as_demonstrations(report.task_anchor))
    if planted == "IQM as mean":
        monkeypatch.setattr(report, "iqm", lambda scores: float(np.mean(scores)))
    if planted == "final as the last evaluations":
        monkeypatch.setattr(report, "last_evaluations_mean", lambda run, k=5: run["score"])
    if planted == "P reversed":
        monkeypatch.setattr(report, "probability_of_improvement", lambda x, y: 1 - float(np.mean(
            [(a > b) + 0.5 * (a == b) for j in range(x.shape[1]) for a in x[:, j] for b in y[:, j]])))
    section = write_report(tmp_path, rows)
    monkeypatch.undo()
    monkeypatch.setattr(report, "BOOTSTRAP_REPS", 300)
    if planted == "edited cell":
        section = section.replace("| FM-IRL | 3 × 3 |", "| FM-IRL | 3 × 4 |")
    if planted == "stale rows":
        rows[0]["runs"][0]["score"] += 1.0
    problems = report.trace_check(section, rows)
    if planted == "none":
        assert problems == []
    else:
        assert problems, f"a report with {planted} passed the trace check"


def test_the_committed_section_traces_to_the_committed_rows():
    """(c) on the repository's files: docs/results.md's report section must be what
    ``python benchmarks/report.py`` computes from docs/results.json as committed (rerun it after
    changing the rows; ``learning.py aggregate`` does), with repository-relative paths only."""
    md = (ROOT / "docs" / "results.md").read_text()
    section = report.section_of(md)
    assert section is not None, "docs/results.md has no report section: run python benchmarks/report.py"
    assert "/work/" not in section and str(ROOT) not in section
    assert "```\npython benchmarks/report.py\n```" in section
    for image in re.findall(r"\]\((img/report_[\w.]+\.png)\)", section):
        assert (ROOT / "docs" / image).is_file(), image
    problems = report.trace_check(section, json.loads((ROOT / "docs" / "results.json").read_text()))
    assert problems == [], "\n".join(problems[:20])


def test_aggregate_records_each_runs_anchors_and_protocol(tmp_path):
    """learning.py's side: each run keeps its untrained and demonstrations' scores (BC: no
    untrained one), each row its protocol (from the composed config, or the command), and the
    current entry is picked within each protocol, so that protocol=paper rows reach the report."""
    out = tmp_path / "grid"

    def cell(method: str, budget: str, seed: int, summary: dict, config: str) -> None:
        run_dir = out / "hopper" / method / budget / f"seed{seed}"
        (run_dir / "hydra").mkdir(parents=True)
        (run_dir / "hydra" / "config.yaml").write_text(f"seed: {seed}\n{config}")
        history = [{"frames": 0, "eval/return_mean": 5.0}, {"frames": 1000, "eval/return_mean": 2000.0}]
        (run_dir / "metrics.json").write_text(json.dumps({"summary": {
            "metric": "return", "seed": seed, "frames": 1000, "final": {"eval/return_mean": 2000.0}, **summary},
            "history": history}))
        (run_dir / "cell.json").write_text(json.dumps({"attempts": [{"date": "2026-12-24", "commit": "abc1234"}]}))

    rl = {"untrained_score": 12.5, "demo_score": 3126.5}
    cell("fmirl", "frames1000", 0, {**rl, "command": "python recipes/fmirl_ppo.py seed=0"}, "")
    cell("fmirl", "frames1000", 1, {**rl, "command": "python recipes/fmirl_ppo.py seed=1 protocol=paper"},
         "protocol: paper\n")
    cell("gail", "frames1000", 0, {**rl, "command": "python recipes/fmirl_ppo.py seed=0 protocol=paper"}, "")
    cell("fp", "default", 0, {"demo_score": 3126.5, "steps": 100, "command": "python recipes/bc.py seed=0"}, "")
    runs = learning.load_runs(out)
    assert {(r["method"], r["seed"]): r["protocol"] for r in runs} == {
        ("fmirl", 0): "ours", ("fmirl", 1): "paper", ("gail", 0): "paper", ("fp", 0): "ours"}
    rows = learning.make_rows(learning.group_runs(runs), "abc1234", "2026-12-24")
    fmirl = {r["protocol"]: r for r in rows if r["method"] == "fmirl"}
    assert set(fmirl) == {"ours", "paper"} and fmirl["ours"]["current"] and fmirl["paper"]["current"]
    assert fmirl["paper"]["runs"][0]["untrained_score"] == 12.5 and fmirl["paper"]["runs"][0]["demo_score"] == 3126.5
    fp = next(r for r in rows if r["method"] == "fp")
    assert fp["protocol"] == "ours" and fp["runs"][0]["untrained_score"] is None
    assert fp["runs"][0]["demo_score"] == 3126.5
    stored = learning.stored_runs(rows)  # persisted: a later aggregate keeps them
    assert {(r["method"], r["seed"], r["protocol"], r["untrained_score"]) for r in stored} == {
        ("fmirl", 0, "ours", 12.5), ("fmirl", 1, "paper", 12.5), ("gail", 0, "paper", 12.5), ("fp", 0, "ours", None)}


def test_a_task_anchored_on_the_episodes_its_runs_trained_on_ignores_whole_set_means(tmp_path, fast_bootstrap):
    """Catches D averaged over both kinds of ``demo_score``: where some runs of a task record the
    level of the episodes they trained on (``demo_anchor`` ``subset``), the others' whole-set
    means are left out, in the report and in the check that recomputes it."""
    rows = synthetic_rows()
    for row in rows:
        if row.get("task") == "hopper" and row.get("method") in ("fmirl", "fp") and row.get("current"):
            for run in row["runs"]:
                run.update(demo_score=3300.0 if run["command"].endswith("protocol=paper") else 3200.0,
                           demo_anchor="subset")
    section = write_report(tmp_path, rows)
    for protocol, demo in (("ours", 3200.0), ("paper", 3300.0)):
        cells = {LABEL_TASK[c[0]]: c for c in table(protocol_part(section, protocol), report.H_ANCHORS)}
        assert float(cells["hopper"][4]) == pytest.approx(demo), protocol
        assert "trained on" in cells["hopper"][5]
    assert report.trace_check(section, rows) == []


def test_aggregate_recomputes_the_anchor_of_a_run_from_its_demonstrations(tmp_path):
    """Catches a run on one episode normalized by the whole set's mean: a run whose summary
    predates ``demo_anchor`` gets the level of the episodes its composed config loads (here the
    shipped Hopper set's first episode), one that records it keeps its value, and a config
    without ``demos``, with an interpolation the recipes never write (``oc.env``: a run directory
    is data) or naming a set that cannot be read keeps the recorded mean, unlabelled."""
    import torch

    from torchrl_fmirl.data import episode_returns, load_demonstrations, load_metadata

    out = tmp_path / "grid"

    def cell(seed: int, summary: dict, config: str) -> None:
        run_dir = out / "hopper" / "fmirl" / "frames1000" / f"seed{seed}"
        (run_dir / "hydra").mkdir(parents=True)
        (run_dir / "hydra" / "config.yaml").write_text(config)
        (run_dir / "metrics.json").write_text(json.dumps({"summary": {
            "metric": "return", "seed": seed, "frames": 1000, "final": {"eval/return_mean": 2000.0},
            "untrained_score": 5.0, "command": f"python recipes/fmirl_ppo.py seed={seed}", **summary},
            "history": []}))

    whole = load_metadata("hopper")["return_mean"]
    one_episode = "seed: {s}\ntask:\n  metric: return\ndemos:\n  name: hopper\n  num_episodes: ${{oc.select:n,1}}\n"
    cell(0, {"demo_score": whole}, one_episode.format(s=0))
    cell(1, {"demo_score": 1234.0, "demo_anchor": "subset"}, one_episode.format(s=1))
    cell(2, {"demo_score": whole}, "seed: 2\n")
    cell(3, {"demo_score": whole}, "seed: 3\ntask: {}\ndemos:\n  name: ${oc.env:HOME}/x\n")  # never resolved
    cell(4, {"demo_score": whole}, "seed: 4\ntask: {}\ndemos:\n  name: no_such_set\n")  # unreadable: kept
    runs = {r["seed"]: r for r in learning.load_runs(out)}
    for seed in (3, 4):
        assert (runs[seed]["demo_score"], runs[seed]["demo_anchor"]) == (whole, None), seed
    first = float(episode_returns(load_demonstrations("hopper", num_episodes=1))[0])
    assert runs[0]["demo_score"] == pytest.approx(first) and runs[0]["demo_anchor"] == "subset"
    assert not math.isclose(first, whole, rel_tol=1e-3)
    assert (runs[1]["demo_score"], runs[1]["demo_anchor"]) == (1234.0, "subset")
    assert (runs[2]["demo_score"], runs[2]["demo_anchor"]) == (whole, None)
    assert torch.isfinite(torch.tensor(runs[0]["demo_score"]))


# ---------------------------------------------------------------------------------- the embedded default
# DRAIL's mean, 2001.47, prints 2001.5 in results.md's table: the README's 2,001 is the mean rounded,
# 2,002 that rounding rounded again
EMBEDDED_SCORES = {"fmirl": [3100.0, 3020.0, 3180.0, 3150.0], "gail": [3000.0, 1500.0, 2500.0],
                   "drail": [2800.0, 300.0, 2904.4], "fp": [290.0, 70.0, 350.0], "fmirl_beta0": [3150.0, 3090.0],
                   "survival": [1000.0]}
# the comparison's FM-IRL cell at profile fast's offset of 5: same task, method and budget, other settings
OTHER_OFFSET = tuple(o.replace("reward.offset=2", "reward.offset=5")
                     for o in report.EMBEDDED_COMPARISON["fmirl"].overrides)
EMBEDDED_MD = ("# Measured results\n\n## The embedded default\n\nprose above\n\n"
               f"{report.EMBEDDED_START}\n{report.EMBEDDED_END}\n\n- a bullet below\n")
README_MD = ("# torchrl_fmirl\n\nMeasured over the seeds (mean and 95 % CI):\n\n"
             f"{report.SUMMARY_START}\n{report.SUMMARY_END}\n\nprose below\n")


def other_offset_fingerprint() -> str:
    return report.default_fingerprint("hopper", "fmirl", report.embedded_budget("fmirl"), OTHER_OFFSET)


def embedded_rows() -> list[dict]:
    """The comparison's rows, at the fingerprints its overrides compose to (not current: the
    learning table shows other entries, as in results.json), and one FM-IRL row of the same
    task, method and budget at reward.offset=5, whose scores are far from the comparison's."""
    rows = []
    for method, scores in EMBEDDED_SCORES.items():
        runs = [_run("hopper", method, seed, score) for seed, score in enumerate(scores)]
        rows.append({**_row("hopper", method, runs, current=False), "frames": 204800,
                     "budget_name": report.embedded_budget(method), "settings": report.embedded_fingerprint(method)})
    other = other_offset_fingerprint()
    assert other is not None and other != report.embedded_fingerprint("fmirl")
    runs = [_run("hopper", "fmirl", seed, score) for seed, score in enumerate([10.0, 20.0])]
    rows.append({**_row("hopper", "fmirl", runs, current=False), "frames": 204800, "budget_name": "frames204800",
                 "settings": other})
    return rows


def write_embedded(tmp_path: Path, rows: list[dict], md: str = EMBEDDED_MD, readme: str = README_MD) -> list[str]:
    """``python benchmarks/report.py`` on ``rows``, ``md`` and ``readme`` (tmp_path/README.md); the CLI
    arguments for ``--check``."""
    docs = tmp_path / "docs"
    docs.mkdir(exist_ok=True)
    (docs / "results.json").write_text(json.dumps(rows))
    (docs / "results.md").write_text(md)
    (tmp_path / "README.md").write_text(readme)
    args = ["--results-json", str(docs / "results.json"), "--results-md", str(docs / "results.md"),
            "--img-dir", str(docs / "img"), "--readme", str(tmp_path / "README.md")]
    assert report.main(args) == 0
    return args


def embedded_table(md: str) -> dict[str, list[str]]:
    """Method -> the cells of its row of the embedded default's table (rows in the comparison's order)."""
    lines = table(report.embedded_section_of(md), report.H_EMBEDDED)
    assert len(lines) == len(report.EMBEDDED_COMPARISON)
    return dict(zip(report.EMBEDDED_COMPARISON, lines))


def test_the_embedded_default_table_holds_the_rows_of_its_comparison_only(tmp_path):
    """Catches a row of the same task, method and budget but another fingerprint (reward.offset=5)
    in the table, statistics other than the per-seed scores, population std and Student-t CI of the
    comparison's rows, a label whose numbers are not the composed config's, and a rewrite that
    touches the hand-written text around the markers."""
    rows = embedded_rows()
    args = write_embedded(tmp_path, rows)
    md = (tmp_path / "docs" / "results.md").read_text()
    head, tail = EMBEDDED_MD.split(report.EMBEDDED_START + "\n" + report.EMBEDDED_END)
    assert md.startswith(head) and tail in md.split(report.EMBEDDED_END)[1]
    cells = embedded_table(md)
    for method, scores in EMBEDDED_SCORES.items():
        label, per_seed, spread, ci = cells[method]
        assert per_seed == ", ".join(f"s{seed}: {score:.1f}" for seed, score in enumerate(scores)), method
        assert spread == f"**{np.mean(scores):.1f} ± {np.std(scores):.1f}** (n={len(scores)})", method
        if len(scores) == 1:
            assert ci == "no CI (n=1)"
        else:
            assert all(close(got, want) for got, want in zip(interval_tokens(ci), t_ci(scores))), (method, ci)
    assert cells["fmirl"][0] == "FM-IRL (β = 2, the default)" and cells["fmirl_beta0"][0].startswith("FM-IRL β = 0 ")
    assert "15,000 steps" in cells["fp"][0] and "constant reward 2," in cells["survival"][0]
    assert other_offset_fingerprint() not in report.embedded_section_of(md)
    assert report.embedded_check(md, rows) == [] and report.main(["--check", *args]) == 0
    assert report.main(args) == 0 and (tmp_path / "docs" / "results.md").read_text() == md  # a rerun: no change


@pytest.mark.parametrize("planted", ["another fingerprint", "wrong CI", "rows changed", "edited cell"])
def test_the_embedded_default_check_flags_a_table_the_rows_do_not_give(tmp_path, monkeypatch, planted):
    """``--check`` fails on a table that selected the offset-5 row (a selection not by the
    comparison's fingerprint), on a wrong CI even where the check's own rendering shares the bug
    (the check recomputes it with scipy), on rows that changed after the table was written, and on
    a hand-edited cell."""
    rows, md = embedded_rows(), EMBEDDED_MD
    if planted == "another fingerprint":
        derived, other = report.embedded_fingerprint, other_offset_fingerprint()
        monkeypatch.setattr(report, "embedded_fingerprint", lambda m: other if m == "fmirl" else derived(m))
    if planted == "wrong CI":
        monkeypatch.setattr(report, "t_interval", _wrong_ci)
    args = write_embedded(tmp_path, rows, md)
    md_path, json_path = tmp_path / "docs" / "results.md", tmp_path / "docs" / "results.json"
    if planted == "another fingerprint":
        assert embedded_table(md_path.read_text())["fmirl"][1] == "s0: 10.0, s1: 20.0"  # the plant took
        monkeypatch.undo()
    if planted == "rows changed":
        rows[0]["runs"][1]["score"] += 1.0
        json_path.write_text(json.dumps(rows))
    if planted == "edited cell":
        md_path.write_text(md_path.read_text().replace("s1: 3020.0", "s1: 3021.0"))
    problems = report.embedded_check(md_path.read_text(), rows)
    assert problems, f"a table with {planted} passed the check"
    if planted == "wrong CI":
        assert all("95 % CI" in p for p in problems), problems  # the rendering agrees with itself
    assert report.main(["--check", *args]) == 1


def test_only_the_repository_s_results_md_must_carry_the_embedded_default_table(tmp_path, monkeypatch):
    """Catches ``--check`` failing every results.md without the embedded default's markers (a
    scratch one, which a rewrite never gives the table: it fills only the markers it finds), and
    passing the repository's docs/results.md once it lost them. ROOT is tmp_path here, so that its
    docs/results.md stands for the repository's."""
    md = EMBEDDED_MD.replace(report.EMBEDDED_START, "").replace(report.EMBEDDED_END, "")
    rows = embedded_rows()
    args = write_embedded(tmp_path, rows, md)
    md_path = tmp_path / "docs" / "results.md"
    assert report.embedded_section_of(md_path.read_text()) is None  # never appended
    assert report.embedded_check(md_path.read_text(), rows)  # the table itself is missing
    assert report.main(["--check", *args]) == 0
    monkeypatch.setattr(report, "ROOT", tmp_path)
    assert report.main(["--check", *args]) == 1


def composed(recipe: str, overrides: list[str]) -> dict:
    """A recipe config composed with ``overrides`` and resolved, as a dict."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import torchrl_fmirl.training  # noqa: F401  (registers the discriminator config groups the recipes use)

    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        return OmegaConf.to_container(compose(recipe, overrides=overrides), resolve=True)


def test_the_comparison_the_table_selects_is_what_the_embedded_default_trains():
    """Catches EMBEDDED_COMPARISON drifting from ``task=hopper_200_pairs``: for every method of it,
    the preset (the recipes' default task) composes to the config that ``task=hopper`` with the
    comparison's budget and overrides does, beyond the task section and the measurement-only keys
    (50 final evaluation episodes, FP's evaluation interval)."""
    for method, spec in report.EMBEDDED_COMPARISON.items():
        m = learning.METHODS[method]
        settings = [o for o in spec.overrides if o.split("=", 1)[0] not in learning.MEASUREMENT_KEYS]
        budget = learning.budget_overrides(m, report.embedded_budget(method))
        preset, measured = (composed(Path(m.recipe).stem, [*m.overrides, *o])
                            for o in ([], ["task=hopper", *budget, *settings]))
        assert preset["task"]["name"] == measured["task"]["name"] == "hopper", method
        preset.pop("task"), measured.pop("task")
        assert preset == measured, method


def test_the_committed_embedded_default_table_is_generated_from_the_committed_rows():
    """On the repository's files: docs/results.md's embedded-default table is what
    ``python benchmarks/report.py`` writes from docs/results.json, every method of the comparison
    has its row there, and each number recomputes from it."""
    md = (ROOT / "docs" / "results.md").read_text()
    problems = report.embedded_check(md, json.loads((ROOT / "docs" / "results.json").read_text()))
    assert problems == [], "\n".join(problems)


# ---------------------------------------------------------------------------------- the README's summary
def whole(value: float) -> str:
    return f"{value:,.0f}"


def test_the_readme_summary_is_the_comparisons_means_and_cis(tmp_path):
    """Catches a README table of other methods than FM-IRL, GAIL, DRAIL and FP (the controls in it),
    of a row other than the one results.md's table selects, a mean or CI other than the Student-t
    interval of that row's runs, numbers without thousands separators or rounded from results.md's
    one decimal (DRAIL's 2001.5 to 2,002), and a rewrite that touches the text around the markers."""
    rows = embedded_rows()
    args = write_embedded(tmp_path, rows)
    readme = (tmp_path / "README.md").read_text()
    head, tail = README_MD.split(report.SUMMARY_START + "\n" + report.SUMMARY_END)
    assert readme.startswith(head) and readme.endswith(tail)
    lines = table(readme, report.H_SUMMARY)
    assert [label for label, *_ in lines] == [
        "FM-IRL", "GAIL", "DRAIL", "behaviour cloning (`python recipes/bc.py`)"]
    for (_, mean, ci), method in zip(lines, ["fmirl", "gail", "drail", "fp"]):
        scores = EMBEDDED_SCORES[method]
        low, high = t_ci(scores)
        assert (mean, ci) == (whole(np.mean(scores)), f"[{whole(low)}, {whole(high)}]"), method
    assert lines[0][1] == "3,112" and lines[2][1] == "2,001"
    assert report.summary_check(readme, rows) == [] and report.main(["--check", *args]) == 0
    assert report.main(args) == 0 and (tmp_path / "README.md").read_text() == readme  # a rerun: no change


@pytest.mark.parametrize("planted", ["edited cell", "rows changed", "no markers", "no README"])
def test_the_readme_check_flags_a_summary_the_rows_do_not_give(tmp_path, planted):
    """``--check`` fails on a hand-edited README cell, on rows that changed after the README was
    written, and on a README without the markers or no README at all (the README must carry the
    table; a rewrite appends none), while results.md's table still passes."""
    rows = embedded_rows()
    readme = README_MD.replace(report.SUMMARY_START, "").replace(report.SUMMARY_END, "") \
        if planted == "no markers" else README_MD
    args = write_embedded(tmp_path, rows, readme=readme)
    readme_path, json_path = tmp_path / "README.md", tmp_path / "docs" / "results.json"
    if planted == "edited cell":
        readme_path.write_text(readme_path.read_text().replace("| 3,112 |", "| 3,113 |", 1))
    if planted == "rows changed":
        next(r for r in rows if r["method"] == "gail")["runs"][0]["score"] += 100.0
        json_path.write_text(json.dumps(rows))
    if planted == "no markers":
        assert readme_path.read_text() == readme  # never appended
    if planted == "no README":
        readme_path.unlink()
    assert report.summary_check(readme_path.read_text() if readme_path.exists() else "", rows)
    if planted != "rows changed":
        assert report.embedded_check((tmp_path / "docs" / "results.md").read_text(), rows) == []
    assert report.main(["--check", *args]) == 1


def test_only_a_report_of_the_repository_s_rows_rewrites_its_readme(tmp_path, monkeypatch):
    """Catches a README rewritten from other rows than docs/results.json's: ``learning.py aggregate``
    into a scratch results.json (as its tests run it) calls this report without ``--readme``, and
    must leave the README alone. ROOT is a copy here, so that a failure leaves the real one as is."""
    repo = tmp_path / "repo"
    monkeypatch.setattr(report, "ROOT", repo)
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    args = write_embedded(scratch, embedded_rows())[:-2]  # without --readme
    (repo / "docs").mkdir(parents=True)
    (repo / "README.md").write_text(README_MD)
    (repo / "docs" / "results.json").write_text((scratch / "docs" / "results.json").read_text())
    assert report.readme_of(report.build_parser().parse_args(args)) is None
    assert report.main(args) == 0 and (repo / "README.md").read_text() == README_MD
    assert report.readme_of(report.build_parser().parse_args([])) == repo / "README.md"
    assert report.main(["--results-md", str(scratch / "docs" / "results.md"), "--img-dir", str(scratch / "img")]) == 0
    assert table((repo / "README.md").read_text(), report.H_SUMMARY)[0][1] == "3,112"


def test_the_committed_readme_summary_is_generated_from_the_committed_rows():
    """On the repository's files: README.md carries the summary, and it is what
    ``python benchmarks/report.py`` writes from docs/results.json (whose numbers results.md's
    table, checked above, recomputes)."""
    rows = json.loads((ROOT / "docs" / "results.json").read_text())
    problems = report.summary_check((ROOT / "README.md").read_text(), rows)
    assert problems == [], "\n".join(problems)


def test_a_task_still_in_progress_stays_out_of_the_across_task_statistics():
    """One task's first seed beside tasks at 5 seeds would cut every method's n to 1 (every IQM and
    P(improvement) then pools one run per task, with no CI): that task waits until its entries
    reach CLAIM_SEEDS; tasks that all have fewer (3 each) all stay."""
    from types import SimpleNamespace

    def stats(seeds_per_task):
        return {(t, m): SimpleNamespace(entry=SimpleNamespace(seeds=tuple(range(k))))
                for t, per_method in seeds_per_task.items() for m, k in per_method.items()}

    grid = {"pointmaze": {"fmirl": 5, "gail": 5}, "walker2d": {"fmirl": 5, "gail": 6},
            "hopper": {"fmirl": 1, "gail": 2}}
    assert report.tasks_in_progress(stats(grid), list(grid)) == ({"hopper": 1}, 5)
    early = {"pointmaze": {"fmirl": 3, "gail": 3}, "hopper": {"fmirl": 3, "gail": 4}}
    assert report.tasks_in_progress(stats(early), list(early)) == ({}, 3)
    uneven = {"pointmaze": {"fmirl": 4, "gail": 4}, "hopper": {"fmirl": 2, "gail": 4}}
    assert report.tasks_in_progress(stats(uneven), list(uneven)) == ({"hopper": 2}, 4)
    many = {"pointmaze": {"fmirl": 7, "gail": 7}, "hopper": {"fmirl": 5, "gail": 5}}
    assert report.tasks_in_progress(stats(many), list(many)) == ({}, 5)  # 5 seeds is enough for a claim
    # a method on one task only is left out of the aggregate: its one seed holds no task out
    lone = {"pointmaze": {"fmirl": 3, "gail": 3, "wail": 1}, "hopper": {"fmirl": 3, "gail": 3}}
    assert report.tasks_in_progress(stats(lone), list(lone)) == ({}, 3)


def _rows_of(scores: dict[str, dict[str, list[float]]]) -> list[dict]:
    """Current ``protocol=ours`` rows of ``scores`` (task -> method -> per-seed scores)."""
    return [_row(task, method, [_run(task, method, s, float(v)) for s, v in enumerate(values)])
            for task, methods in scores.items() for method, values in methods.items()]


def _spread(n: int, low: float, high: float) -> list[float]:
    return list(np.linspace(low, high, n))


@pytest.mark.parametrize("case", ["a method on one task", "a method missing on the task in progress"])
def test_only_the_methods_the_aggregate_holds_decide_a_task_in_progress(tmp_path, fast_bootstrap, case):
    """Catches a method the across-task statistics leave out anyway (one WAIL seed on Hopper, WAIL
    on no other task) holding Hopper out for every method; a method missing only on the task in
    progress (DRAIL, 2 seeds where the others have 5) joining the aggregate and cutting every
    method's n to its 2, the threshold the others were held to; and a printed threshold other
    than the applied one. The section still traces to the rows (trace_check's own rule agrees)."""
    if case == "a method on one task":
        scores = {task: {m: _spread(3, lo, hi) for m in AGGREGATE_METHODS}
                  for task, (lo, hi) in (("antgoal", (0.1, 0.6)), ("pointmaze", (0.2, 0.9)),
                                         ("hopper", (900.0, 2900.0)))}
        scores["hopper"]["wail"] = [600.0]
    else:
        scores = {task: {m: _spread(5, lo, hi) for m in ("fmirl", "gail", "fp")}
                  for task, (lo, hi) in (("antgoal", (0.1, 0.6)), ("hopper", (900.0, 2900.0)))}
        for task, values in (("antgoal", [0.3, 0.4]), ("hopper", [1500.0, 2500.0])):
            scores[task]["drail"] = values
        scores["pointmaze"] = {m: [0.5] for m in ("fmirl", "gail", "fp")}  # the task in progress: one seed each
    rows = _rows_of(scores)
    ours = protocol_part(write_report(tmp_path, rows), "ours")
    tasks_line = next(line for line in ours.splitlines() if line.startswith("Tasks:"))
    if case == "a method on one task":
        assert tasks_line.startswith("Tasks: Ant-goal, Maze2d, Hopper; methods: FM-IRL, DRAIL, GAIL, FP; 3 run(s)")
        assert "Left out: WAIL (only on Hopper)." in ours and "In progress" not in ours
    else:
        assert tasks_line.startswith("Tasks: Ant-goal, Hopper; methods: FM-IRL, GAIL, FP; 5 run(s)"), tasks_line
        assert ("Left out: DRAIL (missing on a task in progress, and fewer than 5 seeds on Ant-goal (2), "
                "Hopper (2)).") in ours
        assert "In progress, left out until every entry has 5 seeds: Maze2d (1 seed(s) in its smallest entry)." in ours
    assert report.trace_check(report.section_of((tmp_path / "docs" / "results.md").read_text()), rows) == []


def test_the_printed_threshold_is_the_one_applied(tmp_path, fast_bootstrap):
    """Catches the in-progress line naming another number than the threshold that held the task
    out (it printed min(CLAIM_SEEDS, n), n the fewest seeds the aggregate kept)."""
    entries = [report.Entry("ours", task, method, "success", tuple(range(k)), tuple(np.linspace(0.1, 0.9, k)), {})
               for task, k in (("antgoal", 4), ("hopper", 1)) for method in ("fmirl", "gail")]
    stats_ = {(e.task, e.method): report.task_stats(e, report.Anchor(0.0, 1, 1, 1.0, "test")) for e in entries}
    agg = report.aggregate(stats_)
    assert (agg.tasks, agg.in_progress, agg.threshold, agg.n) == (["antgoal"], {"hopper": 1}, 4, 4)
    held = dataclasses.replace(agg, threshold=3)  # the text reads the field, whatever n is
    text = "\n".join(report.across_tasks_text(held, "ours", tmp_path, "img")[:3])
    assert "left out until every entry has 3 seeds: Hopper (1 seed(s)" in text
