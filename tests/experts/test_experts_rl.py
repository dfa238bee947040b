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
from torchrl_fmirl.training.checkpoint import save_checkpoint

ROOT = Path(__file__).resolve().parents[2]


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


@pytest.mark.parametrize("task", ["hopper", "walker2d", "hand_rotate", "antgoal"])
def test_shipped_rl_expert_demos(task):
    from torchrl_fmirl.data import episode_final_success, episode_returns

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
    if meta["metric"] == "success":  # collected with --successful-only: every kept episode ends in success
        assert "--successful-only" in meta["command"] and meta["collected_episodes"] >= meta["num_episodes"]
        assert episode_final_success(td).all() and meta["success_mean"] == 1.0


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
    assert (out / "learning_curve.png").stat().st_size > 0  # redrawn at each evaluation
    assert "done: frames=500 updates=400" in (out / "train.log").read_text()
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["frames"] == 500
    expert = load_sac_expert("hopper", path=tmp_path / "export" / "hopper_sac.pt")
    roll = make_env("hopper", seed=1).rollout(20, expert)
    assert roll["action"].abs().max() <= 1
    # the buffers of checkpoint.pt and checkpoint.prev.pt (frames 500 and 300), no leftovers
    assert [p.name.split(".")[1] for p in sorted(out.glob("replay_buffer*"))] == ["frames-300", "frames-500"]

    # --resume with other env knobs is refused: the buffer's rewards are the first env's
    other = subprocess.run([*cmd, "--resume", "--knob", "healthy_reward=2.0"], cwd=ROOT, capture_output=True,
                           text=True, timeout=120, env=env)
    assert other.returncode != 0 and "trained with env knobs {}" in other.stderr, other.stderr[-2000:]

    # --resume with the same knobs but another env (a task default changed since) is refused too
    saved = torch.load(out / "checkpoint.pt", weights_only=True)
    assert saved["env"] == {"horizon": 1000}
    saved["env"]["horizon"] = 900
    (tmp_path / "changed").mkdir()
    save_checkpoint(saved, tmp_path / "changed" / "checkpoint.pt")  # verified, as the tool writes its own
    changed = [*cmd, "--resume"]
    changed[changed.index("--output") + 1] = str(tmp_path / "changed")
    other = subprocess.run(changed, cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
    assert other.returncode != 0 and "{'horizon': (900, 1000)}" in other.stderr, other.stderr[-2000:]

    # --resume continues from the checkpoint with the saved replay buffer (no new warm-up)
    resume = [*cmd, "--resume"]
    resume[resume.index("--total-frames") + 1] = "700"
    proc = subprocess.run(resume, cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    log = (out / "train.log").read_text()
    assert "resumed from" in log and "replay buffer: 500 transitions restored" in log
    assert "done: frames=700 updates=600" in log  # 200 more frames, one update each
    assert torch.load(out / "checkpoint.pt", weights_only=True)["frames"] == 700

    # --init-from: a new run (other env knobs allowed) starts from those networks, with fresh frames and
    # buffer, and its updates wait for --init-random-frames of the loaded policy's own transitions
    warm = [*cmd, "--init-from", str(out / "checkpoint.pt"), "--knob", "healthy_reward=2.0", "--resume"]
    warm[warm.index("--output") + 1] = str(tmp_path / "warm")
    warm[warm.index("--total-frames") + 1] = "300"
    warm = warm[:warm.index("--export-dir")] + warm[warm.index("--export-dir") + 2:]
    proc = subprocess.run(warm, cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    log = (tmp_path / "warm" / "train.log").read_text()
    assert "trained 700 frames" in log and "done: frames=300 updates=200" in log
    assert json.loads((tmp_path / "warm" / "hopper_sac.json").read_text())["init_from"]["frames"] == 700
    # the same command again resumes the warm-started run instead of starting over from --init-from
    warm[warm.index("--total-frames") + 1] = "400"
    proc = subprocess.run(warm, cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    log = (tmp_path / "warm" / "train.log").read_text()
    assert log.count("trained 700 frames") == 1 and "done: frames=400 updates=300" in log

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


def _train_expert_module():
    spec = importlib.util.spec_from_file_location("train_expert", ROOT / "recipes" / "tools" / "train_expert.py")
    train = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(train)
    return train


def test_init_from_loads_every_network_and_refuses_other_sizes(tmp_path):
    from torchrl_fmirl.experts.rl import make_expert_sac, make_sac_actor, make_sac_qvalue
    from torchrl_fmirl.training import save_checkpoint

    env = make_env("hopper", seed=0)

    def loss(hidden):
        actor, qvalue = make_sac_actor(11, 3, hidden, [-1.0] * 3, [1.0] * 3), make_sac_qvalue(11, 3, hidden)
        return make_expert_sac(actor, qvalue, env.action_spec, gamma=0.99, tau=0.005, lr=3e-4, fast=True)[0]

    torch.manual_seed(0)
    trained = loss((16, 16))
    with torch.no_grad():
        trained.log_alpha.fill_(-3.0)
    save_checkpoint({"loss": trained.state_dict(), "frames": 1234}, tmp_path / "checkpoint.pt")
    torch.manual_seed(1)
    fresh = loss((16, 16))
    info = _train_expert_module().load_networks(fresh, str(tmp_path / "checkpoint.pt"))
    assert info == {"checkpoint": str(tmp_path / "checkpoint.pt"), "frames": 1234}
    # the actor, both Q-nets, their targets and the temperature: all of the loss's state
    assert all(torch.equal(v, trained.state_dict()[k]) for k, v in fresh.state_dict().items())
    with pytest.raises(SystemExit, match="checkpoint.pt: its networks do not fit"):
        _train_expert_module().load_networks(loss((8, 8)), str(tmp_path / "checkpoint.pt"))


def test_train_expert_keeps_the_actor_that_succeeds_most():
    # On a goal task a run that fails fast can have the better return (Ant-goal's -distance):
    # the exported "best" actor must be the one with the higher success rate.
    spec = importlib.util.spec_from_file_location("train_expert", ROOT / "recipes" / "tools" / "train_expert.py")
    train = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(train)
    best = {"return": -50.0, "success": 0.2}
    assert train.better(0.6, -120.0, best) and not train.better(0.1, -10.0, best)
    assert train.better(0.2, -40.0, best)  # equal success: the return decides
    assert train.better(0.0, -60.0, {"return": -float("inf"), "frames": 0})  # the first evaluation
    assert train.better(None, 5.0, {"return": 4.0}) and not train.better(None, 3.0, {"return": 4.0})


def test_select_expert_prefers_success_over_return_on_goal_tasks(tmp_path, monkeypatch):
    from tensordict import TensorDict

    spec = importlib.util.spec_from_file_location("select_expert", ROOT / "recipes" / "tools" / "select_expert.py")
    select = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(select)
    snaps = tmp_path / "run" / "snapshots"
    snaps.mkdir(parents=True)
    # "fast": fails quickly (a better -distance return), "slow": reaches the goal every time
    outcome = {"fast": (-20.0, [True, False]), "slow": (-60.0, [True, True])}
    for frames, name in ((10, "fast"), (20, "slow")):
        (snaps / f"antgoal_sac_{frames}.pt").write_bytes(name.encode())
        (snaps / f"antgoal_sac_{frames}.json").write_text(json.dumps(
            {"frames": frames, "eval_return_mean": outcome[name][0], "eval_success_mean": 0.5}))

    def episodes(env, policy, n):
        ret, success = outcome[policy]
        return TensorDict({"episode": torch.arange(2), "next": {"reward": torch.full((2, 1), ret),
                                                               "success": torch.tensor(success)[:, None]}}, [2])

    monkeypatch.setattr(select, "make_env", lambda task, seed: type("E", (), {"close": lambda self: None})())
    monkeypatch.setattr(select, "load_sac_expert", lambda task, pt: pt.read_bytes().decode())
    monkeypatch.setattr(select, "collect_episodes", episodes)
    info = select.main(["--run", str(tmp_path / "run"), "--task", "antgoal", "--top", "2", "--episodes", "2",
                        "--export-dir", str(tmp_path / "out")])
    assert info["selection"]["snapshot"] == "antgoal_sac_20.pt" and info["selection"]["success_mean"] == 1.0
    assert (tmp_path / "out" / "antgoal_sac.pt").read_bytes() == b"slow"


def _export_suboptimal_module():
    spec = importlib.util.spec_from_file_location("export_suboptimal",
                                                  ROOT / "recipes" / "tools" / "export_suboptimal_experts.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_suboptimal_levels_are_ascending_and_separated_on_the_re_evaluation():
    mod = _export_suboptimal_module()

    def row(name, mean, std):
        return {"name": name, "return_mean": mean, "return_std": std, "episodes": 50}

    scored = [row("a", 300, 50), row("b", 1500, 800), row("c", 1600, 100), row("d", 2700, 300),
              row("e", 3900, 500), row("f", 4000, 1300), row("g", 4850, 60)]
    chosen = mod.assign_levels(scored, [265, 1966, 2662, 4654], z=3.0)
    assert [r["name"] for r in chosen] == ["a", "c", "d", "g"]  # g: closest to 4654 and separated from d
    assert [r["target"] for r in chosen] == [265, 1966, 2662, 4654]
    # five levels: 4654 alone would take g (4,850), the closest; then nothing is left above it for
    # 5357. The joint assignment gives level 4 to f (4,000, closer to 4654 than e's 3,900 and
    # separated from both neighbours) and level 5 to g instead.
    chosen = mod.assign_levels(scored, [265, 1966, 2662, 4654, 5357], z=3.0)
    assert [r["name"] for r in chosen] == ["a", "c", "d", "f", "g"]
    # b (1,500 ± 800) and c (1,600 ± 100) are not separated: never two consecutive levels
    with pytest.raises(SystemExit, match="at most 2 of the nominees"):
        mod.assign_levels([row("a", 300, 50), row("b", 1500, 800), row("c", 1600, 100)], [265, 1500, 1600], z=3.0)
    # overlapping levels are refused: 3,900 ± 500 and 4,000 ± 1,300 differ by 0.5 standard errors
    with pytest.raises(SystemExit, match="at most 1 of the nominees"):
        mod.assign_levels([row("e", 3900, 500), row("f", 4000, 1300)], [3900, 4000], z=3.0)


def test_suboptimal_experts_are_exported_in_the_order_of_their_re_evaluation(tmp_path, monkeypatch):
    mod = _export_suboptimal_module()
    snaps = tmp_path / "run" / "snapshots"
    snaps.mkdir(parents=True)
    # training's 5-episode evaluations (noisy) vs the re-evaluation on 50 episodes
    own = {1000: 250.0, 2000: 2600.0, 3000: 900.0, 4000: 1400.0, 5000: 3900.0, 6000: 5000.0}
    again = {1000: 240.0, 2000: 1450.0, 3000: 1000.0, 4000: 2700.0, 5000: 3950.0, 6000: 4900.0}
    for frames, ret in own.items():
        name = snaps / f"walker2d_sac_{frames:07d}"
        torch.save({"w": torch.full((2,), float(frames))}, name.with_suffix(".pt"))
        name.with_suffix(".json").write_text(json.dumps(
            {"task": "walker2d", "frames": frames, "eval_return_mean": ret, "eval_return_std": 1.0}))

    class FakeEnv:
        def close(self):
            pass

    monkeypatch.setattr(mod, "make_env", lambda task, seed, num_envs: FakeEnv())
    monkeypatch.setattr(mod, "load_sac_expert", lambda task, pt: int(Path(pt).stem.rsplit("_", 1)[1]))
    monkeypatch.setattr(mod, "evaluate_policy", lambda env, frames, episodes, max_steps: {
        "return_mean": again[frames], "return_std": 100.0})
    chosen = mod.main(["--run", str(tmp_path / "run"), "--task", "walker2d", "--targets", "250", "1000", "1500",
                       "2700", "4900", "--candidates", "2", "--export-dir", str(tmp_path / "out")])
    assert [r["frames"] for r in chosen] == [1000, 3000, 2000, 4000, 6000]  # 2000: 2,600 in training, 1,450 now
    for k, frames in enumerate([1000, 3000, 2000, 4000, 6000], start=1):
        info = json.loads((tmp_path / "out" / f"walker2d_sac_id{k}.json").read_text())
        assert info["level_id"] == k and info["frames"] == frames
        assert info["level"]["return_mean"] == again[frames] and info["level"]["episodes"] == 50
        assert info["level"]["seed"] == 2000 and "--targets" in info["level"]["selected_by"]
        exported = torch.load(tmp_path / "out" / f"walker2d_sac_id{k}.pt", weights_only=True)
        assert exported["w"][0] == frames
    with pytest.raises(SystemExit, match="--candidates"):
        mod.main(["--run", str(tmp_path / "run"), "--task", "walker2d", "--candidates", "0",
                  "--export-dir", str(tmp_path / "o")])


def test_an_earlier_export_can_be_nominated_into_the_same_folder(tmp_path, monkeypatch):
    """The old ID 1 becomes the new ID 2 and a snapshot the new ID 1: the old ID 1 must be read
    before the new ID 1 is written over it."""
    mod = _export_suboptimal_module()
    snaps, out = tmp_path / "run" / "snapshots", tmp_path / "out"
    snaps.mkdir(parents=True)
    out.mkdir()
    torch.save({"w": torch.full((2,), 5000.0)}, snaps / "walker2d_sac_0005000.pt")
    (snaps / "walker2d_sac_0005000.json").write_text(json.dumps(
        {"task": "walker2d", "frames": 5000, "eval_return_mean": 1000.0, "eval_return_std": 1.0}))
    torch.save({"w": torch.full((2,), 1.0)}, out / "walker2d_sac_id1.pt")  # the earlier export
    (out / "walker2d_sac_id1.json").write_text(json.dumps(
        {"task": "walker2d", "frames": 1, "eval_return_mean": 100.0, "eval_return_std": 1.0, "level_id": 1,
         "selected_by": "python recipes/tools/export_suboptimal_experts.py --levels 5"}))
    again = {5000.0: 1000.0, 1.0: 3000.0}
    monkeypatch.setattr(mod, "make_env", lambda task, seed, num_envs: type("E", (), {"close": lambda self: None})())
    monkeypatch.setattr(mod, "load_sac_expert", lambda task, pt: float(torch.load(pt, weights_only=True)["w"][0]))
    monkeypatch.setattr(mod, "evaluate_policy", lambda env, w, episodes, max_steps: {
        "return_mean": again[w], "return_std": 10.0})
    mod.main(["--run", str(tmp_path / "run"), "--task", "walker2d", "--targets", "1000", "3000",
              "--extra-candidate", str(out / "walker2d_sac_id1.pt"), "--export-dir", str(out)])
    assert torch.load(out / "walker2d_sac_id1.pt", weights_only=True)["w"][0] == 5000.0
    assert torch.load(out / "walker2d_sac_id2.pt", weights_only=True)["w"][0] == 1.0  # the old ID 1
    info = json.loads((out / "walker2d_sac_id2.json").read_text())
    assert info["level"]["source"] == "walker2d_sac_id1.pt" and "selected_by" not in info  # not the old export's
    assert not list(out.glob("*.tmp"))


@pytest.mark.parametrize("kind", ["sac", "sac_id1", "sac_id5"])
def test_shipped_walker2d_experts_load_and_act(kind):
    from torchrl_fmirl.envs import make_env

    env = make_env("walker2d", seed=0)
    expert = make_expert("walker2d", kind, env)
    assert isinstance(expert, SACExpert) and expert.info["task"] == "walker2d"
    td = env.rollout(20, expert)
    assert td["action"].shape[-1] == 6 and torch.isfinite(td["action"]).all()


def test_shipped_walker2d_levels_are_ascending_and_separated():
    """The IDs' re-evaluations (export_suboptimal_experts.py): 50+ episodes each, ascending, every
    level 3 standard errors of the difference above the one below, spanning a few hundred to
    near the expert's return."""
    levels = [json.loads((CHECKPOINT_DIR / f"walker2d_sac_id{k}.json").read_text())["level"] for k in range(1, 6)]
    assert all(lv["episodes"] >= 50 for lv in levels)
    for lower, upper in zip(levels, levels[1:]):
        se = (lower["return_std"] ** 2 / lower["episodes"] + upper["return_std"] ** 2 / upper["episodes"]) ** 0.5
        assert upper["return_mean"] - lower["return_mean"] > 3 * se
    assert levels[0]["return_mean"] < 500 and levels[-1]["return_mean"] > 4000


def test_collect_demos_keeps_only_the_successful_episodes():
    from tensordict import TensorDict

    spec = importlib.util.spec_from_file_location("collect_demos", ROOT / "recipes" / "tools" / "collect_demos.py")
    collect = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(collect)
    td = TensorDict({"episode": torch.tensor([0, 0, 1, 1, 1, 2]), "x": torch.arange(6),
                     "next": {"success": torch.tensor([False, True, False, False, False, True])[:, None]}}, [6])
    out = collect.successful_episodes(td)  # episode 1 fails: its three transitions go
    assert out["x"].tolist() == [0, 1, 5] and out["episode"].tolist() == [0, 0, 1]
    with pytest.raises(SystemExit, match="no episode"):
        collect.successful_episodes(td[2:5])
