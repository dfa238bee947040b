"""Smoke test of benchmarks/learning.py: a 2-method x 1-task x 2-seed grid at a tiny budget, its
aggregation (table, curves PNG, JSON rows) into a temporary docs folder, and resuming."""
import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "learning.py"
TINY = [  # conftest.TINY["fmirl_ppo"] in the runner's --extra form (a method: prefix scopes a key to a method; no
    # task=, the runner sets it), plus no teacher pre-training and short eval episodes
    "collector.frames_per_batch=256", "env.num_envs=2", "ppo.epochs=2", "ppo.num_minibatches=4",
    "ppo.hidden_sizes=[32,32]", "fmirl:discriminator.hidden_dim=32", "fmirl:discriminator.num_layers=2",
    "gail:discriminator.hidden_sizes=[32]",  # each kind's section has its own size keys
    "discriminator.updates_per_batch=2", "discriminator.batch_size=64", "fmirl:discriminator.pretrain_steps=0",
    "reward.num_samples=4", "fm.steps=4", "fm.num_generated=64", "fm.pool_size=256", "eval.episodes=1",
    "eval.final_episodes=1", "eval.interval_frames=256", "task.max_episode_steps=30", "logger.backend=",
]


learning = load_benchmark("learning")
# the module learning.py takes its settings from (the one copy it imports): patched where a test changes them
grid_settings = load_benchmark("grid_settings", name="grid_settings")


def grid(*args, timeout=240):
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow  # subprocess smoke
def test_grid_runs_aggregates_and_resumes(tmp_path):
    out, docs = tmp_path / "grid", tmp_path / "docs"
    run_args = ["run", "--tasks", "pointmaze", "--methods", "fmirl", "gail", "--seeds", "0", "1",
                "--frames", "256", "--out", str(out), "--extra", *TINY]
    proc = grid(*run_args)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    cells = sorted(out.glob("pointmaze/*/frames256/seed*/metrics.json"))
    assert len(cells) == 4
    log = (out / "grid.log").read_text()
    assert log.count(": fresh ->") == 4 and "0 failed" in log

    docs.mkdir()
    (docs / "results.md").write_text("# Measured results\n\n## Speed\n\nkeep me\n")
    agg = ["aggregate", "--out", str(out), "--results-md", str(docs / "results.md"), "--img-dir", str(docs / "img"),
           "--results-json", str(docs / "results.json")]
    assert learning.main(agg) == 0  # in-process: saves a python + matplotlib start-up
    md = (docs / "results.md").read_text()
    assert md.startswith("# Measured results\n\n## Speed\n\nkeep me\n")  # other sections untouched
    section = md.split("<!-- learning-table:start -->")[1].split("<!-- learning-table:end -->")[0]
    assert "| method | Maze2d (ours) | Maze2d (paper) |" in section
    assert "| FM-IRL |" in section and "0.8731 ± 0.0331" in section and "(n=2)" in section
    assert "| GAIL |" in section and "0.6902 ± 0.0826" in section
    assert "benchmarks/learning.py run --tasks pointmaze" in section  # the command that produced it
    # per entry: budget, commit, date and the settings fingerprint its seeds were pooled under
    entry = r"FM-IRL: 256 frames \(runs at `[0-9a-f]{7,}(\+dirty)?`, \d{4}-\d\d-\d\d, settings `[0-9a-f]{8}`\)"
    assert re.search(entry, section)
    png = docs / "img" / "learning_pointmaze.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = json.loads((docs / "results.json").read_text())
    assert ({(r["task"], r["method"], r["frames"]) for r in rows}
            == {("pointmaze", "fmirl", 256), ("pointmaze", "gail", 256)})
    for r in rows:
        assert r["seeds"] == [0, 1] and r["metric"] == "success" and 0.0 <= r["mean"] <= 1.0 and r["std"] >= 0.0
        assert len(r["command"]) == 2 and all("recipes/fmirl_ppo.py" in c for c in r["command"])
        assert r["commit"] and r["date"] and len(r["run_commits"]) == 1
        # each run keeps the grid command that ran it, for aggregates made after its folder is gone
        assert all(len(run["grid_commands"]) == 1 and "run --tasks pointmaze --methods fmirl gail" in
                   run["grid_commands"][0] for run in r["runs"])

    # equal-frames table: every run evaluated at 256 frames, and when it first scored >= 0
    assert learning.main([*agg, "--at-frames", "256", "--at-tasks", "pointmaze", "--reach", "0"]) == 0
    md = (docs / "results.md").read_text()
    assert "<!-- learning-table:start -->" in md  # both sections
    at = md.split("<!-- equal-frames:start -->")[1].split("<!-- equal-frames:end -->")[0]
    assert "| method | 256 frames | first frames with score ≥ 0 (per seed) |" in at and "| FM-IRL |" in at
    at_rows = [r for r in json.loads((docs / "results.json").read_text()) if r.get("kind") == "at_frames"]
    assert {(r["method"], r["frames"]) for r in at_rows} == {("fmirl", 256), ("gail", 256)}
    assert all(r["first_frames_reaching"] == {"0": 0, "1": 0} for r in at_rows)  # the evaluation before training
    rows = [r for r in json.loads((docs / "results.json").read_text()) if r.get("kind") != "at_frames"]
    (docs / "results.json").write_text(json.dumps(rows))

    # resume: only the cell whose metrics.json is gone runs again (from its final checkpoint)
    (out / "pointmaze" / "gail" / "frames256" / "seed1" / "metrics.json").unlink()
    proc = grid(*run_args)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout.count("skipped") == 3 and proc.stdout.count(": resume ->") == 1
    assert "gail seed1: resume" in proc.stdout
    assert (out / "pointmaze" / "gail" / "frames256" / "seed1" / "metrics.json").exists()

    # a second aggregation replaces the rows of the same (task, method, frames), keeps others
    extra = {"task": "hopper", "method": "fp", "frames": None, "mean": 1.0}
    (docs / "results.json").write_text(json.dumps(rows + [extra]))
    assert learning.main(agg) == 0
    rows2 = json.loads((docs / "results.json").read_text())
    assert len(rows2) == 3 and extra in rows2
    assert (docs / "results.md").read_text().count("<!-- learning-table:start -->") == 1

    # the run folders gone, the stored runs still name the grid command that produced them
    shutil.rmtree(out)
    out.mkdir()
    assert learning.main(agg) == 0
    section = (docs / "results.md").read_text().split("<!-- learning-table:start -->")[1]
    assert "benchmarks/learning.py run --tasks pointmaze --methods fmirl gail" in section.split("```")[1]


def test_a_runs_grid_commands_are_the_invocations_started_before_its_attempts():
    cmd = ["python", "benchmarks/learning.py", "run"]
    inv = [{"date": "2026-12-01T10:00:00+00:00", "argv": [*cmd, "--seeds", "0"]},
           {"date": "2026-12-01T12:00:00+00:00", "argv": [*cmd, "--seeds", "0", "1"]},
           {"date": "2026-12-02T09:00:00+00:00", "argv": [*cmd, "--out", "a b"]}]
    started_then_resumed = {"attempts": [{"date": "2026-12-01T11:00:00+00:00"}, {"date": "2026-12-01T13:00:00+00:00"},
                                         {"date": "2026-12-01T14:00:00+00:00"}]}
    assert learning.grid_commands(started_then_resumed, list(reversed(inv))) == [
        "python benchmarks/learning.py run --seeds 0", "python benchmarks/learning.py run --seeds 0 1"]
    assert learning.grid_commands({"attempts": [{"date": "2026-12-03T00:00:00+00:00"}]}, inv) == [
        "python benchmarks/learning.py run --out 'a b'"]  # quoted as a shell would need it
    before_any = {"attempts": [{"date": "2026-11-30T00:00:00+00:00"}]}
    assert learning.grid_commands(before_any, inv) == []  # run outside the runner
    assert learning.grid_commands({}, inv) == []
    # a sequential queue: the next invocation starts the second this attempt ends (its `date`)
    queue = [{"date": "2026-12-24T04:58:15+00:00", "argv": [*cmd, "--seeds", "1"]},
             {"date": "2026-12-24T05:16:44+00:00", "argv": [*cmd, "--seeds", "2"]}]
    ended_as_next_began = {"date": "2026-12-24T05:16:44+00:00", "minutes": 18.486}  # no `started`: older records
    assert learning.grid_commands({"attempts": [ended_as_next_began]}, queue) == [
        "python benchmarks/learning.py run --seeds 1"]
    assert learning.grid_commands({"attempts": [{**ended_as_next_began, "started": "2026-12-24T04:58:15+00:00"}]},
                                  queue) == ["python benchmarks/learning.py run --seeds 1"]
    # an invocation that does not name the cell never ran it, whatever its date
    cell = {"task": "fetch_pick", "method": "gail", "seed": 0,
            "attempts": [{"date": "2026-12-24T05:16:44+00:00", "minutes": 0.0}]}
    assert learning.grid_commands(cell, queue) == []
    assert learning.grid_commands({**cell, "seed": 1}, queue) == ["python benchmarks/learning.py run --seeds 1"]


def test_a_grid_invocation_covers_the_cells_it_names():
    argv = shlex.split("python benchmarks/learning.py run --tasks pointmaze hopper --methods fmirl gail "
                       "--seeds 0 2 --frames 1000000 --out runs/g --extra fm.coeff=0")
    assert learning.invocation_covers(argv, "hopper", "gail", 2)
    assert not learning.invocation_covers(argv, "hopper", "gail", 1)
    assert not learning.invocation_covers(argv, "walker2d", "gail", 0)
    assert not learning.invocation_covers(argv, "hopper", "drail", 0)
    assert learning.invocation_covers(argv[:3], "hopper", "drail", 5)  # flags left out: the runner's defaults
    row = {"task": "hopper", "method": "gail", "budget_name": "frames1000000", "settings": "abc", "metric": "return",
           "runs": [{"seed": 1, "grid_commands": [shlex.join(argv), shlex.join(argv).replace("0 2", "1")]}]}
    assert learning.stored_runs([row])[0]["grid_commands"] == [shlex.join(argv).replace("0 2", "1")]


def test_a_failing_cell_is_recorded_and_the_grid_goes_on(tmp_path, monkeypatch):
    """Stand-in recipes (no torch import: fast): one exits 3, the one after it writes metrics.json."""
    broken, ok = tmp_path / "broken.py", tmp_path / "ok.py"
    broken.write_text("import sys\nprint('boom: no_such_key')\nsys.exit(3)\n")
    ok.write_text("import sys, pathlib\nd = pathlib.Path(sys.argv[-1].split('=', 1)[1])\n"
                  "d.mkdir(parents=True, exist_ok=True)\n(d / 'metrics.json').write_text('{}')\n")
    monkeypatch.setitem(learning.METHODS, "broken", learning.Method("Broken", str(broken)))
    monkeypatch.setitem(learning.METHODS, "ok", learning.Method("OK", str(ok)))
    out = tmp_path / "g"
    args = ["run", "--tasks", "pointmaze", "--methods", "broken", "ok", "--out", str(out)]
    assert learning.main(args) == 1
    cell = json.loads((out / "pointmaze" / "broken" / "default" / "seed0" / "cell.json").read_text())
    assert cell["status"] == "failed" and cell["attempts"][-1]["returncode"] == 3
    assert any("boom: no_such_key" in line for line in cell["attempts"][-1]["output_tail"])
    assert json.loads((out / "pointmaze" / "ok" / "default" / "seed0" / "cell.json").read_text())["status"] == "done"
    log = (out / "grid.log").read_text()
    assert "grid finished: 1 failed cell(s)" in log and "ok seed0: finished" in log
    assert learning.main(args) == 1  # a rerun retries the failed cell, skips the finished one
    cell = out / "pointmaze" / "broken" / "default" / "seed0" / "cell.json"
    assert len(json.loads(cell.read_text())["attempts"]) == 2
    assert "ok seed0: done before, skipped" in (out / "grid.log").read_text()


def test_a_cell_holding_only_the_backup_checkpoint_is_resumed(tmp_path):
    """Catches the runner telling a run by ``checkpoint.pt`` alone: a cell whose newest checkpoint
    was set aside (unreadable) holds only ``checkpoint.prev.pt``, a run that ``--resume`` continues
    from it; the fresh command it got instead is refused by the recipe (the folder holds a run)."""
    run_dir = learning.cell_dir(tmp_path, "pointmaze", "fmirl", 0, 256, None)
    run_dir.mkdir(parents=True)
    def mode():
        return learning.cell_command(run_dir, "pointmaze", "fmirl", 0, 256, None, [])

    assert mode()[1] == "fresh"
    (run_dir / "checkpoint.prev.pt").write_bytes(b"")
    argv, kind = mode()
    assert kind == "resume" and argv[-2:] == ["--resume", learning.for_recipe(run_dir)]
    (run_dir / "metrics.json").write_text("{}")
    assert mode() == ([], "skip")


@pytest.mark.parametrize("args, message", [
    (["run", "--tasks", "nomaze", "--methods", "fmirl"], "unknown task"),
    (["run", "--tasks", "pointmaze", "--methods", "gial"], "unknown method"),
    (["run", "--tasks", "pointmaze", "--methods", "fmirl", "--frames", "0"], "positive integer"),
    (["run", "--tasks", "pointmaze", "--methods", "fmirl", "--extra", "bogus:a=1"], "unknown method"),
])
def test_bad_cli_input_is_refused_with_a_clear_message(tmp_path, args, message):
    proc = grid(*args, "--out", str(tmp_path / "g"), timeout=60)
    assert proc.returncode != 0 and message in proc.stderr
    assert not list((tmp_path / "g").glob("*/*"))  # nothing ran


def test_every_registry_entry_composes_with_its_recipe_config(compose):
    """The registry's overrides (plus the grid's task/seed/budget ones) are valid for each recipe."""
    for name, m in learning.METHODS.items():
        budget = "collector.total_frames=1000" if m.budget == "frames" else "train.steps=10"
        cfg = compose(*m.overrides, "task=hopper", "seed=1", budget, recipe=Path(m.recipe).stem)
        assert cfg.task.name == "hopper" and cfg.seed == 1, name
        assert (cfg.collector.total_frames if m.budget == "frames" else cfg.train.steps) in (1000, 10), name
        assert cfg.get("algorithm", cfg.get("policy")) == {"fmirl_sac": "fmirl"}.get(name, name), name


def test_score_at_frames_and_first_reaching():
    curve = [(0, 1.0), (51200, 5.0), (100352, 9.0), (151552, 4.0)]
    assert learning.score_at(curve, 50000) == 5.0 and learning.score_at(curve, 150000) == 4.0
    assert learning.score_at(curve, 75000) is None  # no evaluation within 5 %
    assert learning.first_reaching(curve, 4.5) == 51200 and learning.first_reaching(curve, 10) is None


def test_equal_frames_table_lists_seeds_in_numeric_order():
    row = {"task": "hopper", "method": "fmirl", "frames": 1000, "metric": "return", "mean": 1.0, "std": 0.0,
           "seeds": [2, 10], "run_frames": 1000, "reach": 1.0, "first_frames_reaching": {"10": 500, "2": None}}
    section = learning.at_frames_section([row], [Path("runs/grid")], "abc1234", "2026-12-15")
    assert "s2: not within 1,000, s10: 500" in section


def fake_cell(out: Path, method: str, seed: int, score: float, *, date: str, temperature: float = 1.0,
              frames: int = 1000, env: dict | None = None, overrides: str = "") -> Path:
    """A finished grid cell as the runner leaves it: metrics.json, cell.json, hydra/config.yaml."""
    run_dir = out / "hopper" / method / f"frames{frames}" / f"seed{seed}"
    (run_dir / "hydra").mkdir(parents=True)
    (run_dir / "hydra" / "config.yaml").write_text(
        f"seed: {seed}\nthreads: 1\nlogger:\n  exp_name: x_s{seed}\ndiscriminator:\n  temperature: {temperature}\n")
    history = [{"frames": 0, "eval/return_mean": 0.0}, {"frames": frames, "eval/return_mean": score}]
    summary = {"metric": "return", "seed": seed, "frames": frames, "final": {"eval/return_mean": score},
               "command": f"python recipes/fmirl_ppo.py seed={seed} {overrides}".strip(),
               **({"env": env} if env else {})}
    (run_dir / "metrics.json").write_text(json.dumps({"summary": summary, "history": history}))
    (run_dir / "cell.json").write_text(json.dumps({"attempts": [{"date": date, "commit": "abc1234", "dirty": False}]}))
    return run_dir


def test_aggregate_pools_recorded_runs_and_labels_other_settings(tmp_path):
    """Run directories do not outlive a session: seeds recorded in results.json must be pooled with
    new ones (not dropped from the table), and runs of other settings must not be pooled."""
    import shutil

    docs = tmp_path / "docs"
    agg = lambda out: ["aggregate", "--out", str(out), "--results-md", str(docs / "results.md"),  # noqa: E731
                       "--img-dir", str(docs / "img"), "--results-json", str(docs / "results.json")]
    legacy = {"task": "hopper", "method": "gail", "frames": 301056, "metric": "return", "mean": 1933.2, "std": 712.5,
              "seeds": [0, 1, 2], "commit": "0b001ec", "date": "2026-12-15"}
    docs.mkdir()
    (docs / "results.json").write_text(json.dumps([legacy]))
    first = tmp_path / "session1"
    fake_cell(first, "fmirl", 0, 100.0, date="2026-12-16")
    fake_cell(first, "fmirl", 3, 160.0, date="2026-12-16")  # only in the record after this session
    fake_cell(first, "fmirl", 1, 300.0, date="2026-12-16", temperature=0.1,  # another profile: not pooled
              overrides="discriminator.temperature=0.1")
    assert learning.main(agg(first)) == 0
    shutil.rmtree(first)  # the next session has only the record

    second = tmp_path / "session2"
    fake_cell(second, "fmirl", 2, 200.0, date="2026-12-17")
    fake_cell(second, "fmirl", 0, 120.0, date="2026-12-17")  # the same cell re-run replaces the recorded one
    assert learning.main(agg(second)) == 0
    rows = json.loads((docs / "results.json").read_text())
    final = [r for r in rows if r["method"] == "fmirl"]
    assert len(final) == 2  # one per settings
    pooled = next(r for r in final if r["current"])
    assert pooled["seeds"] == [0, 2, 3] and pooled["mean"] == 160.0
    assert [run["score"] for run in pooled["runs"]] == [120.0, 200.0, 160.0] and len(pooled["runs"][0]["curve"]) == 2
    other = next(r for r in final if not r["current"])
    assert other["seeds"] == [1] and other["mean"] == 300.0 and other["settings"] != pooled["settings"]
    assert legacy in rows  # kept as recorded
    section = (docs / "results.md").read_text().split("<!-- learning-table:start -->")[1]
    assert "160.0 ± 32.7 (n=3)" in section.split("Other entries")[0]
    others = section.split("Other entries")[1]
    assert "300.0 ± 0.0 (n=1)" in others and "1933.2 ± 712.5 (n=3)" in others and f"`{other['settings']}`" in others
    assert "FM-IRL with `discriminator.temperature=0.1`: 300.0" in others  # what sets the entry apart, by name
    assert (docs / "img" / "learning_hopper.png").exists()


def _hopper_env(horizon: int) -> dict:
    return {"gym_id": "torchrl_fmirl/Hopper-v0", "knobs": {}, "settings": {"horizon": horizon}}


def test_runs_of_an_env_the_code_now_builds_differently_are_not_pooled(tmp_path, monkeypatch):
    """The config holds only the knobs given: a changed builder default (Ant-goal's step length was
    one) leaves the settings fingerprint alone, so the runs' recorded env has to tell them apart,
    also for runs whose directories are gone (recorded in results.json) and runs aggregated twice."""
    docs = tmp_path / "docs"
    agg = lambda *outs: ["aggregate", "--out", *map(str, outs), "--results-md", str(docs / "results.md"),  # noqa: E731
                         "--img-dir", str(docs / "img"), "--results-json", str(docs / "results.json")]
    first, second = tmp_path / "runs1", tmp_path / "runs2"
    fake_cell(first, "fmirl", 0, 100.0, date="2026-12-18", env=_hopper_env(1000))  # the env built now
    fake_cell(first, "fmirl", 1, 200.0, date="2026-12-17")  # no record (older runs): taken as the current env
    gone = fake_cell(first, "fmirl", 3, 300.0, date="2026-12-18", env=_hopper_env(1000))
    fake_cell(first, "fmirl", 2, 900.0, date="2026-12-18",
              env={**_hopper_env(500), "settings": {"horizon": 500, "a_knob_since_removed": 1}})
    assert learning.main(agg(first)) == 0
    rows = [r for r in json.loads((docs / "results.json").read_text()) if r["method"] == "fmirl"]
    pooled = next(r for r in rows if r["seeds"] == [0, 1, 3])
    apart = next(r for r in rows if r["seeds"] == [2])
    assert pooled["current"] and not apart["current"] and apart["settings"].startswith(pooled["settings"] + "+env")
    others = (docs / "results.md").read_text().split("Other entries")[1]
    # a setting only one side has (a_knob_since_removed) is not compared
    assert "900.0 ± 0.0 (n=1)" in others and "their env: horizon=500 (now 1000)" in others

    # the default then changes to 500: seed 3's directory is gone (only the record has it), seeds 0-2
    # are aggregated again from their directories beside a new run of the new env
    import shutil

    shutil.rmtree(gone)
    now = grid_settings.current_env
    monkeypatch.setattr(grid_settings, "current_env",
                        lambda task, knobs: {**now(task, knobs), "settings": {"horizon": 500}})
    fake_cell(second, "fmirl", 4, 950.0, date="2026-12-19", env=_hopper_env(500))
    assert learning.main(agg(first, second)) == 0
    rows = [r for r in json.loads((docs / "results.json").read_text()) if r["method"] == "fmirl"]
    assert sorted(r["seeds"] for r in rows) == [[0, 3], [1, 2, 4]]  # each run once; no-record seed 1: presumed current
    current = next(r for r in rows if r["current"])
    assert current["seeds"] == [1, 2, 4] and "+env" not in current["settings"]
    old = next(r for r in rows if not r["current"])
    assert old["settings"].startswith(current["settings"] + "+env")
    assert "their env: horizon=1000 (now 500)" in (docs / "results.md").read_text().split("Other entries")[1]


def test_a_run_records_its_env_with_the_builders_defaults():
    from omegaconf import OmegaConf

    from torchrl_fmirl.training.task import run_env_settings

    cfg = OmegaConf.create({"task": {"name": "antgoal"}, "env": {"knobs": {"progress_reward": 20.0}}})
    env = run_env_settings(cfg)
    assert env["gym_id"] == "torchrl_fmirl/AntGoal-v2" and env["knobs"] == {"progress_reward": 20.0}
    assert env["settings"]["frame_skip"] == 10 and env["settings"]["horizon"] == 50  # the builder's defaults
    assert json.loads(json.dumps(env)) == env  # as metrics.json stores it


def _write_config(run_dir: Path, cfg: dict) -> Path:
    import yaml

    (run_dir / "hydra").mkdir(parents=True)
    (run_dir / "hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    return run_dir


@pytest.mark.parametrize("method", ["fmirl", "gail", "vail"])
def test_runs_recorded_with_the_flat_discriminator_section_pool_with_new_runs(tmp_path, method, compose):
    # a grid spans sessions: cells run before the per-kind discriminator sections (one flat section
    # holding every kind's keys, the MLP kinds' keys prefixed) must keep their settings fingerprint
    from omegaconf import OmegaConf

    new = OmegaConf.to_container(compose(f"method={method}"))
    fm = OmegaConf.to_container(compose())["discriminator"]
    own = dict(new["discriminator"])
    flat = {**fm, "kind": own["kind"], "lr": own["lr"], "updates_per_batch": own["updates_per_batch"],
            "mlp_hidden_sizes": own.get("hidden_sizes", [256, 256]), "airl_state_only": False,
            "airl_shaping_hidden_sizes": None, "vail_latent_dim": own.get("latent_dim", 32),
            "vail_information_constraint": 0.5, "vail_beta_lr": 1e-5, "vail_beta_init": 0.0}
    old = {**new, "discriminator": flat}
    same = learning.run_settings(_write_config(tmp_path / "old", old))
    assert same == learning.run_settings(_write_config(tmp_path / "new", new))
    # a setting that acts on the run still tells runs apart
    changed = {**old, "discriminator": {**flat, "lr": 3e-3}}
    assert learning.run_settings(_write_config(tmp_path / "changed", changed)) != same


def test_runs_recorded_before_a_key_was_added_pool_with_runs_at_its_neutral_value(tmp_path, compose):
    # demos.subsample arrived after grid cells had run: a config without it must fingerprint as one
    # holding its neutral value, and a value that acts on the run must still tell runs apart
    from omegaconf import OmegaConf

    new = OmegaConf.to_container(compose("task=pointmaze"))
    assert {"subsample", "subsample_seed"} <= set(new["demos"])
    old = {**new, "demos": {k: v for k, v in new["demos"].items() if k not in ("subsample", "subsample_seed")}}
    same = learning.run_settings(_write_config(tmp_path / "old", old))
    assert same == learning.run_settings(_write_config(tmp_path / "new", new))
    used = {**new, "demos": {**new["demos"], "subsample": 20}}
    assert learning.run_settings(_write_config(tmp_path / "used", used)) != same
    # the subset's seed acts only with a subset: without one, any seed is the same run
    inert_seed = {**new, "demos": {**new["demos"], "subsample_seed": 3}}
    assert learning.run_settings(_write_config(tmp_path / "inert_seed", inert_seed)) == same
    other_seed = {**new, "demos": {**new["demos"], "subsample": 20, "subsample_seed": 3}}
    other = learning.run_settings(_write_config(tmp_path / "other_seed", other_seed))
    assert other not in (same, learning.run_settings(tmp_path / "used"))


def _entry(settings: str, command: str, *, date: str = "2026-12-17", seeds: int = 3) -> tuple[tuple, list[dict]]:
    runs = [{"seed": s, "score": 0.5, "frames": 204800, "train_steps": None, "run_date": date, "command": command}
            for s in range(seeds)]
    return ("pointmaze", "fmirl", "default", settings), runs


def test_settings_overrides_leave_out_restated_defaults_and_measurement():
    base = "python recipes/fmirl_ppo.py method=fmirl task=pointmaze seed=0 hydra.run.dir=runs/x"
    over = lambda cmd: learning.settings_overrides("pointmaze", "fmirl", "default", f"{base} {cmd}")  # noqa: E731
    # pointmaze's default demos.num_episodes is task.demo_episodes (10), through an interpolation
    assert over("demos.num_episodes=10 eval.final_episodes=50") == []
    assert over("demos.coverage=0.25 demos.num_episodes=null") == ["demos.coverage=0.25", "demos.num_episodes=null"]
    assert over("fm.coeff=0.5 threads=1") == ["fm.coeff=0.5"]
    # typed by Hydra's grammar: 3e-4 is the float default, not a string; a group's default option
    assert over("ppo.lr=3e-4 method=fmirl ++fm.coeff=2.0") == []
    assert over("~fm.coeff hydra/launcher=basic") == ["~fm.coeff"]
    assert over("logger.exp_name=it's") == []  # recorded unquoted: still read
    assert over("fm.coeff=it's") == ["fm.coeff=it's"]  # unparseable: counted, not dropped
    assert learning.settings_overrides("pointmaze", "fmirl", "default", None) is None


@pytest.mark.slow  # subprocess smoke: a fresh interpreter
def test_the_default_fingerprint_needs_no_earlier_import():
    # the recipes' discriminator config groups are registered by torchrl_fmirl.training: a fresh
    # aggregate process must compose the defaults without having imported it first
    code = ("import importlib.util, sys; spec = importlib.util.spec_from_file_location('lb', sys.argv[1]); "
            "lb = importlib.util.module_from_spec(spec); sys.modules['lb'] = lb; spec.loader.exec_module(lb); "
            "print(lb.default_fingerprint('fetch_pick', 'drail', 'frames1000000'))")
    proc = subprocess.run([sys.executable, "-c", code, str(SCRIPT)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and re.fullmatch(r"[0-9a-f]{8}\n", proc.stdout), proc.stdout + proc.stderr[-2000:]


@pytest.mark.parametrize("reverse", [False, True])
def test_the_table_shows_the_default_settings_not_a_study_run_the_same_day(reverse):
    # Two studies of one day, same budget and seeds: the table used to show whichever entry came
    # last in the grouping (the demonstration-coverage study's rows replaced the default's).
    base = "python recipes/fmirl_ppo.py method=fmirl task=pointmaze seed=0"
    default_like = _entry("aaaa1111", f"{base} demos.num_episodes=10 eval.final_episodes=50")
    study = _entry("bbbb2222", f"{base} demos.coverage=0.25 demos.num_episodes=null eval.final_episodes=50")
    entries = [default_like, study][::-1 if reverse else 1]
    best = learning.pick_for_table(dict(entries))
    assert best[("pointmaze", "fmirl")][1] is default_like[1]
    # a run of exactly the current defaults wins over newer runs of other settings
    exact = _entry(learning.default_fingerprint("pointmaze", "fmirl", "default"), base, date="2026-12-01", seeds=1)
    best = learning.pick_for_table(dict([*entries, exact][::-1 if reverse else 1]))
    assert best[("pointmaze", "fmirl")][1] is exact[1]


def test_a_presets_demo_subsample_is_the_default_of_demos_subsample(tmp_path, compose):
    # a task preset's demo_subsample reaches demos.subsample (the recipes read only the latter), the
    # schema accepts it, and a run given the same subset on the command line is the same run
    from omegaconf import OmegaConf

    preset = compose("task=hopper", "+task.demo_subsample=20", check=True)
    given = compose("task=hopper", "demos.subsample=20")
    assert preset.demos.subsample == 20 and given.demos.subsample == 20
    fingerprints = [learning.run_settings(_write_config(tmp_path / name, OmegaConf.to_container(cfg)))
                    for name, cfg in (("preset", preset), ("given", given))]
    assert fingerprints[0] == fingerprints[1]


def test_the_embedded_default_trains_what_its_measured_comparison_ran(compose):
    # docs/results.md's comparison behind the default ran `task=hopper` with the subset, budget and
    # reward as overrides: the preset must compose to that same config (beyond its own task
    # section), or the README's numbers describe another run; and profile fast keeps 5 elsewhere
    from omegaconf import OmegaConf

    measured = ["task=hopper", "demos.num_episodes=4", "demos.subsample=20", "collector.total_frames=204800",
                "reward.offset=2", "reward.logit_clip=2"]
    default, given = (OmegaConf.to_container(compose(*o), resolve=True) for o in ([], measured))
    hopper = compose("task=hopper")
    assert default["task"]["name"] == "hopper" and default["task"]["demo_subsample"] == 20
    default.pop("task"), given.pop("task")
    assert default == given
    assert (hopper.reward.offset, hopper.reward.logit_clip, hopper.demos.subsample) == (5.0, 5.0, None)


def test_reach_thresholds_are_per_task():
    # one --reach number cannot serve a return in thousands and a success rate in [0, 1]: the
    # Walker2d rows would report "≥ 0.9" reached at once, or the maze rows never reaching 3000
    assert learning.reach_thresholds(["hopper=2814", "pointmaze=0.9", "100"]) == {"hopper": 2814.0,
                                                                                 "pointmaze": 0.9, None: 100.0}
    for bad in (["no_task=1"], ["hopper=abc"], ["abc"]):
        with pytest.raises(ValueError, match="--reach"):
            learning.reach_thresholds(bad)
    rows = [{"task": task, "method": "fmirl", "frames": 1000, "metric": metric, "mean": 1.0, "std": 0.0,
             "seeds": [0], "reach": reach, "first_frames_reaching": {"0": None}, "run_frames": 1000}
            for task, metric, reach in (("hopper", "return", 2814.0), ("pointmaze", "success", 0.9))]
    section = learning.at_frames_section(rows, [Path("runs/x")], "abc1234", "2026-12-24")
    hopper, maze = section.split("**Maze2d**")
    assert "score ≥ 2814 (per seed)" in hopper and "score ≥ 0.9 (per seed)" in maze
    assert "0.9" not in hopper.split("**Hopper**")[1] and "2814" not in maze
    with pytest.raises(SystemExit):
        learning.main(["aggregate", "--out", "runs/x", "--reach", "no_task=1"])


def test_grid_folders_are_shown_without_machine_paths(tmp_path):
    # the docs' aggregate command and "Aggregated ... from" line printed /work/... folders
    assert learning.shown_path(tmp_path / "wt" / "runs" / "grid_paper_maze") == "runs/grid_paper_maze"
    assert learning.shown_path(learning.ROOT / "runs" / "grid") == "runs/grid"
    assert learning.shown_path(tmp_path / "elsewhere") == "elsewhere"


SWEEP_CELLS = ["--tasks", "pointmaze", "--methods", "fmirl", "gail", "--seeds", "0", "1", "--frames", "256"]


@pytest.fixture(scope="module")
def runner_grid(tmp_path_factory):
    """The 4 smoke cells as the runner (`run`) writes them, shared by the launchers' sweep tests."""
    out = tmp_path_factory.mktemp("runner") / "run"
    proc = grid("run", *SWEEP_CELLS, "--out", str(out), "--extra", *TINY, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def _grid_rows(out: Path, docs: Path) -> list[tuple]:
    docs.mkdir()
    (docs / "results.md").write_text("# Measured results\n")
    assert learning.main(["aggregate", "--out", str(out), "--only-out", "--results-md", str(docs / "results.md"),
                          "--img-dir", str(docs / "img"), "--results-json", str(docs / "results.json")]) == 0
    return sorted((r["task"], r["method"], r["frames"], r["seeds"], r["mean"], r["std"], r.get("settings"))
                  for r in json.loads((docs / "results.json").read_text()) if r.get("kind", "final") == "final")


def _untimed(history: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if not k.startswith("time/")} for row in history]


@pytest.mark.slow  # subprocess smoke: 4 cells by the sweep (the runner's 4 shared), then the sweep again
@pytest.mark.parametrize("launcher", ["joblib", "ray", "submitit_local"])
def test_a_sweep_on_a_launcher_gives_the_runner_s_cells_and_aggregate(launcher, runner_grid, tmp_path):
    """The grid as Hydra multiruns (`sweep`: joblib, 2 jobs at once; ray: a local Ray started by the
    launcher; submitit_local: submitit's local processes, as on SLURM) writes the cells the runner
    writes: the same folders, training histories (every logged loss and statistic of every
    iteration), scores and settings fingerprints, so the aggregates agree; rerun after a cell lost
    its metrics.json, the sweep runs only that cell again (resume=auto) and leaves the finished ones
    untouched. Catches a job's recorded command being the whole sweep's, a job folder off the cell
    layout, a job that runs with other settings or seeds than its cell (a launcher's worker
    environment), and a rerun that starts finished jobs over."""
    pytest.importorskip(f"hydra_plugins.hydra_{launcher.split('_')[0]}_launcher")
    jobs = ["--jobs", "2"] if launcher == "joblib" else []
    swept = tmp_path / "sweep"
    sweep = ["sweep", *SWEEP_CELLS, "--launcher", launcher, *jobs, "--out", str(swept), "--extra", *TINY]
    proc = grid(*sweep, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    found = sorted(p.relative_to(swept) for p in swept.glob("*/*/*/seed*/metrics.json"))
    assert found == sorted(p.relative_to(runner_grid) for p in runner_grid.glob("*/*/*/seed*/metrics.json"))
    assert len(found) == 4
    for rel in found:
        a, b = (json.loads((root / rel).read_text()) for root in (runner_grid, swept))
        assert a["summary"]["final"] == b["summary"]["final"], rel  # the same run: seeded, one thread
        assert _untimed(a["history"]) == _untimed(b["history"]), rel
        assert b["summary"]["command"].startswith("python recipes/fmirl_ppo.py")
        assert "seed=0,1" not in b["summary"]["command"]
        assert json.loads((swept / rel.parent / "cell.json").read_text())["status"] == "done"
    assert _grid_rows(swept, tmp_path / "docs_sweep") == _grid_rows(runner_grid, tmp_path / "docs_run")

    lost = swept / "pointmaze" / "gail" / "frames256" / "seed1" / "metrics.json"
    lost.unlink()
    kept = {rel: (swept / rel).stat().st_mtime_ns for rel in found if swept / rel != lost}
    proc = grid(*sweep, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert {rel: (swept / rel).stat().st_mtime_ns for rel in kept} == kept  # the finished 3: not run again
    assert lost.exists()
    if launcher != "submitit_local":  # submitit's jobs log to their own .submitit files, not the sweep's output
        log = (swept / "sweep.log").read_text().split("=== ")[-2:]  # this invocation's two multiruns
        assert sum(part.count("holds a finished run (metrics.json): skipped (resume=auto)") for part in log) == 3


def test_a_sweep_is_one_multirun_per_method_into_the_cell_folders(tmp_path):
    """Each method's tasks and seeds are one `-m` job list whose job folders are the runner's cell
    folders, resumable (resume=auto), on the chosen launcher; catches a subdir off cell_dir's layout
    or a budget/extra that reaches the wrong method."""
    args = learning.build_parser().parse_args(["sweep", "--tasks", "pointmaze", "hopper", "--methods", "fmirl", "fp",
                                               "--seeds", "0", "2", "--frames", "512", "--bc-steps", "40", "--out",
                                               str(tmp_path), "--jobs", "3", "--extra", "fp:eval.episodes=1"])
    extras = learning.parse_extras(args.extra, args.methods)
    rl = learning.sweep_command(args, "fmirl", extras["fmirl"])
    bc = learning.sweep_command(args, "fp", extras["fp"])
    assert rl[1].endswith("recipes/fmirl_ppo.py") and rl[2] == "-m" and "method=fmirl" in rl
    assert {"task=pointmaze,hopper", "seed=0,2", "collector.total_frames=512", "resume=auto",
            "hydra/launcher=joblib", "hydra.launcher.n_jobs=3"} <= set(rl) and "eval.episodes=1" not in rl
    assert bc[1].endswith("recipes/bc.py") and {"policy=fp", "train.steps=40", "eval.episodes=1"} <= set(bc)
    subdir = next(a for a in rl if a.startswith("hydra.sweep.subdir=")).split("=", 1)[1]
    folder = subdir.replace("${hydra.runtime.choices.task}", "hopper").replace("${seed}", "2")
    assert tmp_path / folder == learning.cell_dir(tmp_path, "hopper", "fmirl", 2, 512, 40)
    ray = learning.build_parser().parse_args(["sweep", "--tasks", "pointmaze", "--methods", "gail", "--launcher",
                                              "ray", "--out", str(tmp_path)])
    cmd = learning.sweep_command(ray, "gail", [])
    assert "hydra/launcher=ray" in cmd and not any(a.startswith("hydra.launcher.n_jobs") for a in cmd)


def test_resume_auto_skips_a_finished_run_and_leaves_others_to_train(tmp_path, monkeypatch):
    """recipe_job under resume=auto returns the recorded summary of a finished run directory
    without training; an unfinished one (no metrics.json), one asked for a larger budget (a
    rerun with more train.steps extends it) or resume=never trains."""
    from types import SimpleNamespace

    from omegaconf import OmegaConf

    import torchrl_fmirl.training.resume as run

    calls = []
    job = run.recipe_job(lambda cfg: calls.append(cfg.seed) or {"trained": True})
    monkeypatch.setattr(run.HydraConfig, "get",
                        staticmethod(lambda: SimpleNamespace(runtime=SimpleNamespace(output_dir=str(tmp_path)))))
    auto, never = OmegaConf.create({"seed": 1, "resume": "auto"}), OmegaConf.create({"seed": 2, "resume": "never"})
    assert job(auto) == {"trained": True} and calls == [1]  # nothing finished there yet
    (tmp_path / "metrics.json").write_text(json.dumps({"summary": {"final": {"eval/return_mean": 5.0}, "steps": 20}}))
    assert job(auto) == {"final": {"eval/return_mean": 5.0}, "steps": 20} and calls == [1]
    assert job(never) == {"trained": True} and calls == [1, 2]
    longer = OmegaConf.create({"seed": 3, "resume": "auto", "train": {"steps": 40}})  # a larger budget continues it
    assert job(longer) == {"trained": True} and calls == [1, 2, 3]
    assert job(OmegaConf.create({"seed": 4, "resume": "auto", "train": {"steps": 20}}))["steps"] == 20
    (tmp_path / "metrics.json").write_text("{torn")
    assert run.completed_run(tmp_path) is None
