"""Statistics that decide: from ``docs/results.json`` alone (no run directories), per protocol, per
task and method a 95 % confidence interval over seeds and a normalized score, and across tasks
the interquartile mean (IQM) of normalized scores with stratified-bootstrap intervals, the
probability that FM-IRL improves on each baseline and performance profiles (rliable, Agarwal et
al. 2021, "Deep RL at the edge of the statistical precipice"). Written into ``docs/results.md``
between ``<!-- report:start -->`` and ``<!-- report:end -->`` (appended if missing) and into
``docs/img/report_iqm_<protocol>.png`` / ``report_profile_<protocol>.png``. Also the table of the
comparison behind the embedded default (``python recipes/fmirl_ppo.py``), between
``<!-- embedded-default:start -->`` and ``<!-- embedded-default:end -->`` (never appended: it sits
inside that hand-written section): per method of :data:`EMBEDDED_COMPARISON`, the final row whose
settings fingerprint is the one the comparison's overrides compose to (:func:`embedded_row`). And
the README's summary of that comparison (the methods of :data:`SUMMARY_LABELS`, from the same rows),
between ``<!-- embedded-default-summary:start -->`` and ``<!-- embedded-default-summary:end -->``:
rewritten where the README has those markers, which ``--check`` requires (the README carries it).

    python benchmarks/report.py            # the sections and plots from docs/results.json
    python benchmarks/report.py --check    # exit 1 unless the committed sections trace to the committed rows
    python benchmarks/learning.py report   # the same as the first; `learning.py aggregate` also runs it

What is reported: the ``current`` final rows (per protocol, task and method the entry that
``learning.py aggregate`` picks for its table) of the standard methods :data:`STANDARD`; the
current rows of every other method (β ablations, the survival control, FM-IRL-SAC, ...) get a
per-task table of their own and stay out of the across-task statistics, which compare the
paper's methods. ``protocol=paper`` rows (the FM-IRL authors' demonstration amounts) are another
data regime: every statistic is computed per protocol, never pooled across them.

Rules, and why:

- **CI over seeds**: mean ± t(0.975, n-1) · s / √n, s the sample std (ddof = 1): Student's t
  because n is 2 to 5 seeds, where the normal quantile would understate the width by a third or
  more. One seed has no CI (printed as such), not a zero-width one.
- **Normalized score** = (score − U) / (D − U), one anchor pair per task and protocol, the same for
  every method, so that within a task it is one affine map (a method's order and its CI overlaps
  are those of its raw scores) and 0 means "no better than the untrained student", 1 "as good as
  the demonstrations". U: mean over that task's and protocol's RL runs (every method's, its
  current rows) of the untrained student's evaluation: the run's recorded ``untrained_score``
  (``metrics.json`` summary), for runs recorded before it the eval curve's point at frame 0;
  BC runs (FP, DP) have no untrained student and are normalized with this task mean. D: the mean
  of the runs' recorded ``demo_score``: the level of the episodes each run trained on
  (``demo_anchor`` ``subset``, ``torchrl_fmirl.data.demonstration_score``: a run on one
  episode is measured against that episode), else, for runs recorded before that, the whole
  set's mean; a task with runs of both kinds uses the first kind only, never a mix. Runs
  recorded before ``demo_score`` fall back to the set's ``metadata.json`` ``<metric>_mean``
  (``torchrl_fmirl.data.load_metadata(task)``). A task
  without U or with D = U has no normalized score and is left out of the across-task statistics.
- **Across tasks**: over the tasks with a normalized score and the standard methods present on
  every one of them (a method missing on a task is named and left out rather than scored on
  fewer tasks: the IQM of another task set is another number), leaving out a task still in
  progress (:func:`tasks_in_progress`: among the methods on every such task, its smallest entry
  has fewer seeds than ``min(CLAIM_SEEDS, the most any task's smallest entry has)``; a method
  missing only on a task in progress joins with that many seeds on every other task, or is
  left out). rliable needs one
  (runs × tasks) matrix per method with as many runs on every task: each entry contributes its
  first n seeds in seed order, n the fewest seeds any entry of the aggregate has (the same n
  for every method, so that each IQM pools as many runs); the seeds left out are listed.
  Intervals: rliable's stratified bootstrap over runs within each task, percentile method,
  :data:`BOOTSTRAP_REPS` replicates, numpy's global RNG seeded with :data:`BOOTSTRAP_SEED` before
  each estimate (rliable 1.2's StratifiedBootstrap draws with ``np.random.choice``: its
  ``random_state`` argument does not fix the draws), so the section is a deterministic function
  of results.json.
- **Separated or not**: per task, FM-IRL's CI against the CI of the baseline with the best mean;
  across tasks, whether the CI of P(FM-IRL > baseline) excludes 0.5 and whether the CI of the IQM
  difference (FM-IRL − baseline) excludes 0. Overlapping intervals are printed "not separated".

:func:`trace_check` recomputes every number of the section's tables from the rows on its own
(scipy and rliable directly, not the functions that wrote them) and lists each cell it cannot
derive: ``--check`` and ``tests/benchmarks/test_report.py`` run it on the committed pair.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import re
import statistics
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/ is a folder of scripts, not a package
from grid_records import mean_std  # noqa: E402
from grid_report import _T3_COLUMNS, PAPER_TASK_LABELS, fmt, write_section  # noqa: E402
from grid_run import METHODS, ROOT, budget_name  # noqa: E402
from grid_settings import command_protocol, default_config, default_fingerprint  # noqa: E402

sys.path.pop(0)

START, END = "<!-- report:start -->", "<!-- report:end -->"
STANDARD = ("fmirl", "drail", "gail", "wail", "vail", "airl", "fp", "dp")  # the paper's Table 3 methods
FMIRL = "fmirl"
PROTOCOLS = {"ours": "the task presets' demonstration sets (`protocol=ours`, the default)",
             "paper": "the FM-IRL authors' demonstration amounts (`protocol=paper`)"}
CONFIDENCE = 0.95
# the seeds a claim needs: a task whose entries have fewer, while another task's have more, is a grid
# in progress and stays out of the across-task statistics (it would cut every method's n to its own)
CLAIM_SEEDS = 5
BOOTSTRAP_REPS = 2000
BOOTSTRAP_SEED = 0
PROFILE_POINTS = 101
LAST_EVALUATIONS = 5  # the endpoint table: each run's last evaluations, the final one included

# table headers: the renderer writes them, trace_check recognizes each table by its header
H_ANCHORS = "| task | metric | untrained (= 0) | its runs | demonstrations (= 1) | from |"
H_TASKS = "| task | method | n | seeds | mean | 95 % CI | normalized | normalized 95 % CI |"
H_SEPARATION = "| task | FM-IRL 95 % CI | best baseline | its 95 % CI | verdict |"
H_IQM = "| method | runs × tasks | IQM of normalized scores | 95 % CI |"
H_ENDPOINT = (f"| task | method | n | final: mean | 95 % CI | last {LAST_EVALUATIONS} evaluations: mean | "
              "95 % CI |")
H_POI = ("| baseline | P(FM-IRL > baseline) | 95 % CI | verdict | IQM difference (FM-IRL − baseline) | 95 % CI "
         "| verdict |")


# ---------------------------------------------------------------------------------- the rows
@dataclasses.dataclass(frozen=True)
class Entry:
    """One current results.json row: a (protocol, task, method) cell and its seeds' final scores."""

    protocol: str
    task: str
    method: str
    metric: str
    seeds: tuple[int, ...]
    scores: tuple[float, ...]
    row: dict = dataclasses.field(compare=False, repr=False)


def row_protocol(row: dict) -> str:
    """A row's ``protocol``; rows recorded before the field: ``paper`` iff a run's command set it."""
    return row.get("protocol") or command_protocol(row.get("command"))


def report_rows(rows: list[dict]) -> list[dict]:
    """The rows the report reads: ``final`` rows (kind null or "final") marked ``current`` with
    per-run records, of a method the grid knows. Legacy rows without runs carry no seeds' scores."""
    return [r for r in rows if r.get("kind", "final") in (None, "final") and r.get("current") is True
            and r.get("runs") and r.get("method") in METHODS]


def rows_digest(rows: list[dict]) -> str:
    """A short hash of the rows a section was computed from: a changed row changes it."""
    return hashlib.sha1(json.dumps(rows, sort_keys=True, default=str).encode()).hexdigest()[:10]


def entries_of(rows: list[dict]) -> list[Entry]:
    """:func:`report_rows` as entries, each with its runs in seed order."""
    out = []
    for row in report_rows(rows):
        runs = sorted(row["runs"], key=lambda r: r["seed"])
        out.append(Entry(row_protocol(row), row["task"], row["method"], row["metric"],
                         tuple(r["seed"] for r in runs), tuple(float(r["score"]) for r in runs), row))
    return out


def task_order(tasks) -> list[str]:
    """The paper's Table 3 column order, then any other task by name (the bootstrap's column order)."""
    tasks = set(tasks)
    return [t for t in _T3_COLUMNS if t in tasks] + sorted(tasks - set(_T3_COLUMNS))


def method_order(methods) -> list[str]:
    """FM-IRL, the baselines as :data:`STANDARD` lists them, then the others in the grid's order."""
    methods = set(methods)
    return [m for m in STANDARD if m in methods] + [m for m in METHODS if m in methods and m not in STANDARD]


# ---------------------------------------------------------------------------------- per task
@dataclasses.dataclass(frozen=True)
class Interval:
    low: float
    high: float

    def overlaps(self, other: Interval) -> bool:
        return self.low <= other.high and other.low <= self.high


def t_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> Interval | None:
    """The Student-t confidence interval of the mean over seeds, ``None`` for one seed: with 2-5
    seeds the t quantile (4.30 for n = 3) is what keeps the interval honest, not 1.96."""
    from scipy import stats

    n = len(values)
    if n < 2:
        return None
    mean, sd = statistics.fmean(values), statistics.stdev(values)
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * sd / math.sqrt(n)
    return Interval(mean - half, mean + half)


@dataclasses.dataclass(frozen=True)
class Anchor:
    """A task's normalization anchors (score U → 0, D → 1) and where each came from."""

    untrained: float | None
    runs: int  # RL runs averaged into U
    recorded: int  # of which with a recorded untrained_score (the others: their curve at frame 0)
    demo: float | None
    demo_from: str

    def normalize(self, score: float) -> float | None:
        """(score − U) / (D − U); ``None`` where an anchor is missing or D = U."""
        if self.untrained is None or self.demo is None or self.demo == self.untrained:
            return None
        return (score - self.untrained) / (self.demo - self.untrained)


def run_untrained(run: dict) -> tuple[float | None, bool]:
    """A run's untrained evaluation and whether it was recorded as such: ``untrained_score``, or
    for runs recorded before that field the eval curve's point at frame 0 (the evaluation before
    the first update); (None, False) for a BC run or a curve that does not start at 0."""
    if run.get("untrained_score") is not None:
        return float(run["untrained_score"]), True
    first = next((v for f, v in run.get("curve") or [] if f == 0), None)
    return (None if first is None else float(first)), False


def demo_fallback(task: str, metric: str) -> float | None:
    """The demonstrations' mean ``metric`` from the shipped set's metadata (rows recorded before
    runs kept their ``demo_score``); ``None`` for a task without a readable set."""
    from torchrl_fmirl.data import load_metadata

    try:
        value = load_metadata(task).get(f"{metric}_mean")
    except (OSError, ValueError, KeyError):
        return None
    return None if value is None else float(value)


def task_anchor(entries: list[Entry]) -> Anchor:
    """The anchors of one (protocol, task) from its entries (see the module docstring)."""
    untrained, recorded = [], 0
    for e in entries:
        if METHODS[e.method].budget != "frames":
            continue  # BC: no untrained student
        for run in e.row["runs"]:
            value, was_recorded = run_untrained(run)
            if value is not None:
                untrained.append(value)
                recorded += was_recorded
    from torchrl_fmirl.training.task import DEMO_ANCHOR

    runs = [r for e in entries for r in e.row["runs"] if r.get("demo_score") is not None]
    trained_on = [float(r["demo_score"]) for r in runs if r.get("demo_anchor") == DEMO_ANCHOR]
    demos = [float(r["demo_score"]) for r in runs]
    if trained_on:  # never mixed with whole-set means: one kind of anchor per task
        demo, demo_from = statistics.fmean(trained_on), "the runs' `demo_score` (the episodes each trained on)"
    elif demos:
        demo, demo_from = statistics.fmean(demos), "the runs' `demo_score` (the whole set's mean)"
    else:
        demo = demo_fallback(entries[0].task, entries[0].metric)
        demo_from = f"metadata.json `{entries[0].metric}_mean` (rows before `demo_score`)" if demo is not None else "—"
    return Anchor(statistics.fmean(untrained) if untrained else None, len(untrained), recorded, demo, demo_from)


@dataclasses.dataclass(frozen=True)
class TaskStats:
    entry: Entry
    mean: float
    ci: Interval | None
    normalized: tuple[float, ...] | None  # per seed
    normalized_mean: float | None
    normalized_ci: Interval | None


def task_stats(entry: Entry, anchor: Anchor) -> TaskStats:
    """Mean and t-interval of an entry's scores, and of its normalized scores."""
    normalized = [anchor.normalize(s) for s in entry.scores]
    norm = None if any(v is None for v in normalized) else tuple(float(v) for v in normalized if v is not None)
    return TaskStats(entry, statistics.fmean(entry.scores), t_interval(entry.scores), norm,
                     statistics.fmean(norm) if norm else None, t_interval(norm) if norm else None)


def separation_verdict(fmirl: Interval | None, baseline: Interval | None) -> str:
    """Whether two intervals over seeds tell the methods apart (overlap: "not separated")."""
    if fmirl is None or baseline is None:
        return "no CI (one seed)"
    if fmirl.overlaps(baseline):
        return "not separated (CIs overlap)"
    return "FM-IRL above" if fmirl.low > baseline.high else "FM-IRL below"


# ---------------------------------------------------------------------------------- across tasks
def iqm(scores: np.ndarray) -> float:
    """The interquartile mean of every run's score on every task (rliable's aggregate_iqm)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(scores))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + ½ P(X = Y) per task over all pairs of runs, averaged over tasks: rliable's
    ``metrics.probability_of_improvement`` (its Mann-Whitney U / (n_x n_y)) vectorized, which the
    bootstrap calls thousands of times (scipy's mannwhitneyu takes ~2 ms a call);
    tests/benchmarks/test_report.py checks the two agree."""
    gt = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    eq = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(gt + 0.5 * eq))


def bootstrap(scores: np.ndarray | list[np.ndarray], func: Callable[..., float]) -> tuple[float, Interval | None]:
    """``func``'s point estimate and its stratified-bootstrap CI (rliable's get_interval_estimates;
    a list of matrices: each resampled independently), the global RNG seeded first so that every
    estimate's draws are the same whatever was computed before; no CI with one run per task."""
    from rliable import library as rly

    matrices = scores if isinstance(scores, list) else [scores]
    point = func(*matrices)
    if min(m.shape[0] for m in matrices) < 2:
        return point, None
    np.random.seed(BOOTSTRAP_SEED)
    _, cis = rly.get_interval_estimates({"x": scores}, lambda *m: np.array([func(*m)]), reps=BOOTSTRAP_REPS,
                                        confidence_interval_size=CONFIDENCE)
    return point, Interval(float(cis["x"][0, 0]), float(cis["x"][1, 0]))


def iqm_difference(x: np.ndarray, y: np.ndarray) -> float:
    return iqm(x) - iqm(y)


def null_verdict(ci: Interval | None, null: float) -> str:
    """Whether an across-task CI excludes the no-difference value (0.5 for P, 0 for a difference)."""
    if ci is None:
        return "no CI (one seed)"
    if ci.low > null:
        return "FM-IRL better"
    if ci.high < null:
        return "FM-IRL worse"
    return "not separated"


@dataclasses.dataclass
class Aggregate:
    """The across-task statistics of one protocol."""

    tasks: list[str]
    methods: list[str]
    left_out: dict[str, list[str]]  # method -> the tasks it has (not all)
    tasks_without_norm: list[str]
    in_progress: dict[str, int]  # task -> the fewest seeds of its entries, below the aggregate's threshold
    threshold: int  # the seeds every entry of the aggregate has at least (tasks_in_progress)
    short: dict[str, dict[str, int]]  # method missing on a task in progress -> tasks it has fewer seeds on (left out)
    n: int
    dropped: dict[tuple[str, str], tuple[int, ...]]  # (task, method) -> seeds not used
    matrices: dict[str, np.ndarray]
    iqm: dict[str, tuple[float, Interval | None]]
    poi: dict[str, tuple[float, Interval | None]]
    iqm_diff: dict[str, tuple[float, Interval | None]]


def score_matrices(stats: dict[tuple[str, str], TaskStats], tasks: list[str],
                   methods: list[str]) -> tuple[int, dict[tuple[str, str], tuple[int, ...]], dict[str, np.ndarray]]:
    """(n, the seeds left out per entry, a runs × tasks matrix per method): each entry's first n
    normalized scores in seed order, n the fewest seeds of any entry (rliable needs equal runs)."""
    n = min(len(stats[(t, m)].entry.seeds) for t in tasks for m in methods)
    dropped = {(t, m): stats[(t, m)].entry.seeds[n:] for t in tasks for m in methods
               if len(stats[(t, m)].entry.seeds) > n}
    matrices = {m: np.array([[stats[(t, m)].normalized[i] for t in tasks] for i in range(n)]) for m in methods}
    return n, dropped, matrices


def tasks_in_progress(standard: dict[tuple[str, str], TaskStats],
                      tasks: list[str]) -> tuple[dict[str, int], int]:
    """The tasks left out as grids in progress, with the fewest seeds of their entries, and the
    threshold they fall below: ``min(CLAIM_SEEDS, the largest such count over the tasks)``. Only
    the methods on every one of ``tasks`` count (the aggregate holds each of them): a method
    missing on a task, such as a WAIL entry of one seed on one task, holds no task out for the
    others. Tasks that all have as many seeds (e.g. 3 each) all stay; once one task reaches
    :data:`CLAIM_SEEDS`, a task with fewer waits."""
    counted = {m for _, m in standard if all((t, m) in standard for t in tasks)}
    fewest = {t: min(len(standard[(t, m)].entry.seeds) for m in counted) for t in tasks} if counted else {}
    threshold = min(CLAIM_SEEDS, max(fewest.values(), default=0))
    return {t: k for t, k in fewest.items() if k < threshold}, threshold


def aggregate(stats: dict[tuple[str, str], TaskStats]) -> Aggregate | None:
    """IQMs, P(FM-IRL > baseline) and IQM differences over the tasks with normalized scores and
    the standard methods on all of them; ``None`` when no method is on every such task."""
    standard = {k: s for k, s in stats.items() if k[1] in STANDARD}
    all_tasks = task_order({t for t, _ in standard})
    no_norm = [t for t in all_tasks if any(s.normalized is None for (tt, _), s in standard.items() if tt == t)]
    tasks = [t for t in all_tasks if t not in no_norm]
    in_progress, threshold = tasks_in_progress(standard, tasks)
    tasks = [t for t in tasks if t not in in_progress]
    present = {m: [t for t in tasks if (t, m) in standard] for m in method_order({m for _, m in standard})}
    on_all = [m for m, ts in present.items() if tasks and len(ts) == len(tasks)]
    # a method on every task left but not on one in progress was not counted there: it joins with
    # the threshold's seeds only, so that it cannot cut every method's n below it
    short = {m: few for m in on_all if any((t, m) not in standard for t in in_progress)
             and (few := {t: len(standard[(t, m)].entry.seeds) for t in tasks
                          if len(standard[(t, m)].entry.seeds) < threshold})}
    methods = [m for m in on_all if m not in short]
    if not methods:
        return None
    n, dropped, matrices = score_matrices(standard, tasks, methods)
    result = Aggregate(tasks, methods, {m: ts for m, ts in present.items() if m not in on_all}, no_norm,
                       in_progress, threshold, short, n, dropped, matrices,
                       {m: bootstrap(matrices[m], iqm) for m in methods}, {}, {})
    if FMIRL in methods:
        for b in methods:
            if b != FMIRL:
                result.poi[b] = bootstrap([matrices[FMIRL], matrices[b]], probability_of_improvement)
                result.iqm_diff[b] = bootstrap([matrices[FMIRL], matrices[b]], iqm_difference)
    return result


# ---------------------------------------------------------------------------------- plots
def profile_taus(matrices: dict[str, np.ndarray]) -> np.ndarray:
    """Thresholds from min(0, lowest score) to max(1, highest score)."""
    values = np.concatenate([m.ravel() for m in matrices.values()])
    return np.linspace(min(0.0, float(values.min())), max(1.0, float(values.max())), PROFILE_POINTS)


def plot_profiles(agg: Aggregate, protocol: str, path: Path) -> Path:
    """Performance profiles (the fraction of runs × tasks scoring above τ, with bootstrap CIs:
    rliable's create_performance_profile) of the aggregate's methods."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly

    taus = profile_taus(agg.matrices)
    np.random.seed(BOOTSTRAP_SEED)
    profiles, cis = rly.create_performance_profile(
        agg.matrices, taus, reps=BOOTSTRAP_REPS, confidence_interval_size=CONFIDENCE,
        custom_profile_func=lambda scores, tau: (scores.reshape(-1)[:, None] > np.asarray(tau)[None]).mean(0))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, m in enumerate(agg.methods):
        ax.plot(taus, profiles[m], label=METHODS[m].label, color=f"C{i}")
        if agg.n > 1:
            ax.fill_between(taus, cis[m][0], cis[m][1], alpha=0.15, color=f"C{i}")
    ax.set_xlabel("normalized score τ (0: untrained student, 1: demonstrations)")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_title(f"protocol={protocol}: performance profiles, {agg.n} seed(s) x {len(agg.tasks)} tasks")
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_iqm(agg: Aggregate, protocol: str, path: Path) -> Path:
    """Each method's IQM of normalized scores with its 95 % stratified-bootstrap CI."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 0.5 * len(agg.methods) + 1.5))
    for i, m in enumerate(reversed(agg.methods)):  # top to bottom in the tables' order, the profiles' colours
        point, ci = agg.iqm[m]
        err = None if ci is None else [[point - ci.low], [ci.high - point]]
        ax.errorbar(point, i, xerr=err, fmt="o", capsize=4, color=f"C{len(agg.methods) - 1 - i}")
    ax.set_yticks(range(len(agg.methods)), [METHODS[m].label for m in reversed(agg.methods)])
    ax.axvline(0, color="grey", lw=0.8, ls=":")
    ax.axvline(1, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("IQM of normalized scores (95 % stratified-bootstrap CI)")
    ax.set_title(f"protocol={protocol}: {agg.n} seed(s) x {len(agg.tasks)} tasks")
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------- markdown
def task_label(task: str) -> str:
    return PAPER_TASK_LABELS.get(task, task)


def ci_text(ci: Interval | None, f: Callable[[float], str]) -> str:
    return "no CI (n=1)" if ci is None else f"[{f(ci.low)}, {f(ci.high)}]"


def formatter(metric: str) -> Callable[[float], str]:
    """A score of ``metric`` as the learning table prints it (success: 3 decimals, return: 1)."""
    return lambda value: fmt(value, metric)


def norm_fmt(value: float) -> str:
    return f"{value:.3f}"


def task_table(stats: list[TaskStats]) -> list[str]:
    """The per-task table rows: n, seeds, mean and CI, normalized mean and CI."""
    lines = [H_TASKS, "|" + "---|" * 8]
    for s in stats:
        e, f = s.entry, formatter(s.entry.metric)
        lines.append(f"| {task_label(e.task)} | {METHODS[e.method].label} | {len(e.seeds)} | "
                     f"{', '.join(map(str, e.seeds))} | {f(s.mean)} | {ci_text(s.ci, f)} | "
                     f"{'—' if s.normalized_mean is None else norm_fmt(s.normalized_mean)} | "
                     f"{'—' if s.normalized is None else ci_text(s.normalized_ci, norm_fmt)} |")
    return lines


def last_evaluations_mean(run: dict, k: int = LAST_EVALUATIONS) -> float | None:
    """The mean of a run's last ``k`` evaluations (its curve's last points, the final one
    included), or ``None`` when its curve has fewer: one final evaluation can catch a run in a dip
    it recovers from (or have just fallen), which the last few show."""
    curve = run.get("curve") or []
    return statistics.fmean(p[1] for p in curve[-k:]) if len(curve) >= k else None


def endpoint_table(stats: list[TaskStats]) -> list[str]:
    """Final score against the mean of the last evaluations, per entry whose every run has them."""
    lines = [H_ENDPOINT, "|" + "---|" * 7]
    for s in stats:
        last = [last_evaluations_mean(run) for run in s.entry.row["runs"]]
        if not last or any(v is None for v in last):
            continue
        values = [float(v) for v in last if v is not None]
        e, f = s.entry, formatter(s.entry.metric)
        lines.append(f"| {task_label(e.task)} | {METHODS[e.method].label} | {len(e.seeds)} | {f(s.mean)} | "
                     f"{ci_text(s.ci, f)} | {f(statistics.fmean(values))} | {ci_text(t_interval(values), f)} |")
    return lines if len(lines) > 2 else []


def protocol_section(protocol: str, entries: list[Entry], img_dir: Path, img_rel: str) -> list[str]:
    """The section of one protocol: anchors, per-task table, separation, across-task statistics,
    the plots (written to ``img_dir``) and the ablations' table."""
    lines = [f"### Protocol `{protocol}`: {PROTOCOLS.get(protocol, protocol)}", ""]
    if not entries:
        return lines + [f"No rows yet: results.json holds no current final row with `protocol={protocol}`.", ""]
    tasks = task_order({e.task for e in entries})
    anchors = {t: task_anchor([e for e in entries if e.task == t]) for t in tasks}
    stats = {(e.task, e.method): task_stats(e, anchors[e.task]) for e in entries}
    ordered = [stats[(t, m)] for t in tasks for m in method_order({m for tt, m in stats if tt == t})
               if (t, m) in stats]
    standard = [s for s in ordered if s.entry.method in STANDARD]
    ablations = [s for s in ordered if s.entry.method not in STANDARD]

    lines += ["Normalization anchors (mean over the task's RL runs; BC runs use this one too):", "",
              H_ANCHORS, "|" + "---|" * 6]
    for t in tasks:
        a, metric = anchors[t], entries[[e.task for e in entries].index(t)].metric
        runs = (f"{a.runs} runs: {a.recorded} recorded, {a.runs - a.recorded} from the eval curve's start"
                if a.runs else "none")
        lines.append(f"| {task_label(t)} | {metric} | {'—' if a.untrained is None else fmt(a.untrained, metric)} | "
                     f"{runs} | {'—' if a.demo is None else fmt(a.demo, metric)} | {a.demo_from} |")
    lines += ["", "Per task, the standard methods (mean and 95 % CI over seeds; normalized: 0 untrained, 1 "
              "demonstrations):", ""] + (task_table(standard) if standard else ["(none)"])

    endpoint = endpoint_table(standard)
    if endpoint:
        lines += ["", f"The endpoint: the final evaluation (the score above) against the mean of each run's last "
                  f"{LAST_EVALUATIONS} evaluations (its curve's last points, the final one included), mean and "
                  "95 % CI over seeds; an entry with a run of fewer "
                  "evaluations (the BC baselines' few) is not listed. The tables above and the across-task "
                  "statistics use the final evaluation:", ""] + endpoint
    lines += ["", "FM-IRL against the best other standard method of each task (by mean):", "",
              H_SEPARATION, "|" + "---|" * 5]
    for t in tasks:
        own = stats.get((t, FMIRL))
        others = [s for s in standard if s.entry.task == t and s.entry.method != FMIRL]
        if own is None or not others:
            continue
        best = max(others, key=lambda s: s.mean)
        f = formatter(own.entry.metric)
        lines.append(f"| {task_label(t)} | {ci_text(own.ci, f)} | {METHODS[best.entry.method].label} | "
                     f"{ci_text(best.ci, f)} | {separation_verdict(own.ci, best.ci)} |")

    agg = aggregate(stats)
    lines += ["", "#### Across tasks", ""]
    if agg is None:
        lines += ["No standard method has a normalized score on every task: no across-task statistics.", ""]
    else:
        lines += across_tasks_text(agg, protocol, img_dir, img_rel)
    if ablations:
        lines += ["#### Ablations and controls (per task only)", "",
                  "Not in the across-task statistics (not on every task; they answer other questions than the "
                  "paper's comparison); same statistics and anchors as above:", ""] + task_table(ablations) + [""]
    return lines


def across_tasks_text(agg: Aggregate, protocol: str, img_dir: Path, img_rel: str) -> list[str]:
    """The across-task part of a protocol's section (and its two plots)."""
    seeds = ("every entry's seeds" if not agg.dropped else
             f"the first {agg.n} seed(s) of each entry; left out: " + "; ".join(
                 f"{task_label(t)} {METHODS[m].label} seed(s) {', '.join(map(str, s))}"
                 for (t, m), s in sorted(agg.dropped.items())))
    lines = [f"Tasks: {', '.join(task_label(t) for t in agg.tasks)}; methods: "
             f"{', '.join(METHODS[m].label for m in agg.methods)}; {agg.n} run(s) per task and method ({seeds})."]
    for m, ts in agg.left_out.items():
        lines.append(f"Left out: {METHODS[m].label} (only on {', '.join(task_label(t) for t in ts) or 'no task'}).")
    for m, few in agg.short.items():
        lines.append(f"Left out: {METHODS[m].label} (missing on a task in progress, and fewer than {agg.threshold} "
                     "seeds on " + ", ".join(f"{task_label(t)} ({k})" for t, k in few.items()) + ").")
    if agg.in_progress:
        lines.append("In progress, left out until every entry has "
                     f"{agg.threshold} seeds: " + ", ".join(
                         f"{task_label(t)} ({k} seed(s) in its smallest entry)" for t, k in agg.in_progress.items())
                     + ".")
    if agg.tasks_without_norm:
        lines.append(f"Without a normalized score (no untrained or demonstration anchor): "
                     f"{', '.join(task_label(t) for t in agg.tasks_without_norm)}.")
    lines += ["", H_IQM, "|" + "---|" * 4]
    for m in agg.methods:
        point, ci = agg.iqm[m]
        lines.append(f"| {METHODS[m].label} | {agg.n} × {len(agg.tasks)} | {norm_fmt(point)} | "
                     f"{ci_text(ci, norm_fmt)} |")
    if agg.poi:
        lines += ["", "P(FM-IRL > baseline): the probability that a run of FM-IRL scores above a run of the "
                  "baseline on a task drawn at random (ties count half); separated where its CI excludes 0.5, "
                  "and where the IQM difference's CI excludes 0:", "", H_POI, "|" + "---|" * 7]
        for b, (p, p_ci) in agg.poi.items():
            d, d_ci = agg.iqm_diff[b]
            lines.append(f"| {METHODS[b].label} | {norm_fmt(p)} | {ci_text(p_ci, norm_fmt)} | "
                         f"{null_verdict(p_ci, 0.5)} | {norm_fmt(d)} | {ci_text(d_ci, norm_fmt)} | "
                         f"{null_verdict(d_ci, 0.0)} |")
    elif FMIRL not in agg.methods:
        lines += ["", "FM-IRL is not on every task: no probability of improvement."]
    iqm_png, profile_png = plot_iqm(agg, protocol, img_dir / f"report_iqm_{protocol}.png"), plot_profiles(
        agg, protocol, img_dir / f"report_profile_{protocol}.png")
    return lines + ["", f"![IQM, protocol={protocol}]({img_rel}/{iqm_png.name})",
                    f"![performance profiles, protocol={protocol}]({img_rel}/{profile_png.name})", ""]


def marked(text: str, start: str, end: str) -> str | None:
    """The part of ``text`` from ``start`` to ``end``, markers included (``None`` without both)."""
    if start not in text or end not in text:
        return None
    return start + text.split(start, 1)[1].split(end, 1)[0] + end


def display_path(path: Path) -> str:
    """``path`` relative to the repository where it lies inside it (no machine paths in docs)."""
    path = Path(os.path.abspath(path))
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def report_section(rows: list[dict], img_dir: Path, img_rel: str, command: str) -> str:
    """The whole section, computed from ``rows`` (results.json's) alone."""
    used = report_rows(rows)
    entries = entries_of(rows)
    others = sorted({e.method for e in entries if e.method not in STANDARD})
    lines = [START, "## Statistics over seeds and tasks (`benchmarks/report.py`)", "",
             "Produced by (from results.json alone; `learning.py aggregate` reruns it):", "", "```", command, "```", "",
             f"From the {len(used)} current final rows of `docs/results.json` (sha1 `{rows_digest(used)}` of those "
             f"rows): per protocol, task and method the entry of the learning table, the standard methods "
             f"({', '.join(METHODS[m].label for m in STANDARD)}) in the tables and the across-task statistics; "
             + (f"the others ({', '.join(f'`{m}`' for m in others)}) in a per-task table of their own. "
                if others else "no other method has current rows. ")
             + "Protocols are never pooled.", "",
             "- 95 % CI over seeds: Student t, mean ± t(0.975, n−1)·s/√n (s: sample std); one seed: no CI. Not "
             "clipped to the metric's range: a success rate's interval may pass 0 or 1.",
             "- Normalized score: (score − U) / (D − U) per task and protocol, U the mean untrained-student "
             "evaluation of the task's RL runs (recorded `untrained_score`; rows recorded before it: the eval "
             "curve at frame 0; FP and DP have no untrained student and use the task's U), D the demonstrations' "
             "score (the runs' `demo_score`: the mean of the episodes each run trained on; where no run of the task "
             "records that, the whole set's mean; before `demo_score`: the set's metadata.json).",
             "- Across tasks: tasks with a normalized score and the standard methods present on all of them, "
             f"leaving out a task in progress (an entry with fewer than min({CLAIM_SEEDS}, the most any task's "
             "smallest entry has) seeds); "
             "each entry's first n seeds in seed order, n the fewest seeds of any entry (rliable needs equal "
             f"runs per task), listed where seeds are left out; IQM and P(improvement) with stratified-bootstrap "
             f"95 % CIs (rliable, percentile, {BOOTSTRAP_REPS} replicates, `np.random.seed({BOOTSTRAP_SEED})` "
             "before each estimate).",
             "- Separated: per task, FM-IRL's CI does not overlap that of the best other standard method; across "
             "tasks, the CI of P(FM-IRL > baseline) excludes 0.5, that of the IQM difference excludes 0.", ""]
    for protocol in PROTOCOLS:
        lines += protocol_section(protocol, [e for e in entries if e.protocol == protocol], img_dir, img_rel)
    lines.append(END)
    return "\n".join(lines)


def write_report(json_path: Path, md_path: Path, img_dir: Path, command: str = "python benchmarks/report.py",
                 readme: Path | None = None) -> str:
    """Compute the section from ``json_path``, write it into ``md_path``; return it. The embedded
    default's table is rewritten too where ``md_path`` has its markers, and its summary where
    ``readme`` has its own: both sit inside hand-written text, so a file without them gets none
    appended."""
    rows = json.loads(json_path.read_text()) if json_path.exists() else []
    img_rel = Path(os.path.relpath(img_dir, md_path.parent)).as_posix()
    section = report_section(rows, img_dir, img_rel, command)
    write_section(md_path, section, START, END)
    if embedded_section_of(md_path.read_text()) is not None:
        write_section(md_path, embedded_section(rows), EMBEDDED_START, EMBEDDED_END)
    if has_summary(readme):
        write_section(readme, summary_section(rows), SUMMARY_START, SUMMARY_END)
    return section


# ---------------------------------------------------------------------------------- the embedded default
EMBEDDED_START, EMBEDDED_END = "<!-- embedded-default:start -->", "<!-- embedded-default:end -->"
H_EMBEDDED = "| method | per seed | mean ± std (n) | 95 % CI |"
EMBEDDED_TASK, EMBEDDED_FRAMES = "hopper", 204800


@dataclasses.dataclass(frozen=True)
class Comparison:
    """One method of the comparison behind the embedded default: the ``--extra`` overrides its grid
    cells ran with, and its label in the table, where ``{dotted.key}`` stands for that key's value
    in the config those overrides compose to (the label's numbers are then the runs' settings)."""

    overrides: tuple[str, ...]
    label: str


_SUBSET = ("demos.num_episodes=4", "demos.subsample=20", "eval.final_episodes=50")
_REWARD = ("reward.offset=2", "reward.logit_clip=2")
# The grid commands of docs/results.md's section "The embedded default": `learning.py run --tasks
# hopper --frames 204800 --extra ...` with these overrides (FP has no reward section; its
# interval of 15,000 steps evaluates once, at the end). `task=hopper_200_pairs` composes to the same
# config as each of them beyond its task section and how a run is measured (tests/benchmarks/test_report.py::
# test_the_comparison_the_table_selects_is_what_the_embedded_default_trains),
# so the rows carrying the fingerprint these overrides compose to are runs of what
# `python recipes/fmirl_ppo.py` trains. Derived, not typed in: a recipe change that alters what the
# comparison's command would train changes the fingerprint, and the table then names no row.
EMBEDDED_COMPARISON: dict[str, Comparison] = {
    "fmirl": Comparison((*_SUBSET, *_REWARD), "FM-IRL (β = {fm.coeff}, the default)"),
    "gail": Comparison((*_SUBSET, *_REWARD), "GAIL"),
    "drail": Comparison((*_SUBSET, *_REWARD), "DRAIL"),
    "fp": Comparison((*_SUBSET, "eval.interval_steps=15000"),
                     "FP (behaviour cloning, {train.steps} steps; `python recipes/bc.py`)"),
    "fmirl_beta0": Comparison((*_SUBSET, *_REWARD), "FM-IRL β = {fm.coeff} (no regularizer)"),
    "survival": Comparison((*_SUBSET, *_REWARD),
                           "survival bonus (control: constant reward {reward.offset}, no discriminator)"),
}


def embedded_budget(method: str) -> str:
    """The grid cell's budget part of ``method`` in the comparison (BC: its default steps)."""
    return budget_name(METHODS[method], EMBEDDED_FRAMES, None)


def embedded_fingerprint(method: str) -> str | None:
    """The settings fingerprint the comparison's runs of ``method`` record: ``learning.py``'s, of the
    config its grid cell composes to with today's recipes; ``None`` where it does not compose."""
    spec = EMBEDDED_COMPARISON[method]
    return default_fingerprint(EMBEDDED_TASK, method, embedded_budget(method), spec.overrides)


def embedded_label(method: str) -> str:
    """:attr:`Comparison.label` with each ``{dotted.key}`` replaced by its composed value."""
    from omegaconf import OmegaConf

    spec = EMBEDDED_COMPARISON[method]
    cfg = default_config(EMBEDDED_TASK, method, embedded_budget(method), spec.overrides)
    if cfg is None:
        return METHODS[method].label
    cfg.pop("__choices__")
    composed = OmegaConf.create(cfg)
    return re.sub(r"\{([\w.]+)\}", lambda m: f"{OmegaConf.select(composed, m.group(1)):,g}", spec.label)


def embedded_row(rows: list[dict], method: str) -> dict | None:
    """The final row of ``method``'s entry in the comparison: its task, budget and settings
    fingerprint; ``None`` where results.json has none. The settings must be equal, not equal up to
    :func:`grid_settings.with_env_entries`' ``+env`` suffix: such runs were built with another env than
    the default builds today."""
    settings = embedded_fingerprint(method)
    found = [r for r in rows if r.get("kind", "final") in (None, "final") and r.get("runs")
             and r.get("task") == EMBEDDED_TASK and r.get("method") == method
             and r.get("budget_name") == embedded_budget(method) and settings is not None
             and r.get("settings") == settings]
    if len(found) > 1:  # learning.py merges the rows of one entry into one: the file was edited by hand
        raise ValueError(f"results.json has {len(found)} final rows of {EMBEDDED_TASK}/{method} with settings "
                         f"{settings}: one entry, one row")
    return found[0] if found else None


def embedded_section(rows: list[dict]) -> str:
    """The embedded default's table, between its markers, from ``rows`` (results.json's) alone."""
    lines, fingerprints = [EMBEDDED_START], []
    table = [H_EMBEDDED, "|" + "---|" * 4]
    for method in EMBEDDED_COMPARISON:
        fingerprints.append(f"{METHODS[method].label} `{embedded_fingerprint(method) or '—'}`")
        row = embedded_row(rows, method)
        if row is None:
            table.append(f"| {embedded_label(method)} | no row of results.json has these settings | — | — |")
            continue
        runs = sorted(row["runs"], key=lambda r: r["seed"])
        scores = [float(r["score"]) for r in runs]
        f, (mean, std) = formatter(row["metric"]), mean_std(scores)
        per_seed = ", ".join(f"s{r['seed']}: {f(score)}" for r, score in zip(runs, scores))
        table.append(f"| {embedded_label(method)} | {per_seed} | **{f(mean)} ± {f(std)}** (n={len(runs)}) | "
                     f"{ci_text(t_interval(scores), f)} |")
    lines += [f"Generated by `python benchmarks/report.py` from the final rows of `docs/results.json` with task "
              f"`{EMBEDDED_TASK}` and the settings fingerprint that the comparison's overrides compose to "
              f"(`EMBEDDED_COMPARISON` in `benchmarks/report.py`): {', '.join(fingerprints)}. Mean ± population "
              "std over the seeds; 95 % CI: Student t over the seeds (`t_interval`), none for one seed.", "",
              *table, "", EMBEDDED_END]  # the blank line: the end marker is no table row
    return "\n".join(lines)


def embedded_section_of(md_text: str) -> str | None:
    """The embedded default's section of a results.md text (``None`` when it has none)."""
    return marked(md_text, EMBEDDED_START, EMBEDDED_END)


def embedded_check(md_text: str, rows: list[dict]) -> list[str]:
    """Every problem (empty: none) with the embedded default's section of ``md_text`` as a record
    of ``rows``: missing, not what :func:`embedded_section` writes from them, a method of the
    comparison without a row, or a number that numpy and scipy, recomputing it on their own from
    the selected row's runs, do not give at its printed precision (a wrong statistic in the
    renderer passes the first test, not this one)."""
    from scipy import stats

    section = embedded_section_of(md_text)
    if section is None:
        return [f"no embedded-default section ({EMBEDDED_START} ... {EMBEDDED_END})"]
    problems = []
    if section != embedded_section(rows):
        problems.append("the embedded default's table is not what results.json's rows give (rerun "
                        "python benchmarks/report.py)")
    lines = [line for line in section.splitlines() if line.startswith("|") and line != H_EMBEDDED
             and not line.startswith("|---")]
    if len(lines) != len(EMBEDDED_COMPARISON):
        problems.append(f"the embedded default's table has {len(lines)} rows, the comparison "
                        f"{len(EMBEDDED_COMPARISON)} methods")
    for method, line in zip(EMBEDDED_COMPARISON, lines):
        row = embedded_row(rows, method)
        if row is None:
            problems.append(f"{method}: no final row of results.json has the comparison's settings "
                            f"{embedded_fingerprint(method)}")
            continue
        runs = sorted(row["runs"], key=lambda r: r["seed"])
        scores = np.array([float(r["score"]) for r in runs])
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        per_seed, spread, ci_cell = (cells + ["", "", ""])[1:4]
        printed = re.findall(r"s(\d+): (-?[\d.]+)", per_seed)
        if [int(seed) for seed, _ in printed] != [r["seed"] for r in runs] or not all(
                _derivable(value, [score]) for (_, value), score in zip(printed, scores)):
            problems.append(f"{line!r}: the per-seed scores are not the {method} row's runs")
        m = re.fullmatch(r"\*\*(-?[\d.]+) ± ([\d.]+)\*\* \(n=(\d+)\)", spread)
        if not m or not _derivable(m[1], [float(np.mean(scores))]) or not _derivable(
                m[2], [float(np.std(scores))]) or int(m[3]) != len(scores):
            problems.append(f"{line!r}: mean ± std (n) is not that of the {method} row's runs")
        if len(scores) < 2:
            ci_ok = ci_cell == "no CI (n=1)"
        else:
            sem = float(stats.sem(scores))
            want = ([float(np.mean(scores))] * 2 if sem == 0 else  # scipy's interval of a zero scale is nan
                    list(stats.t.interval(CONFIDENCE, len(scores) - 1, loc=np.mean(scores), scale=sem)))
            tokens = NUMBER.findall(ci_cell)
            ci_ok = len(tokens) == 2 and all(_derivable(t, [w]) for t, w in zip(tokens, want))
        if not ci_ok:
            problems.append(f"{line!r}: the 95 % CI is not the Student-t interval of the {method} row's runs")
    return problems


# ---------------------------------------------------------------------------------- the README's summary
SUMMARY_START = "<!-- embedded-default-summary:start -->"
SUMMARY_END = "<!-- embedded-default-summary:end -->"
H_SUMMARY = "| method | mean | 95 % CI |"
# The paper's methods of the comparison, labelled for a reader who has not met FP yet; the controls
# (β = 0, survival) answer a question of docs/results.md's and stay in its table.
SUMMARY_LABELS = {"fmirl": "FM-IRL", "gail": "GAIL", "drail": "DRAIL",
                  "fp": "behaviour cloning (`python recipes/bc.py`)"}


def whole(value: float) -> str:
    """A return as the README prints it: a whole number with thousands separators."""
    return f"{value:,.0f}"


def summary_section(rows: list[dict]) -> str:
    """The README's table, between its markers: mean and 95 % CI of each method of
    :data:`SUMMARY_LABELS` over the runs of the row :func:`embedded_row` selects for it, the
    numbers of docs/results.md's table (which :func:`embedded_check` recomputes) rounded."""
    table = [SUMMARY_START, H_SUMMARY, "|" + "---|" * 3]
    for method, label in SUMMARY_LABELS.items():
        row = embedded_row(rows, method)
        if row is None:
            table.append(f"| {label} | no row of results.json has these settings | — |")
            continue
        scores = [float(r["score"]) for r in row["runs"]]
        table.append(f"| {label} | {whole(mean_std(scores)[0])} | {ci_text(t_interval(scores), whole)} |")
    return "\n".join([*table, "", SUMMARY_END])  # the blank line: the end marker is no table row


def summary_check(readme_text: str, rows: list[dict]) -> list[str]:
    """Every problem (empty: none) with the README's summary: missing (the README must carry it) or
    not what :func:`summary_section` writes from ``rows``."""
    section = marked(readme_text, SUMMARY_START, SUMMARY_END)
    if section is None:
        return [f"the README has no summary of the embedded default ({SUMMARY_START} ... {SUMMARY_END})"]
    return [] if section == summary_section(rows) else [
        "the README's summary of the embedded default is not what results.json's rows give (rerun "
        "python benchmarks/report.py)"]


def has_summary(readme: Path | None) -> bool:
    """Whether ``readme`` carries the summary's markers (a rewrite replaces what lies between them)."""
    return readme is not None and readme.exists() and marked(readme.read_text(), SUMMARY_START, SUMMARY_END) is not None


def embedded_required(md_path: Path) -> bool:
    """Whether ``md_path`` must carry the embedded default's table: the repository's
    docs/results.md does (its hand-written section holds the markers); another file (a scratch
    results.md of ``learning.py aggregate``, the tests') is checked only where it has them, as a
    rewrite fills only the markers it finds."""
    return md_path.resolve() == Path(build_parser().get_default("results_md")).resolve()


def readme_of(args: argparse.Namespace) -> Path | None:
    """``--readme``; without it the repository's README.md, whose summary is of docs/results.json's
    rows, where ``--results-json`` is that file: a report of other rows (``learning.py aggregate``
    into a scratch file, the tests) leaves the README alone."""
    if args.readme:
        return Path(args.readme)
    default_json = Path(build_parser().get_default("results_json"))
    return ROOT / "README.md" if Path(args.results_json).resolve() == default_json.resolve() else None


# ---------------------------------------------------------------------------------- traceability
NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?")


def section_of(md_text: str) -> str | None:
    """The report section of a results.md text (``None`` when it has none)."""
    return marked(md_text, START, END)


def _derivable(token: str, candidates: Sequence[float]) -> bool:
    """Whether a printed number is one of ``candidates`` at its printed precision."""
    decimals = len(token.split(".")[1]) if "." in token else 0
    tol = 0.5 * 10.0 ** -decimals + 1e-9
    return any(abs(float(token) - c) <= tol for c in candidates if c is not None and math.isfinite(c))


def _expected(rows: list[dict]) -> dict[tuple, tuple[list[float], str | None]]:
    """Every table row the section should hold, recomputed from ``rows`` with scipy and rliable
    directly (deliberately none of the functions above: a check that shared them would pass a wrong
    statistic): key -> (the numbers its cells may hold, its verdict or None)."""
    from rliable import library as rly
    from rliable import metrics
    from scipy import stats

    from torchrl_fmirl.data import load_metadata

    def ci(values):
        if len(values) < 2:
            return []
        if stats.sem(values) == 0:  # scipy's interval of a zero scale is nan
            return [float(np.mean(values))] * 2
        return list(stats.t.interval(CONFIDENCE, len(values) - 1, loc=np.mean(values), scale=stats.sem(values)))

    def boot(data, func):
        np.random.seed(BOOTSTRAP_SEED)
        _, cis = rly.get_interval_estimates({"k": data}, lambda *m: np.array([func(*m)]), reps=BOOTSTRAP_REPS)
        return [float(cis["k"][0, 0]), float(cis["k"][1, 0])]

    def verdict(lo_hi, null):
        if not lo_hi:
            return "no CI (one seed)"
        return "FM-IRL better" if lo_hi[0] > null else "FM-IRL worse" if lo_hi[1] < null else "not separated"

    used = [r for r in rows if r.get("kind", "final") in (None, "final") and r.get("current") is True
            and r.get("runs") and r.get("method") in METHODS]
    out: dict[tuple, tuple[list[float], str | None]] = {}
    for protocol in PROTOCOLS:
        mine = [r for r in used if (r.get("protocol") or ("paper" if any(
            "protocol=paper" in (c or "") for c in r.get("command") or []) else "ours")) == protocol]
        norm: dict[tuple[str, str], list[float] | None] = {}
        cis: dict[tuple[str, str], list[float]] = {}
        means: dict[tuple[str, str], float] = {}
        for task in {r["task"] for r in mine}:
            rows_t = [r for r in mine if r["task"] == task]
            u_vals, recorded = [], 0
            for r in rows_t:
                if METHODS[r["method"]].budget == "frames":
                    for run in r["runs"]:
                        if run.get("untrained_score") is not None:
                            u_vals.append(run["untrained_score"])
                            recorded += 1
                        elif any(p[0] == 0 for p in run.get("curve") or []):
                            u_vals.append(next(p[1] for p in run["curve"] if p[0] == 0))
            d_runs = [run for r in rows_t for run in r["runs"] if run.get("demo_score") is not None]
            d_vals = ([run["demo_score"] for run in d_runs if run.get("demo_anchor") == "subset"]
                      or [run["demo_score"] for run in d_runs])
            u = float(np.mean(u_vals)) if u_vals else None
            d = float(np.mean(d_vals)) if d_vals else load_metadata(task).get(f"{rows_t[0]['metric']}_mean")
            out[("anchor", protocol, task)] = ([u, d, len(u_vals), recorded, len(u_vals) - recorded], None)
            for r in rows_t:
                runs = sorted(r["runs"], key=lambda x: x["seed"])
                scores = [x["score"] for x in runs]
                key = (task, r["method"])
                means[key], cis[key] = float(np.mean(scores)), ci(scores)
                ok = u is not None and d is not None and d != u
                norm[key] = [(s - u) / (d - u) for s in scores] if ok else None
                n_scores = norm[key] or []
                out[("task", protocol, task, r["method"])] = (
                    [len(scores), *[x["seed"] for x in runs], means[key], *cis[key],
                     *([np.mean(n_scores), *ci(n_scores)] if n_scores else [])], None)
                last = [float(np.mean([p[1] for p in x["curve"][-LAST_EVALUATIONS:]])) for x in runs
                        if len(x.get("curve") or []) >= LAST_EVALUATIONS]
                if r["method"] in STANDARD and runs and len(last) == len(runs):
                    out[("endpoint", protocol, task, r["method"])] = (
                        [len(scores), means[key], *cis[key], float(np.mean(last)), *ci(last)], None)
        for task in {t for t, _ in means}:
            base = [(means[k], k) for k in means if k[0] == task and k[1] in STANDARD and k[1] != FMIRL]
            if (task, FMIRL) in means and base:  # the best mean; a tie: the first in STANDARD's order
                b = min((k for mean, k in base if mean == max(base)[0]), key=lambda k: STANDARD.index(k[1]))
                f, g = cis[(task, FMIRL)], cis[b]
                v = ("no CI (one seed)" if not f or not g else "not separated (CIs overlap)"
                     if f[0] <= g[1] and g[0] <= f[1] else "FM-IRL above" if f[0] > g[1] else "FM-IRL below")
                out[("separation", protocol, task)] = ([*f, *g], f"{METHODS[b[1]].label}|{v}")
        std = {k: v for k, v in norm.items() if k[1] in STANDARD}
        tasks = [t for t in task_order({t for t, _ in std}) if all(v is not None for k, v in std.items() if k[0] == t)]
        # a grid in progress waits: counted over the methods on every such task; a method missing on
        # a task in progress joins only with that many seeds on every other one
        counted = [m for m in STANDARD if all((t, m) in std for t in tasks)]
        if not tasks or not counted:
            continue
        smallest = {t: min(len(std[(t, m)]) for m in counted) for t in tasks}
        needed = min(CLAIM_SEEDS, max(smallest.values()))
        waiting = [t for t in tasks if smallest[t] < needed]
        tasks = [t for t in tasks if t not in waiting]
        methods = [m for m in STANDARD if tasks and all((t, m) in std for t in tasks) and (
            all((t, m) in std for t in waiting) or all(len(std[(t, m)]) >= needed for t in tasks))]
        if not methods:
            continue
        n = min(len(std[(t, m)]) for t in tasks for m in methods)
        mats = {m: np.array([[std[(t, m)][i] for t in tasks] for i in range(n)]) for m in methods}
        for m in methods:
            lo_hi = boot(mats[m], metrics.aggregate_iqm) if n > 1 else []
            out[("iqm", protocol, m)] = ([n, len(tasks), float(metrics.aggregate_iqm(mats[m])), *lo_hi], None)
        if FMIRL in methods:
            def pairwise(x, y):
                return float(np.mean((np.sign(x[:, None, :] - y[None, :, :]) + 1) / 2, axis=(0, 1)).mean())

            def diff(x, y):
                return float(stats.trim_mean(x, 0.25, axis=None) - stats.trim_mean(y, 0.25, axis=None))

            for b in methods:
                if b == FMIRL:
                    continue
                x, y = mats[FMIRL], mats[b]
                p_ci = boot([x, y], pairwise) if n > 1 else []
                d_ci = boot([x, y], diff) if n > 1 else []
                out[("poi", protocol, b)] = ([float(metrics.probability_of_improvement(x, y)), *p_ci, diff(x, y),
                                              *d_ci], f"{verdict(p_ci, 0.5)}|{verdict(d_ci, 0.0)}")
    return out


def trace_check(section: str, rows: list[dict]) -> list[str]:
    """Every problem (empty: none) with ``section`` (the report's markdown) as a record of
    ``rows`` (results.json's): a table number that no statistic of its row's entry recomputed from
    the rows yields at its printed precision, a verdict that does not follow from them, a table
    row of no current entry, an expected row missing, a stale digest."""
    expected = _expected(rows)
    tasks = {task_label(t): t for t in {r.get("task") for r in rows if r.get("task")}}
    methods = {m.label: key for key, m in METHODS.items()}
    problems, seen = [], set()
    digest = re.search(r"sha1 `([0-9a-f]+)`", section)
    if not digest or digest.group(1) != rows_digest(report_rows(rows)):
        problems.append("the section's rows digest is not that of results.json's current final rows (stale section)")
    protocol, header, lines = None, None, section.splitlines()
    for i, line in enumerate(lines):
        m = re.match(r"### Protocol `(\w+)`", line)
        if m:
            protocol, header = m.group(1), None
            continue
        if not line.startswith("|"):
            header = None
            continue
        if i + 1 < len(lines) and lines[i + 1].startswith("|---"):
            header = line
            continue
        if line.startswith("|---") or header is None:
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        try:
            key, numeric, verdict = _row_key(header, cells, protocol, tasks, methods)
        except KeyError as err:
            problems.append(f"{line!r}: names no current entry ({err})")
            continue
        if key is None:
            continue
        seen.add(key)
        if key not in expected:
            problems.append(f"{line!r}: no current row of results.json gives this entry {key}")
            continue
        numbers, want = expected[key]
        for cell in numeric:
            for token in NUMBER.findall(re.sub(r"no CI \(n=\d+\)", "", cell)):  # "n=1" is a label, not a statistic
                if not _derivable(token, numbers):
                    problems.append(f"{line!r}: {token} is no statistic of {key} recomputed from results.json")
        if want is not None and verdict != want:
            problems.append(f"{line!r}: verdict {verdict!r}, the rows give {want!r}")
    problems += [f"missing from the section: {key}" for key in expected if key not in seen]
    return problems


def _row_key(header: str, cells: list[str], protocol: str | None, tasks: dict[str, str],
             methods: dict[str, str]) -> tuple[tuple | None, list[str], str | None]:
    """(the expected-row key, the cells holding numbers, the verdict) of one table row."""
    if header == H_ANCHORS:
        return ("anchor", protocol, tasks[cells[0]]), [cells[2], cells[3], cells[4]], None
    if header == H_TASKS:
        return ("task", protocol, tasks[cells[0]], methods[cells[1]]), cells[2:], None
    if header == H_SEPARATION:
        return ("separation", protocol, tasks[cells[0]]), [cells[1], cells[3]], f"{cells[2]}|{cells[4]}"
    if header == H_IQM:
        return ("iqm", protocol, methods[cells[0]]), cells[1:], None
    if header == H_ENDPOINT:
        return ("endpoint", protocol, tasks[cells[0]], methods[cells[1]]), cells[2:], None
    if header == H_POI:
        return ("poi", protocol, methods[cells[0]]), [cells[1], cells[2], cells[4], cells[5]], f"{cells[3]}|{cells[6]}"
    return None, [], None


# ---------------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results-json", default=str(ROOT / "docs" / "results.json"))
    p.add_argument("--results-md", default=str(ROOT / "docs" / "results.md"))
    p.add_argument("--img-dir", default=str(ROOT / "docs" / "img"))
    p.add_argument("--readme", help="the file with the embedded default's summary (default: README.md, where "
                                    "--results-json is docs/results.json; no README for other rows)")
    p.add_argument("--check", action="store_true",
                   help="write nothing: exit 1 unless the sections of --results-md (the embedded default's "
                        "where it has its markers; docs/results.md must) and the README's summary trace to "
                        "--results-json")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    json_path, md_path, img_dir = Path(args.results_json), Path(args.results_md), Path(args.img_dir)
    readme = readme_of(args)
    if args.check:
        md_text = md_path.read_text() if md_path.exists() else ""
        section = section_of(md_text)
        rows = json.loads(json_path.read_text()) if json_path.exists() else []
        problems = ["no report section"] if section is None else trace_check(section, rows)
        embedded = embedded_required(md_path) or embedded_section_of(md_text) is not None
        if embedded:
            problems += embedded_check(md_text, rows)
        if readme is not None:
            problems += summary_check(readme.read_text() if readme.exists() else "", rows)
        print("\n".join(problems) or f"{display_path(md_path)}: every number of the report"
              + (" and of the embedded default's table" if embedded else "") + f" traces to {display_path(json_path)}"
              + (f", and so does {display_path(readme)}'s summary" if readme is not None else ""))
        return 1 if problems else 0
    defaults = build_parser().parse_args([])
    command = " ".join(["python benchmarks/report.py"] + [
        f"--{name.replace('_', '-')} {display_path(Path(getattr(args, name)))}"
        for name in ("results_json", "results_md", "img_dir")
        if Path(getattr(args, name)).resolve() != Path(getattr(defaults, name)).resolve()])
    section = write_report(json_path, md_path, img_dir, command, readme)
    for line in section.splitlines():
        if line.startswith(("Tasks:", "Left out:", "Without a normalized")) or line.startswith("### "):
            print(line)
    print(f"statistics: {display_path(md_path)} (section {START} ... {END}), plots in {display_path(img_dir)}")
    if embedded_section_of(md_path.read_text()) is not None:
        print(f"the embedded default's table: {display_path(md_path)} (section {EMBEDDED_START} ... {EMBEDDED_END})")
    if has_summary(readme):
        print(f"its summary: {display_path(readme)} (section {SUMMARY_START} ... {SUMMARY_END})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
