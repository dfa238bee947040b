"""RL-trained experts: the shipped Hopper SAC actor and demos, and a smoke run of the trainer."""
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_fmirl.data import available_demonstrations, load_demonstrations, load_metadata
from torchrl_fmirl.envs import TASKS, make_env
from torchrl_fmirl.experts import EXPERTS, make_expert
from torchrl_fmirl.experts.rl import CHECKPOINT_DIR, SACExpert, load_sac_expert

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def hopper_env():
    return make_env("hopper", seed=0)


def test_shipped_hopper_checkpoint(hopper_env):
    pt = CHECKPOINT_DIR / "hopper_sac.pt"
    assert pt.stat().st_size < 2 * 2**20
    state = torch.load(pt, map_location="cpu", weights_only=True)  # tensors only
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    info = json.loads(pt.with_suffix(".json").read_text())
    assert info["architecture"]["obs_dim"] == 11 and info["architecture"]["action_dim"] == 3
    assert "sac" in EXPERTS["hopper"]
    expert = make_expert("hopper", "sac", hopper_env)
    assert isinstance(expert, SACExpert)
    spec = hopper_env.action_spec
    td = expert(hopper_env.reset())
    assert td["action"].shape == spec.shape and td["action"].dtype == spec.dtype
    obs = torch.randn(64, 11) * 3
    from tensordict import TensorDict

    act = expert(TensorDict({"observation": obs}, [64]))["action"]
    assert act.shape == (64, 3) and torch.isfinite(act).all()
    assert (act >= spec.space.low).all() and (act <= spec.space.high).all()
    again = expert(TensorDict({"observation": obs}, [64]))["action"]
    assert torch.equal(act, again)  # deterministic
    roll = hopper_env.rollout(50, expert)
    assert torch.isfinite(roll["next", "reward"]).all()


@pytest.mark.parametrize("task", ["hopper", "walker2d"])
def test_shipped_rl_expert_demos(task):
    from torchrl_fmirl.data import episode_returns

    env = make_env(task, seed=0)
    assert task in available_demonstrations()
    td = load_demonstrations(task, env=env)
    meta = load_metadata(task)
    assert td.shape == (meta["num_transitions"],)
    assert meta["task"] == task and meta["env_id"] == TASKS[task].env_id
    assert meta["expert"] == "sac"
    # the command that collected the shipped set (recipes/tools/ since the tools moved there)
    script = meta["command"].split(" --task")[0]
    assert script in ("python recipes/collect_demos.py", "python recipes/tools/collect_demos.py")
    assert f"--task {task} --expert sac" in meta["command"]
    assert meta["num_episodes"] == td["episode"].unique().numel() >= 20
    assert (td["action"].abs() <= 1).all()
    returns = episode_returns(td).double()  # the metadata's statistics are those of the stored data
    assert abs(returns.mean().item() - meta["return_mean"]) < 1e-3 * abs(meta["return_mean"])
    assert abs(returns.std(unbiased=False).item() - meta["return_std"]) < 1e-3 * meta["return_std"] + 1e-6


def test_load_sac_expert_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="train_expert.py"):
        load_sac_expert("hopper", path=tmp_path / "nope.pt")


@pytest.mark.slow  # subprocess smoke
def test_train_expert_smoke(tmp_path):
    """~500 frames of the real trainer (tiny nets) in a subprocess; the export loads back."""
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "recipes" / "tools" / "train_expert.py"), "--task", "hopper",
           "--algo", "sac", "--total-frames", "500", "--seed", "0", "--output", str(out),
           "--frames-per-batch", "100", "--init-random-frames", "200", "--batch-size", "32", "--buffer-size", "1000",
           "--hidden", "32", "32", "--eval-every", "250", "--eval-episodes", "1",
           "--ckpt-every", "250", "--export-dir", str(tmp_path / "export")]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    history = json.loads((out / "eval.json").read_text())
    assert [h["frames"] for h in history] == [300, 500]  # evals at the first batch >= 250, then final
    assert "done: frames=500 updates=400" in (out / "train.log").read_text()
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["frames"] == 500
    expert = load_sac_expert("hopper", path=tmp_path / "export" / "hopper_sac.pt")
    roll = make_env("hopper", seed=1).rollout(20, expert)
    assert roll["action"].abs().max() <= 1
    # the buffers of checkpoint.pt and checkpoint.prev.pt (frames 500 and 300), no leftovers
    assert [p.name.split(".")[1] for p in sorted(out.glob("replay_buffer*"))] == ["frames-300", "frames-500"]

    # --resume continues from the checkpoint with the saved replay buffer (no new warm-up)
    resume = [*cmd, "--resume"]
    resume[resume.index("--total-frames") + 1] = "700"
    proc = subprocess.run(resume, cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    log = (out / "train.log").read_text()
    assert "resumed from" in log and "replay buffer: 500 transitions restored" in log
    assert "done: frames=700 updates=600" in log  # 200 more frames, one update each
    assert torch.load(out / "checkpoint.pt", weights_only=True)["frames"] == 700

    # select_expert: re-evaluate the 2 best snapshots on a selection seed, export the better one
    spec = importlib.util.spec_from_file_location("select_expert", ROOT / "recipes" / "tools" / "select_expert.py")
    select = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(select)
    info = select.main(["--run", str(out), "--task", "hopper", "--top", "2", "--episodes", "2", "--seed", "7",
                        "--export-dir", str(tmp_path / "selected")])
    candidates = info["selection"]["candidates"]
    assert len(candidates) == 2 and info["selection"]["snapshot"] in candidates
    assert round(info["selection"]["return_mean"], 1) == max(candidates.values())
    chosen = torch.load(tmp_path / "selected" / "hopper_sac.pt", weights_only=True)
    snap = torch.load(out / "snapshots" / info["selection"]["snapshot"], weights_only=True)
    assert all(torch.equal(chosen[k], snap[k]) for k in snap)
    assert load_sac_expert("hopper", path=tmp_path / "selected" / "hopper_sac.pt").info["selection"]["seed"] == 7


def test_suboptimal_experts_are_picked_at_spread_out_return_levels(tmp_path):
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("export_suboptimal",
                                                  ROOT / "recipes" / "tools" / "export_suboptimal_experts.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    snaps = tmp_path / "run" / "snapshots"
    snaps.mkdir(parents=True)
    returns = [250.0, 260.0, 900.0, 1400.0, 1500.0, 2600.0, 3900.0, 5000.0]
    for i, ret in enumerate(returns):
        name = snaps / f"walker2d_sac_{(i + 1) * 1000}"
        torch.save({"w": torch.full((2,), float(i))}, name.with_suffix(".pt"))
        name.with_suffix(".json").write_text(json.dumps(
            {"task": "walker2d", "frames": (i + 1) * 1000, "eval_return_mean": ret, "eval_return_std": 1.0}))
    chosen = mod.main(["--run", str(tmp_path / "run"), "--task", "walker2d", "--levels", "5",
                       "--export-dir", str(tmp_path / "out")])
    got = [r["eval_return_mean"] for r in chosen]
    assert got == sorted(got) and len(set(got)) == 5
    assert got[0] == 250.0 and got[-1] == 5000.0  # the weakest and the strongest are IDs 1 and 5
    assert got[2] in (2600.0,)  # closest to the middle target 2625
    for k in range(1, 6):
        info = json.loads((tmp_path / "out" / f"walker2d_sac_id{k}.json").read_text())
        assert info["level_id"] == k and (tmp_path / "out" / f"walker2d_sac_id{k}.pt").is_file()
    with pytest.raises(SystemExit, match="--levels"):
        mod.main(["--run", str(tmp_path / "run"), "--task", "walker2d", "--levels", "9",
                  "--export-dir", str(tmp_path / "o")])


@pytest.mark.parametrize("kind", ["sac", "sac_id1", "sac_id5"])
def test_shipped_walker2d_experts_load_and_act(kind):
    from torchrl_fmirl.envs import make_env

    env = make_env("walker2d", seed=0)
    expert = make_expert("walker2d", kind, env)
    assert isinstance(expert, SACExpert) and expert.info["task"] == "walker2d"
    td = env.rollout(20, expert)
    assert td["action"].shape[-1] == 6 and torch.isfinite(td["action"]).all()
    returns = [json.loads((CHECKPOINT_DIR / f"walker2d_sac_id{k}.json").read_text())["eval_return_mean"]
               for k in range(1, 6)]
    assert returns == sorted(returns)  # IDs 1..5 in ascending return
