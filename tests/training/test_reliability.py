"""Reliability: every bad input fails at the boundary with a clear error, losses stay finite
under adversarial weights, pickles are refused, and killed runs resume cleanly."""
import itertools
import json
import os
import pickle
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from bad_input_cases import CASES, expected_exception, table_row
from torchrl_fmirl import FlowMatchingDiscriminator, FlowMatchingDiscriminatorLoss, FMRewardTransform
from torchrl_fmirl.testing import make_discriminator_batch
from torchrl_fmirl.training import load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("boundary, what, call, exc, message", CASES, ids=[f"{c[0]}: {c[1]}" for c in CASES])
def test_bad_input_gets_a_clear_error(boundary, what, call, exc, message):
    with pytest.raises(expected_exception(exc), match=message) as err:
        call()
    # the docs quote the real message: a changed one must be re-recorded (python tests/bad_input_cases.py);
    # Hydra's own messages (unpinned third-party wording) only by their case
    row = table_row(boundary, what, err.value)
    if type(err.value).__module__.split(".")[0] in ("hydra", "omegaconf"):
        row = row.split(" | `")[0] + " | `"
    assert any(line.startswith(row) for line in (ROOT / "docs" / "reliability.md").read_text().splitlines()), \
        f"docs/reliability.md lacks {row}"


def test_docs_table_lists_only_cases():
    table = (ROOT / "docs" / "reliability.md").read_text().splitlines()
    head = table.index("| boundary | bad input | error | message |")
    rows = list(itertools.takewhile(lambda line: line.startswith("|"), table[head + 2:]))
    cases = [f"| {boundary} | {what} |" for boundary, what, *_ in CASES]
    assert [row for row in rows if not row.startswith(tuple(cases))] == []  # a case removed, its row left
    assert len(rows) == len(cases)


@pytest.mark.parametrize("scale", [1e4, 1e12, 1e30])
def test_losses_and_rewards_finite_under_adversarial_weights(scale):
    disc = FlowMatchingDiscriminator(4, 2, hidden_dim=16, num_layers=2, temperature=0.01)
    with torch.no_grad():
        for p in disc.parameters():
            p.copy_(torch.randn_like(p).sign() * scale)
    out = FlowMatchingDiscriminatorLoss(disc, fm_bc_coeff=1.0, fm_agent_coeff=1.0)(
        make_discriminator_batch(4, 2, 32, 32, seed=0, agent_shift=1e3)
    )
    for key, value in out.items():
        assert torch.isfinite(value).all(), key
    for kind in ("airl", "gail", "airl_positive", "raw"):
        r = FMRewardTransform(disc, reward_type=kind, num_samples=3).reward(1e6 * torch.randn(16, 4),
                                                                            torch.randn(16, 2))
        assert torch.isfinite(r).all(), kind


class _Exploit:
    def __reduce__(self):
        return (os.system, ("touch /tmp/torchrl_fmirl_pwned",))


class _Touch:
    """A pickle payload that creates ``path`` when unpickled (the tests assert it never exists)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_malicious_pickle_checkpoint_is_refused(tmp_path):
    from torchrl_fmirl.training import CheckpointLoadError

    marker = tmp_path / "pwned"
    bad = tmp_path / "checkpoint.pt"
    torch.save({"model": _Touch(marker)}, bad)  # a real pickle payload inside a torch file
    torch.load(bad, weights_only=False)  # control: the payload is live
    assert marker.exists()
    marker.unlink()
    with pytest.raises(CheckpointLoadError, match=f"{bad}: refused, it holds pickled objects"):
        load_checkpoint(bad)
    assert not marker.exists()
    raw = tmp_path / "raw.pkl"
    raw.write_bytes(pickle.dumps(_Touch(marker)))
    with pytest.raises(CheckpointLoadError, match=str(raw)) as err:
        load_checkpoint(raw)
    assert not marker.exists()
    assert "weights_only=False" not in str(err.value).replace("weights_only=True", "")  # no advice to unpickle


@pytest.mark.parametrize("content", [b"", b"\x00garbage\xff" * 100, b"PK\x03\x04truncated zip"])
def test_corrupt_checkpoint_names_the_file(tmp_path, content):
    from torchrl_fmirl.training import CheckpointLoadError

    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(content)
    with pytest.raises(CheckpointLoadError, match=str(bad)) as err:
        load_checkpoint(bad)
    assert "weights_only=False" not in str(err.value)


def test_checkpoint_rotation_falls_back_to_the_backup_naming_both(tmp_path):
    from torchrl_fmirl.training import CheckpointLoadError, load_checkpoint_with_fallback

    path = tmp_path / "checkpoint.pt"
    save_checkpoint({"frames": 1}, path)
    save_checkpoint({"frames": 2}, path)
    assert load_checkpoint(tmp_path / "checkpoint.prev.pt")["frames"] == 1  # one backup kept
    save_checkpoint({"frames": 3}, path)
    assert load_checkpoint(tmp_path / "checkpoint.prev.pt")["frames"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.prev.pt", "checkpoint.pt"]
    path.write_bytes(path.read_bytes()[:50])  # the newest is truncated
    with pytest.warns(UserWarning,
                      match=f"checkpoint {path} could not be used .* backup {tmp_path / 'checkpoint.prev.pt'}"):
        state, used = load_checkpoint_with_fallback(path)
    assert state["frames"] == 2 and used.name == "checkpoint.prev.pt"
    (tmp_path / "checkpoint.prev.pt").write_bytes(b"")
    with pytest.raises(CheckpointLoadError, match="checkpoint.pt: corrupt.*checkpoint.prev.pt: empty"):
        load_checkpoint_with_fallback(path)



def test_a_run_continued_from_the_backup_keeps_a_good_backup(tmp_path):
    """Resuming from the backup sets the unusable newest file aside: the next checkpoint must not
    rotate it into the backup's place (that left one good checkpoint, then none after one more
    bad write)."""
    from torchrl_fmirl.training import load_checkpoint_with_fallback

    path = tmp_path / "checkpoint.pt"
    save_checkpoint({"frames": 1}, path)
    save_checkpoint({"frames": 2}, path)
    path.write_bytes(b"not a checkpoint")
    with pytest.warns(UserWarning, match="checkpoint.unusable.pt"):
        state, _ = load_checkpoint_with_fallback(path, set_aside_unusable=True)
    assert state["frames"] == 1 and (tmp_path / "checkpoint.unusable.pt").read_bytes() == b"not a checkpoint"
    save_checkpoint({"frames": 3}, path)  # the resumed run's next checkpoint
    assert load_checkpoint(path)["frames"] == 3
    assert load_checkpoint(tmp_path / "checkpoint.prev.pt")["frames"] == 1  # still a good backup

def _demo_set(tmp_path, name="demos", n=40):
    from torchrl_fmirl.data import load_demonstrations, save_demonstrations

    td = load_demonstrations("pointmaze")[:n]
    return save_demonstrations(td, tmp_path / name, {"task": "pointmaze"})


def test_demonstrations_with_a_pickled_leaf_are_refused_and_the_payload_does_not_run(tmp_path):
    from tensordict import NonTensorData, TensorDict

    from torchrl_fmirl.data import load_demonstrations

    marker = tmp_path / "pwned"
    path = _demo_set(tmp_path)
    evil = TensorDict({"evil": NonTensorData(_Touch(marker), batch_size=[40])}, [40])
    evil.memmap(tmp_path / "evil")
    os.replace(tmp_path / "evil" / "evil", path / "tensordict" / "evil")
    meta = json.loads((path / "tensordict" / "meta.json").read_text())
    meta["evil"] = {"type": "NonTensorData"}
    (path / "tensordict" / "meta.json").write_text(json.dumps(meta))
    from tensordict import TensorDict as TD

    TD.load_memmap(path / "tensordict", allow_pickle=True)  # control: tensordict would run it
    assert marker.exists()
    marker.unlink()
    with pytest.raises(ValueError, match=r"tensordict/meta.json: entry 'evil' \('NonTensorData'\) refused"):
        load_demonstrations(path)
    assert not marker.exists()
    # a stray pickle file next to the memmaps is refused by name too
    meta.pop("evil")
    (path / "tensordict" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"tensordict/evil: unexpected folder"):
        load_demonstrations(path)
    assert not marker.exists()


def _tamper_pt2(src, dst, edit):
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = edit(item.filename, zin.read(item.filename))
            if data is not None:
                zout.writestr(item, data)


@pytest.fixture()
def exported_student(tmp_path):
    from torchrl_fmirl.training import DeployedPolicy, export_student

    policy = DeployedPolicy(torch.nn.Linear(3, 2), torch.zeros(3), torch.ones(3), -torch.ones(2), torch.ones(2))
    return export_student(policy, tmp_path / "student.pt2")


@pytest.mark.parametrize("payload", ["weight_use_pickle", "sample_inputs_pickle", "guards_code", "foreign_op"])
def test_student_with_a_pickle_or_code_is_refused_and_the_payload_does_not_run(tmp_path, exported_student, payload):
    import io

    from torchrl_fmirl.training import UnsafeStudentError, load_student

    marker = tmp_path / "pwned"
    buf = io.BytesIO()
    torch.save(_Touch(marker), buf)
    evil = buf.getvalue()

    def edit(name, data):
        if payload == "weight_use_pickle":
            if name.endswith("model_weights_config.json"):
                cfg = json.loads(data)
                first = next(iter(cfg["config"].values()))
                first["use_pickle"] = True
                return json.dumps(cfg).encode()
            if name.endswith("data/weights/weight_0"):
                return evil
        if payload == "sample_inputs_pickle" and name.endswith("sample_inputs/model.pt"):
            return evil
        if name.endswith("models/model.json") and payload in ("guards_code", "foreign_op"):
            program = json.loads(data)
            if payload == "guards_code":
                program["guards_code"] = [f"open({str(marker)!r}, 'w')"]
            else:
                program["graph_module"]["graph"]["nodes"][0]["target"] = "builtins.open"
            return json.dumps(program).encode()
        return data

    bad = tmp_path / "bad.pt2"
    _tamper_pt2(exported_student, bad, edit)
    if payload in ("weight_use_pickle", "sample_inputs_pickle"):  # control: plain torch runs the payload
        try:
            torch.export.load(str(bad))
        except Exception:
            pass
        assert marker.exists()
        marker.unlink()
    with pytest.raises(UnsafeStudentError, match=f"{bad}: refused"):
        load_student(bad)
    assert not marker.exists()
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "tools" / "evaluate.py"), "--policy", str(bad),
                           "--task", "pointmaze", "--episodes", "1"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT) \
        if payload == "weight_use_pickle" else None
    if proc is not None:
        assert proc.returncode != 0 and f"{bad}: refused" in proc.stderr
    assert not marker.exists()
    assert load_student(exported_student)(torch.zeros(3)).shape == (2,)  # the genuine one loads


def test_replay_buffer_with_prefetch_pickle_is_refused_and_the_payload_does_not_run(tmp_path):
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from torchrl_fmirl.training import load_replay_buffer, save_replay_buffer

    def buffer():
        return TensorDictReplayBuffer(storage=LazyTensorStorage(8), batch_size=2)

    rb = buffer()
    rb.extend(TensorDict({"x": torch.arange(3.0)}, [3]))
    path = save_replay_buffer(rb, tmp_path / "replay_buffer", frames=3)
    assert not (path / "prefetch.pkl").exists()  # saved pickle-free
    marker = tmp_path / "pwned"
    (path / "prefetch.pkl").write_bytes(pickle.dumps(_Touch(marker)))
    try:
        buffer().loads(path)  # control: torchrl unpickles it
    except Exception:
        pass
    assert marker.exists()
    marker.unlink()
    with pytest.raises(ValueError, match=f"{path / 'prefetch.pkl'}: refused.*pickle"):
        load_replay_buffer(buffer(), path)
    assert not marker.exists()


@pytest.mark.parametrize("override", [
    "hydra.callbacks.pwn._target_=builtins.open", "+hydra.job.env_set.X=1", "demos.name=${oc.env:HOME}",
    "~seed", "no_such.key=1", "!!python/object/apply:builtins.open",
])
def test_resume_refuses_a_foreign_overrides_yaml(tmp_path, override):
    import yaml

    from torchrl_fmirl.training.cli import rewrite_resume_flag

    run = tmp_path / "run"
    (run / "hydra").mkdir(parents=True)
    save_checkpoint({"frames": 0}, run / "checkpoint.pt")
    marker = tmp_path / "pwned"
    if override.startswith("!!"):
        (run / "hydra" / "overrides.yaml").write_text(f"- !!python/object/apply:builtins.open ['{marker}', 'w']\n")
    else:
        (run / "hydra" / "overrides.yaml").write_text(yaml.safe_dump([override]))
    with pytest.raises(SystemExit, match=f"--resume: {run / 'hydra' / 'overrides.yaml'}"):
        rewrite_resume_flag(["recipes/fmirl_ppo.py", "--resume", str(run)])
    assert not marker.exists()


def test_resume_applies_or_refuses_overrides(tmp_path):
    import yaml

    from torchrl_fmirl.training.cli import rewrite_resume_flag

    run = tmp_path / "run"
    (run / "hydra").mkdir(parents=True)
    save_checkpoint({"frames": 0}, run / "checkpoint.pt")
    (run / "hydra" / "overrides.yaml").write_text(yaml.safe_dump(["seed=3", f"hydra.run.dir={run}"]))
    (run / "hydra" / "config.yaml").write_text(yaml.safe_dump({"seed": 3, "ppo": {"lr": 1e-4, "epochs": 10}}))
    argv = rewrite_resume_flag(["recipes/fmirl_ppo.py", "--resume", str(run), "ppo.lr=3e-4", "seed=3"])
    assert argv == ["recipes/fmirl_ppo.py", "seed=3", "ppo.lr=3e-4", "seed=3", f"hydra.run.dir={run}"]
    with pytest.raises(SystemExit, match=r"override 'seed=4' refused: a resumed run takes seed from its checkpoint"):
        rewrite_resume_flag(["recipes/fmirl_ppo.py", "--resume", str(run), "seed=4"])


def _config_dir_run(run, config_dir, overrides):
    """A run directory as Hydra leaves it for `fmirl-ppo --config-dir CONFIG_DIR ...`: its overrides and, in
    hydra/hydra.yaml, the search path with the config dir (absolute, provider command-line)."""
    import yaml

    (run / "hydra").mkdir(parents=True)
    save_checkpoint({"frames": 0}, run / "checkpoint.pt")
    (run / "hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    sources = [{"path": "hydra.conf", "schema": "pkg", "provider": "hydra"},
               {"path": "torchrl_fmirl.recipes.config", "schema": "pkg", "provider": "main"},
               {"path": str(config_dir), "schema": "file", "provider": "command-line"},
               {"path": "", "schema": "structured", "provider": "schema"}]
    (run / "hydra" / "hydra.yaml").write_text(yaml.safe_dump({"hydra": {"runtime": {"config_sources": sources}}}))


def test_resume_of_a_config_dir_run_puts_the_config_dir_back_before_the_overrides(tmp_path, monkeypatch):
    from hydra._internal.utils import get_args_parser

    from torchrl_fmirl.training.cli import rewrite_resume_flag

    tasks = tmp_path / "my_tasks"
    (tasks / "task").mkdir(parents=True)
    (tasks / "task" / "my_task.yaml").write_text("name: my_task\n")
    run = tmp_path / "run"
    _config_dir_run(run, tasks, ["task=my_task", "seed=1", f"hydra.run.dir={run}"])
    cli = str(tmp_path / "venv" / "bin" / "fmirl-ppo")  # the console command: its name is no recipe's
    expected = [cli, "--config-dir", str(tasks), "task=my_task", "seed=1", "ppo.lr=3e-4", f"hydra.run.dir={run}"]
    # the recorded folder is taken only when the command names it again (the record is the run's data)
    with pytest.raises(SystemExit, match=rf"taken only when this command names it: --resume {run} --config-dir"):
        rewrite_resume_flag([cli, "--resume", str(run), "ppo.lr=3e-4"], recipe="fmirl_ppo")
    argv = rewrite_resume_flag([cli, "--resume", str(run), "--config-dir", str(tasks), "ppo.lr=3e-4"],
                               recipe="fmirl_ppo")
    assert argv == expected
    args = get_args_parser().parse_args(argv[1:])  # Hydra's own parser takes it: the flag, then every override
    assert args.config_dir == str(tasks) and args.overrides == expected[3:]
    # naming the same folder again (relative, any spelling argparse takes) changes nothing; another one is refused
    monkeypatch.chdir(tmp_path)
    for flag in (["--config-dir", "my_tasks"], ["--config-dir=my_tasks"], ["-cd", "./my_tasks"]):
        assert rewrite_resume_flag([cli, "--resume", str(run), *flag, "ppo.lr=3e-4"], recipe="fmirl_ppo") == expected
    (tmp_path / "other").mkdir()
    with pytest.raises(SystemExit, match=rf"--config-dir other refused: the run was started with --config-dir {tasks}"):
        rewrite_resume_flag([cli, "--resume", str(run), "--config-dir", "other"], recipe="fmirl_ppo")
    # the safety checks of resume stay: overrides against the recipe's schema, no other Hydra flag
    named = ["--config-dir", str(tasks)]
    with pytest.raises(SystemExit, match="'no_such.key' is not a key of recipes/fmirl_ppo.py's config schema"):
        rewrite_resume_flag([cli, "--resume", str(run), *named, "no_such.key=1"], recipe="fmirl_ppo")
    with pytest.raises(SystemExit, match="override '--cfg' refused"):
        rewrite_resume_flag([cli, "--resume", str(run), *named, "--cfg", "job"], recipe="fmirl_ppo")
    # the recorded folder is gone: said, not silently dropped (Hydra would not find task=my_task)
    tasks.rename(tmp_path / "moved")
    with pytest.raises(SystemExit,
                       match=rf"started with --config-dir {tasks} \(hydra/hydra.yaml\), which is not a folder"):
        rewrite_resume_flag([cli, "--resume", str(run)], recipe="fmirl_ppo")

    # a run started without --config-dir resumes without one, and refuses one given now
    plain = tmp_path / "plain"
    _config_dir_run(plain, tmp_path / "x", ["seed=2"])
    (plain / "hydra" / "hydra.yaml").unlink()
    assert (rewrite_resume_flag([cli, "--resume", str(plain)], recipe="fmirl_ppo")
            == [cli, "seed=2", f"hydra.run.dir={plain}"])
    with pytest.raises(SystemExit, match="the run was started without --config-dir"):
        rewrite_resume_flag([cli, "--resume", str(plain), "--config-dir", "other"], recipe="fmirl_ppo")

    # a config dir inside the run directory came with it: re-applied only when the command names it
    inside = tmp_path / "inside"
    _config_dir_run(inside, inside / "presets", ["task=t"])
    (inside / "presets" / "task").mkdir(parents=True)
    (inside / "presets" / "task" / "t.yaml").write_text("name: t\n")
    with pytest.raises(SystemExit, match="a folder inside the run directory, which came with it"):
        rewrite_resume_flag([cli, "--resume", str(inside)], recipe="fmirl_ppo")
    assert rewrite_resume_flag([cli, "--resume", str(inside), "--config-dir", str(inside / "presets")],
                               recipe="fmirl_ppo")[1:3] == ["--config-dir", str(inside / "presets")]

    # a fresh run: the flag moves in front of the overrides (Hydra's parser refuses an override after it)
    argv = rewrite_resume_flag([cli, "seed=1", "--config-dir", "my_tasks", "task=my_task"], recipe="fmirl_ppo")
    assert argv == [cli, "--config-dir", "my_tasks", "seed=1", "task=my_task"]
    assert get_args_parser().parse_args(argv[1:]).overrides == ["seed=1", "task=my_task"]


def _tiny_run(run_dir, *, lr=1e-3, allow_resume=None, task=None, **extra):
    from omegaconf import OmegaConf

    from torchrl_fmirl.training.run import TrainingRun

    cfg = OmegaConf.create({"task": {"metric": "return", **({"name": task} if task else {})},
                            "logger": {"backend": "csv", "exp_name": "x", "project": "p"},
                            "eval": {"interval_frames": 10}, "collector": {"total_frames": 100},
                            "checkpoint": {"interval_batches": 1}, "threads": None, **extra})
    torch.manual_seed(0)
    net = torch.nn.Linear(2, 2)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    return TrainingRun(cfg, run_dir, script="x.py", state={"net": net, "opt": opt}, eval_env=None, policy=None,
                       allow_resume=allow_resume), net, opt


def test_nan_guard_never_overwrites_the_last_good_checkpoint(tmp_path):
    from tensordict import TensorDict

    from torchrl_fmirl.training.run import NonFiniteLossError

    run, net, opt = _tiny_run(tmp_path / "run", allow_resume=False)
    run.begin_iteration(10)
    run.checkpoint()
    good = {k: v.clone() for k, v in net.state_dict().items()}
    run.begin_iteration(10)
    with torch.no_grad():
        net.weight.fill_(float("nan"))  # a NaN gradient step already went through
    with pytest.raises(NonFiniteLossError, match=r"ppo: loss_a = nan at iteration 2; the last good checkpoint "
                       r".*checkpoint.pt \(frame 10, iteration 1\) was not written over.*checkpoint.nonfinite.pt"):
        run.total_loss(TensorDict({"loss_a": torch.tensor(float("nan"))}, []), "ppo")
    saved = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert saved["frames"] == 10 and torch.equal(saved["net"]["weight"], good["weight"])
    with pytest.raises(NonFiniteLossError, match=r"holds NaN \(net.weight"):
        run.checkpoint()  # a NaN state is never checkpointed either
    assert torch.equal(load_checkpoint(tmp_path / "run" / "checkpoint.pt")["net"]["weight"], good["weight"])
    assert not (tmp_path / "run" / "checkpoint.prev.pt").exists()


def test_resume_applies_the_configs_learning_rate_over_the_saved_optimizer(tmp_path):
    run, net, opt = _tiny_run(tmp_path / "run", lr=1e-3, allow_resume=False)
    run.begin_iteration(10)
    run.checkpoint()
    from torchrl_fmirl.training.run_dir import release_run_lock

    release_run_lock(tmp_path / "run")  # as if a new process
    with pytest.raises(RuntimeError, match="already holds a run .checkpoint.pt.; .*--resume"):
        _tiny_run(tmp_path / "run", lr=3e-4)  # a fresh run refuses the directory
    run2, net2, opt2 = _tiny_run(tmp_path / "run", lr=3e-4, allow_resume=True)
    assert run2.resume() and run2.frames == 10
    assert opt2.param_groups[0]["lr"] == 3e-4  # the override, not the checkpoint's 1e-3


def test_resume_auto_continues_a_run_of_the_same_settings_and_refuses_other_settings(tmp_path):
    """resume=auto (a sweep's rerun: its job overrides are not checked as --resume checks them)
    continues a checkpoint trained with the same settings (a changed logger or lr is fine, as on
    --resume) and refuses one trained with others, naming the key: catches a rerun with another
    --extra silently mixing two settings in one run."""
    from torchrl_fmirl.training.run_dir import release_run_lock

    run, _, _ = _tiny_run(tmp_path / "run", allow_resume=False, resume="auto", fm={"coeff": 2.0})
    run.begin_iteration(10)
    run.checkpoint()
    release_run_lock(tmp_path / "run")
    with pytest.raises(RuntimeError, match=r"resume=auto: .* other settings \(fm.coeff: 2.0 -> 0.5\)"):
        _tiny_run(tmp_path / "run", resume="auto", fm={"coeff": 0.5})[0].resume()
    release_run_lock(tmp_path / "run")
    again, _, opt = _tiny_run(tmp_path / "run", lr=3e-4, resume="auto", fm={"coeff": 2.0})
    assert again.allow_resume and again.resume() and again.frames == 10 and opt.param_groups[0]["lr"] == 3e-4


def test_resume_refuses_a_run_whose_env_the_code_now_builds_differently(tmp_path, monkeypatch):
    # the config holds only the knobs given: a changed builder default would go unnoticed
    import torchrl_fmirl.training.run as run_mod
    from torchrl_fmirl.training.run_dir import release_run_lock

    run, _, _ = _tiny_run(tmp_path / "run", allow_resume=False, task="hopper")
    assert run.env_record == {"gym_id": "torchrl_fmirl/Hopper-v0", "knobs": {}, "settings": {"horizon": 1000}}
    run.begin_iteration(10)
    run.checkpoint()
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["env"] == run.env_record
    release_run_lock(tmp_path / "run")  # as if a new process
    real = run_mod.run_env_settings
    monkeypatch.setattr(run_mod, "run_env_settings", lambda cfg: {**real(cfg), "settings": {"horizon": 500}})
    later, _, _ = _tiny_run(tmp_path / "run", allow_resume=True, task="hopper")
    with pytest.raises(RuntimeError, match=r"builds the run's env differently \(horizon: 1000 -> 500\)"):
        later.resume()
    assert later.frames == 0  # nothing loaded


def test_a_second_process_on_one_run_directory_is_refused(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    code = ("import sys, time; from torchrl_fmirl.training.run_dir import acquire_run_lock; "
            f"acquire_run_lock({str(run)!r}); print('locked', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        from torchrl_fmirl.training.cli import rewrite_resume_flag

        save_checkpoint({"frames": 0}, run / "checkpoint.pt")
        with pytest.raises(SystemExit, match=rf"run directory {run} is in use by another process \(pid {holder.pid}"):
            rewrite_resume_flag(["recipes/fmirl_ppo.py", "--resume", str(run)])
    finally:
        holder.kill()
        holder.wait()


def test_a_fresh_run_refuses_a_directory_holding_a_run(tmp_path):
    from torchrl_fmirl.training.cli import rewrite_resume_flag

    save_checkpoint({"frames": 0}, tmp_path / "checkpoint.pt")
    with pytest.raises(SystemExit, match=rf"{tmp_path} already holds a run \(checkpoint.pt\).*--resume"):
        rewrite_resume_flag(["recipes/fmirl_ppo.py", "seed=1", f"hydra.run.dir={tmp_path}"])


def test_truncated_or_empty_memmap_fails_naming_it_and_is_not_grown(tmp_path):
    from torchrl_fmirl.data import load_demonstrations

    path = _demo_set(tmp_path)
    action = path / "tensordict" / "action.memmap"
    for size in (action.stat().st_size // 2, 0):
        with open(action, "r+b") as f:
            f.truncate(size)
        action.chmod(0o444)  # read-only files included
        before = action.read_bytes()
        with pytest.raises(ValueError, match=rf"{action}: {size} bytes but .*meta.json describes"):
            load_demonstrations(path)
        assert action.read_bytes() == before and action.stat().st_size == size  # never grown or written
        action.chmod(0o644)


def test_metadata_claiming_other_dims_is_refused(tmp_path):
    from torchrl_fmirl.data import load_demonstrations

    path = _demo_set(tmp_path)
    meta = json.loads((path / "metadata.json").read_text())
    meta["action_dim"] = 3
    (path / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"metadata.json records action_dim = 3 but .* holds 2"):
        load_demonstrations(path)


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint({"step": torch.tensor(1)}, path)

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("killed mid-write")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint({"step": torch.tensor(2)}, path)
    monkeypatch.undo()
    assert int(load_checkpoint(path)["step"]) == 1  # the old checkpoint is intact
    assert not list(tmp_path.glob("*.tmp"))  # and no temporary file is left behind


def test_replay_buffer_save_swaps_whole_folders_and_survives_a_killed_swap(tmp_path):
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from torchrl_fmirl.training import load_replay_buffer, save_replay_buffer

    def buffer(values=()):
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(8), batch_size=2)
        if len(values):
            rb.extend(TensorDict({"x": torch.tensor(values, dtype=torch.float32)}, [len(values)]))
        return rb

    path = tmp_path / "replay_buffer"
    assert load_replay_buffer(buffer(), path) is False  # nothing saved yet
    save_replay_buffer(buffer([1.0, 2.0]), path, frames=2)
    save_replay_buffer(buffer([1.0, 2.0, 3.0]), path, frames=3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay_buffer"]  # no .tmp / .old left
    rb = buffer()
    assert load_replay_buffer(rb, path) == 3 and len(rb) == 3
    os.replace(path, tmp_path / "replay_buffer.old")  # a writer killed between its two renames
    rb = buffer()
    assert load_replay_buffer(rb, path) == 3 and len(rb) == 3  # the previous copy is used
    save_replay_buffer(buffer([5.0]), path, frames=4)  # the next save goes straight into place
    rb = buffer()
    assert load_replay_buffer(rb, path) == 4 and rb[:]["x"].tolist() == [5.0]
    assert not (tmp_path / "replay_buffer.old").exists()


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
def test_killed_at_random_moments_then_resumed(tmp_path):
    """kill -9 three times at random moments; each time the checkpoint loads, and the final
    metrics have every iteration exactly once."""
    from conftest import RECIPE_ENV, TINY

    recipe = ROOT / "recipes" / "fmirl_ppo.py"
    run_dir = tmp_path / "run"
    args = [*TINY["fmirl_ppo"], "task=pointmaze", "collector.total_frames=3072", "checkpoint.interval_batches=1",
            "logger.backend=", f"hydra.run.dir={run_dir}"]
    env = {**os.environ, **RECIPE_ENV}
    rng = random.Random(0)
    ckpt = run_dir / "checkpoint.pt"
    last_frames = 0
    for attempt in range(3):
        cmd = ([sys.executable, str(recipe), *args] if attempt == 0
               else [sys.executable, str(recipe), "--resume", str(run_dir)])
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 180
        while time.time() < deadline and proc.poll() is None:
            if ckpt.exists() and load_checkpoint(ckpt)["frames"] > last_frames:
                break
            time.sleep(0.1)
        time.sleep(rng.uniform(0.0, 1.5))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        state = load_checkpoint(ckpt)  # never corrupted
        assert state["frames"] >= last_frames
        last_frames = state["frames"]
        if last_frames >= 3072:
            break
    if last_frames < 3072 or not (run_dir / "metrics.json").exists():  # killed before the final artefacts
        done = subprocess.run([sys.executable, str(recipe), "--resume", str(run_dir)], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
    history = json.loads((run_dir / "metrics.json").read_text())["history"]
    assert [r["frames"] for r in history] == list(range(0, 3073, 256))
    assert [r["iteration"] for r in history] == list(range(len(history)))


@pytest.mark.parametrize("sections, what, key", [
    ({"sac": {"lr": 3e-4}, "discriminator": {"lr": 1e-3}}, "sac", "sac.lr"),
    ({"sac": {"lr": 3e-4}, "discriminator": {"lr": 1e-3}}, "discriminator", "discriminator.lr"),
    ({"ppo": {"lr": 3e-4}, "discriminator": {"lr": 1e-3}}, "ppo", "ppo.lr"),
    ({"optim": {"lr": 3e-4}}, "fm_ppo", "optim.lr"),
])
def test_the_nan_guard_advises_the_learning_rate_of_the_loss_that_failed(tmp_path, sections, what, key):
    # a SAC run was told to lower ppo.lr, a key it does not have
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    from torchrl_fmirl.training.run import NonFiniteLossError

    run, _, _ = _tiny_run(tmp_path / "run", allow_resume=False)
    run.cfg = OmegaConf.merge(run.cfg, sections)
    run.begin_iteration(10)
    run.checkpoint()
    with pytest.raises(NonFiniteLossError, match=rf"--resume {tmp_path / 'run'} {key}=\.\.\.\)"):
        run.total_loss(TensorDict({"loss_x": torch.tensor(float("nan"))}, []), what)
