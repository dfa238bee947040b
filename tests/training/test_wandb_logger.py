"""wandb honours the user's setup (logger.mode), and runs offline without a login or network."""
import pytest

from torchrl_fmirl.training.loggers import wandb_mode

pytest.importorskip("wandb")


@pytest.fixture
def no_login(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.netrc
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.delenv("NETRC", raising=False)
    return tmp_path


def test_auto_mode_is_offline_without_a_login_and_online_with_one(no_login, monkeypatch):
    assert wandb_mode("auto") == "offline"
    (no_login / ".netrc").write_text("machine api.wandb.ai\n  login user\n  password 0123456789abcdef\n")
    (no_login / ".netrc").chmod(0o600)
    assert wandb_mode("auto") == "online"  # what `wandb login` leaves behind
    monkeypatch.setenv("WANDB_MODE", "disabled")
    assert wandb_mode("auto") == "disabled"  # the user's explicit choice wins
    assert wandb_mode("offline") == "offline"  # and logger.mode over everything
    with pytest.raises(ValueError, match="logger.mode must be one of"):
        wandb_mode("sometimes")


def test_offline_run_has_group_tags_and_the_student_artifact(no_login, monkeypatch):
    from torchrl_fmirl.training.loggers import log_run_artifacts, make_logger

    monkeypatch.setenv("WANDB_SILENT", "true")
    (no_login / "student.pt2").write_bytes(b"weights")
    logger = make_logger("wandb", no_login / "run", "exp", mode="offline", group="sweep-1", tags=["pointmaze", "fast"])
    logger.log_scalar("eval/success_mean", 0.5, step=1)
    log_run_artifacts(logger, "exp-student", [no_login / "student.pt2"])
    run = logger.experiment
    assert run.group == "sweep-1" and set(run.tags) == {"pointmaze", "fast"}
    run.finish()
    assert list((no_login / "run" / "wandb").glob("offline-run-*"))  # written for `wandb sync`
    disabled = make_logger("wandb", no_login / "off", "exp", mode="disabled")
    disabled.log_scalar("x", 1.0, step=1)  # a no-op run: nothing written, nothing raised
    assert not list((no_login / "off").glob("wandb/offline-run-*"))


def test_each_job_of_a_sweep_gets_its_own_finished_wandb_run(no_login, monkeypatch):
    # `-m seed=0,1` runs the jobs in one process: without finish() job 1 logged into job 0's run and
    # job 1's offline folder had no .wandb file
    from torchrl_fmirl.training.loggers import close_logger, make_logger

    monkeypatch.setenv("WANDB_SILENT", "true")
    ids = []
    for job in ("job0", "job1"):
        logger = make_logger("wandb", no_login / job, "exp", mode="offline")
        logger.log_scalar("eval/return_mean", 1.0, step=1)
        ids.append(logger.experiment.id)
        close_logger(logger)
        folders = list((no_login / job / "wandb").glob("offline-run-*"))
        assert len(folders) == 1 and list(folders[0].glob("*.wandb")), job
    assert ids[0] != ids[1]
    close_logger(None)  # no logger: nothing to do


@pytest.mark.slow  # subprocess smoke: a real 2-job multirun of the recipe
def test_a_two_job_offline_sweep_leaves_two_complete_wandb_runs(no_login):
    """`fmirl_ppo.py -m seed=0,1 logger.backend=wandb` on Hydra's basic launcher runs both jobs in one
    process, the case that broke: each job's folder gets its own offline run, its `.wandb` file names
    only that job's run, the run id is the one the job recorded for resume, the run was finished
    (wandb's stream closed), and the job's ledger of sent rows holds its whole history once."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    tiny = ["task=pointmaze", "collector.frames_per_batch=256", "collector.total_frames=512", "env.num_envs=2",
            "ppo.epochs=2", "ppo.num_minibatches=4", "ppo.hidden_sizes=[32,32]", "discriminator.hidden_dim=32",
            "discriminator.num_layers=2", "discriminator.updates_per_batch=2", "discriminator.batch_size=64",
            "reward.num_samples=4", "fm.steps=4", "fm.num_generated=64", "fm.pool_size=256", "eval.episodes=1",
            "eval.final_episodes=1"]
    sweep = no_login / "sweep"
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, str(root / "recipes" / "fmirl_ppo.py"), "-m", "seed=0,1", *tiny,
                           "logger.backend=wandb", f"hydra.sweep.dir={sweep}"],
                          capture_output=True, text=True, timeout=600, env=env, cwd=root)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir() and (p / "metrics.json").exists())
    assert [j.name for j in jobs] == ["0_seed0", "1_seed1"]
    ids = []
    for seed, job in enumerate(jobs):
        (run,) = (job / "wandb").glob("offline-run-*")  # one run per job, in the job's own folder
        (data,) = run.glob("run-*.wandb")
        run_id = (job / "wandb_run_id").read_text().strip()
        assert data.name == f"run-{run_id}.wandb"
        blob = data.read_bytes()
        assert f"pointmaze_s{seed}".encode() in blob and f"pointmaze_s{1 - seed}".encode() not in blob
        assert "stream: all finished" in (run / "logs" / "debug-internal.log").read_text()  # wandb.finish()
        history = json.loads((job / "metrics.json").read_text())["history"]
        sent = [line.split("\t") for line in (job / "logs" / "wandb_sent.tsv").read_text().splitlines()]
        steps = [int(step) for step, key in sent if key == "frames"]
        assert steps == sorted(set(steps)) and len(steps) == len(history)  # every row once, none resent
        ids.append(run_id)
    assert ids[0] != ids[1]
