"""benchmarks/suboptimal.py: per expert ID its demonstrations and a learning grid; the aggregate
table and rows, kept out of the learning table (their demonstrations are not the shipped set)."""
import json
from pathlib import Path

from conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[2]


study = load_benchmark("suboptimal")
learning = load_benchmark("learning")
grid_run = load_benchmark("grid_run", name="grid_run")  # the one copy learning.py imports


def fake_cell(out: Path, method: str, seed: int, score: float, demos: str, frames: int = 1000) -> None:
    run_dir = out / "walker2d" / method / f"frames{frames}" / f"seed{seed}"
    (run_dir / "hydra").mkdir(parents=True)
    (run_dir / "hydra" / "config.yaml").write_text(f"seed: {seed}\ndemos:\n  name: {demos}\n")
    summary = {"metric": "return", "seed": seed, "frames": frames, "final": {"eval/return_mean": score},
               "command": f"python recipes/fmirl_ppo.py seed={seed}"}
    history = [{"frames": 0, "eval/return_mean": 0.0}, {"frames": frames, "eval/return_mean": score}]
    (run_dir / "metrics.json").write_text(json.dumps({"summary": summary, "history": history}))
    (run_dir / "cell.json").write_text(json.dumps({"attempts": [{"date": "2026-12-17", "commit": "abc1234"}]}))


def fake_subprocess(monkeypatch) -> list[list[str]]:
    """Record the study's subprocess commands instead of running them; a ``collect_demos.py``
    call leaves a demonstration set behind as the real one would."""
    calls = []

    def fake_run(cmd, check=False):
        calls.append(cmd)
        if "--output" in cmd:
            out = Path(cmd[cmd.index("--output") + 1])
            out.mkdir(parents=True)
            (out / "metadata.json").write_text("{}")

        class Done:
            returncode = 0
        return Done()

    monkeypatch.setattr(study.subprocess, "run", fake_run)
    return calls


def test_run_collects_each_ids_demonstrations_once_and_runs_its_grid(tmp_path, monkeypatch):
    calls = fake_subprocess(monkeypatch)
    args = ["run", "--ids", "2", "4", "--seeds", "0", "--frames", "5000", "--out", str(tmp_path), "--extra", "x=1"]
    assert study.main(args) == 0
    collect = [c for c in calls if "collect_demos.py" in c[1]]
    grids = [c for c in calls if "learning.py" in c[1]]
    assert [c[c.index("--expert") + 1] for c in collect] == ["sac_id2", "sac_id4"]
    assert [c[c.index("--out") + 1] for c in grids] == [str(tmp_path / "id2"), str(tmp_path / "id4")]
    demos = str((tmp_path / "demos" / "walker2d_id4").resolve())
    assert grids[1][-2:] == [f"demos.name={demos}", "x=1"] and grids[1][grids[1].index("--frames") + 1] == "5000"
    calls.clear()
    assert study.main(args) == 0  # the sets exist now: reused, only the grids run (they resume themselves)
    assert all("learning.py" in c[1] for c in calls) and len(calls) == 2


def test_run_names_a_demonstration_folder_inside_the_checkout_by_its_relative_path(tmp_path, monkeypatch):
    # the recorded command must rerun on another machine: no absolute path of this checkout in it
    calls = fake_subprocess(monkeypatch)
    monkeypatch.setattr(grid_run, "ROOT", tmp_path.resolve())  # where the grid makes its paths relative
    monkeypatch.chdir(tmp_path)
    assert study.main(["run", "--ids", "2", "--seeds", "0", "--out", "runs/subopt"]) == 0
    grid = next(c for c in calls if "learning.py" in c[1])
    assert grid[grid.index("--extra") + 1] == "demos.name=runs/subopt/demos/walker2d_id2"

def test_aggregate_tables_each_id_and_stays_out_of_the_learning_table(tmp_path):
    out, docs = tmp_path / "study", tmp_path / "docs"
    for k, demo_return in ((1, 265.0), (3, 2662.0)):
        meta = out / "demos" / f"walker2d_id{k}"
        meta.mkdir(parents=True)
        (meta / "metadata.json").write_text(json.dumps({"return_mean": demo_return, "return_std": 10.0}))
        for seed, score in ((0, 100.0 * k), (1, 300.0 * k)):
            fake_cell(out / f"id{k}", "fmirl", seed, score, str(meta))
        fake_cell(out / f"id{k}", "gail", 0, 50.0 * k, str(meta))
    md, js = docs / "results.md", docs / "results.json"
    assert study.main(["aggregate", "--out", str(out), "--results-md", str(md), "--results-json", str(js)]) == 0
    table = md.read_text().split(study.START)[1].split(study.END)[0]
    assert "| expert ID | demonstrations' return | GAIL | FM-IRL |" in table  # the learning table's method order
    assert "| 1 | 265 ± 10 | 50.0 ± 0.0 (n=1) | 200.0 ± 100.0 (n=2) |" in table
    assert "| 3 | 2,662 ± 10 | 150.0 ± 0.0 (n=1) | 600.0 ± 300.0 (n=2) |" in table
    rows = json.loads(js.read_text())
    assert {(r["expert_id"], r["method"]) for r in rows} == {(1, "fmirl"), (1, "gail"), (3, "fmirl"), (3, "gail")}
    assert all(r["kind"] == "suboptimal" and len(r["runs"]) == len(r["seeds"]) for r in rows)
    # each row names the command of each of its runs, in seed order (a number in the docs traces to it)
    fm1 = next(r for r in rows if (r["expert_id"], r["method"]) == (1, "fmirl"))
    assert fm1["command"] == ["python recipes/fmirl_ppo.py seed=0", "python recipes/fmirl_ppo.py seed=1"]
    # a later learning-grid aggregate must not pool the study's runs into the Walker2d row
    grid = tmp_path / "grid"
    fake_cell(grid, "fmirl", 0, 4000.0, "walker2d")
    assert learning.main(["aggregate", "--out", str(grid), "--results-md", str(md), "--img-dir", str(docs / "img"),
                          "--results-json", str(js)]) == 0
    walker = [r for r in json.loads(js.read_text()) if r.get("kind", "final") == "final"]
    assert len(walker) == 1 and walker[0]["seeds"] == [0] and walker[0]["mean"] == 4000.0
    assert study.START in md.read_text()  # the study's section survives the grid's rewrite


def test_aggregate_pools_the_recorded_runs_of_an_earlier_session(tmp_path):
    """A study spread over sessions: the first session's run folders are gone when the second
    aggregates, and its demonstrations lay elsewhere; the seeds still pool per ID."""
    md, js = tmp_path / "docs" / "results.md", tmp_path / "docs" / "results.json"

    def session(out: Path, seed: int, score: float) -> None:
        meta = out / "demos" / "walker2d_id2"
        meta.mkdir(parents=True)
        (meta / "metadata.json").write_text(json.dumps({"return_mean": 1966.0, "return_std": 5.0}))
        fake_cell(out / "id2", "fmirl", seed, score, str(meta.resolve()))
        assert study.main(["aggregate", "--out", str(out), "--results-md", str(md), "--results-json", str(js)]) == 0

    session(tmp_path / "monday", 0, 1000.0)
    session(tmp_path / "tuesday", 1, 2000.0)  # monday/ could be deleted: only results.json is read
    rows = json.loads(js.read_text())
    assert len(rows) == 1 and rows[0]["seeds"] == [0, 1] and rows[0]["mean"] == 1500.0
    assert "| 2 | 1,966 ± 5 | 1,500.0 ± 500.0 (n=2) |" in md.read_text()
    session(tmp_path / "wednesday", 1, 3000.0)  # seed 1 re-run: its record is replaced, not added
    rows = json.loads(js.read_text())
    assert len(rows) == 1 and [r["score"] for r in rows[0]["runs"]] == [1000.0, 3000.0]
    out = tmp_path / "monday"
    assert study.main(["aggregate", "--out", str(out), "--results-md", str(md), "--results-json", str(js),
                       "--only-out"]) == 0
    assert [r["seeds"] for r in json.loads(js.read_text())] == [[0]]
