"""The behaviour-cloning baselines FP and DP (torchrl_fmirl.baselines): losses, actors, and a
subprocess smoke test of recipes/bc.py."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import ExplorationType, set_exploration_type

import conftest
from torchrl_fmirl.baselines import (
    DDPMBCLoss,
    FlowMatchingBCLoss,
    FlowMatchingBCPolicy,
    make_bc_loss,
    make_bc_policy,
    make_beta_schedule,
)

ROOT = Path(__file__).resolve().parents[2]
KINDS = ["fp", "dp"]
SMALL = {"hidden_dim": 64, "num_layers": 2, "num_time_frequencies": 8}


@pytest.fixture(autouse=True)
def one_thread():
    """Small MLPs: intra-op threads only add contention (on a busy 2-core machine 2 threads
    made a training step 8-27x slower)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def small_policy(kind, ds=3, da=2, steps=20, **kw):
    extra = {"steps": steps} if kind == "fp" else {"num_steps": steps}
    return make_bc_policy(kind, ds, da, low=-1.0, high=1.0, **SMALL, **extra, **kw)


def batch(n=32, ds=3, da=2, obs_key="observation", act_key="action"):
    return TensorDict({obs_key: torch.randn(n, ds), act_key: torch.rand(n, da) * 2 - 1}, batch_size=[n])


@pytest.mark.parametrize("kind", KINDS)
def test_loss_keys_set_keys_and_shapes(kind):
    torch.manual_seed(0)
    policy = small_policy(kind)
    loss = make_bc_loss(policy)
    assert isinstance(loss, FlowMatchingBCLoss if kind == "fp" else DDPMBCLoss)
    assert loss.in_keys == ["observation", "action"] and loss.out_keys == ["loss_bc"]
    out = loss(batch())
    assert set(out.keys()) == {"loss_bc"} and out["loss_bc"].shape == () and torch.isfinite(out["loss_bc"])

    loss.set_keys(observation=("expert", "obs"), action="expert_action")
    assert loss.in_keys == [("expert", "obs"), "expert_action"]
    td = TensorDict({"expert": {"obs": torch.randn(8, 3)}, "expert_action": torch.rand(8, 2)}, batch_size=[8])
    assert loss(td)["loss_bc"].shape == ()
    with pytest.raises(ValueError, match="not found"):
        loss(batch())  # the default keys are no longer read

    per_sample = make_bc_loss(policy, reduction="none")(batch(n=12).reshape(3, 4))["loss_bc"]
    assert per_sample.shape == (3, 4) and (per_sample >= 0).all()
    with pytest.raises(ValueError, match="trailing dimension"):
        make_bc_loss(policy)(batch(da=3))
    with pytest.raises(TypeError):
        (DDPMBCLoss if kind == "fp" else FlowMatchingBCLoss)(policy)


@pytest.mark.parametrize("kind", KINDS)
def test_gradients_reach_only_the_policy(kind):
    torch.manual_seed(0)
    policy = small_policy(kind)
    loss = make_bc_loss(policy)
    assert {id(p) for p in loss.parameters()} == {id(p) for p in policy.parameters()}
    encoder = torch.nn.Linear(3, 3)  # an upstream module producing the observation: must get nothing
    td = batch()
    td["observation"] = encoder(td["observation"])
    td["action"] = td["action"].requires_grad_(True)
    loss(td)["loss_bc"].backward()
    assert all(p.grad is None for p in encoder.parameters()) and td["action"].grad is None
    grads = {n: p.grad for n, p in policy.named_parameters()}
    assert all(g is not None and torch.isfinite(g).all() for g in grads.values())
    assert sum(float(g.abs().sum()) for g in grads.values()) > 0
    model = policy.module
    assert not any(b.requires_grad for b in model.buffers())  # statistics, bounds, schedule


@pytest.mark.parametrize("kind", KINDS)
def test_actor_contract_clipping_and_determinism(kind):
    torch.manual_seed(0)
    policy = small_policy(kind, steps=5)
    assert isinstance(policy, TensorDictModule)
    assert policy.in_keys == ["observation"] and policy.out_keys == ["action"]
    model = policy.module
    with torch.no_grad():  # push the output far outside the bounds
        model.field.head[1].bias.fill_(50.0)
    obs = torch.randn(64, 3) * 10
    td = policy(TensorDict(observation=obs, batch_size=[64]))
    assert td["action"].shape == (64, 2)
    assert (td["action"] <= 1).all() and (td["action"] >= -1).all()
    assert policy(TensorDict(observation=obs[0], batch_size=[]))["action"].shape == (2,)  # unbatched env
    with torch.no_grad():
        model.field.head[1].bias.zero_()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a, b = model(obs), model(obs)
    assert torch.equal(a, b)  # zero initial noise (and DDIM for DP): repeatable
    if kind == "fp":  # deterministic FP = integrating from a_0 = 0
        assert torch.allclose(model(obs, torch.zeros(64, 2)), a)
    with set_exploration_type(ExplorationType.RANDOM):
        assert not torch.equal(model(obs), model(obs))  # sampling


def test_normalization_uses_expert_statistics():
    policy = FlowMatchingBCPolicy(2, 1, steps=2, **SMALL)
    obs = torch.tensor([[1.0, 5.0], [3.0, 5.0]])
    policy.module.fit_normalization(obs)
    assert torch.allclose(policy.module.obs_loc, torch.tensor([2.0, 5.0]))
    assert torch.allclose(policy.module.obs_scale, torch.tensor([1.0, 1.0]))  # constant dim keeps scale 1
    assert torch.allclose(policy.module.normalize(obs), torch.tensor([[-1.0, 0.0], [1.0, 0.0]]))


def test_beta_schedules_reach_noise():
    for schedule in ("linear", "cosine"):
        for steps in (10, 100, 1000):
            betas = make_beta_schedule(steps, schedule)
            abar = torch.cumprod(1 - betas, 0)
            assert betas.shape == (steps,) and (betas > 0).all() and (betas < 1).all()
            assert abar[-1] < 1e-3 and (abar.diff() < 0).all()
    with pytest.raises(ValueError):
        make_beta_schedule(10, "quadratic")


# ------------------------------------------------------------------ 2-D toy, bimodal actions
MODE_X = 0.6


def toy_batch(n, generator):
    """State s ~ U[-1, 1]²; action = (±0.6 with probability ½ each, 0.5·s₀) + N(0, 0.03²)."""
    s = torch.rand(n, 2, generator=generator) * 2 - 1
    sign = torch.randint(2, (n,), generator=generator).float() * 2 - 1
    a = torch.stack((sign * MODE_X, 0.5 * s[:, 0]), -1) + 0.03 * torch.randn(n, 2, generator=generator)
    return TensorDict(observation=s, action=a, batch_size=[n])


@pytest.mark.parametrize("kind", KINDS)
def test_toy_loss_decreases_and_samples_are_bimodal(kind):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    policy = small_policy(kind, ds=2, da=2, steps=30)
    loss = make_bc_loss(policy)
    opt = torch.optim.Adam(loss.parameters(), lr=2e-3)
    eval_td = toy_batch(2048, torch.Generator().manual_seed(1))

    def eval_loss():
        torch.manual_seed(123)  # same noise for both evaluations
        with torch.no_grad():
            return float(loss(eval_td)["loss_bc"])

    before = eval_loss()
    for _ in range(600):
        out = loss(toy_batch(256, g))
        opt.zero_grad()
        out["loss_bc"].backward()
        opt.step()
    after = eval_loss()
    assert after < 0.7 * before, (before, after)

    state = torch.tensor([0.4, -0.2])
    torch.manual_seed(7)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actions = policy(TensorDict(observation=state.expand(2000, 2), batch_size=[2000]))["action"]
    right = (actions[:, 0] - MODE_X).abs() < 0.2
    left = (actions[:, 0] + MODE_X).abs() < 0.2
    near_mode = right | left
    assert near_mode.float().mean() > 0.85, near_mode.float().mean()  # mass on the two modes, not between
    frac_right = right.float().sum() / near_mode.float().sum()
    assert 0.35 < frac_right < 0.65, frac_right  # both modes, about equally
    # the second coordinate follows the state: 0.5 · s₀ = 0.2
    assert abs(float(actions[near_mode, 1].mean()) - 0.2) < 0.08
    # a unimodal regression (the conditional mean) would put everything at x ≈ 0
    assert float(actions[:, 0].abs().mean()) > 0.45


# ------------------------------------------------------------------ recipe smoke test
TINY = conftest.TINY["bc"]


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
@pytest.mark.parametrize("kind", KINDS)
def test_recipe_smoke_pointmaze(kind, tmp_path):
    run_dir = tmp_path / kind
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "bc.py"), "task=pointmaze", f"policy={kind}", *TINY,
         f"hydra.run.dir={run_dir}"],
        capture_output=True, text=True, timeout=120, env=env, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "final eval" in proc.stdout
    for name in ("checkpoint.pt", "metrics.json", "policy.pt2", "hydra/config.yaml"):
        assert (run_dir / name).exists(), name
    metrics = json.loads((run_dir / "metrics.json").read_text())
    summary = metrics["summary"]
    assert summary["policy"] == kind and summary["steps"] == 40
    from torchrl_fmirl.data import demonstration_digest

    assert summary["demos"]["name"] == "pointmaze" and summary["demos"]["manifest_sha256"] == demonstration_digest(
        "pointmaze")
    assert summary["env"]["gym_id"] == "torchrl_fmirl/PointMaze-v0"
    assert summary["env"]["settings"]["horizon"] == 400 and "cell_pairs" in summary["env"]["settings"]  # defaults too
    assert "eval/success_mean" in summary["final"] and summary["final"]["episodes"] == 2
    evals = [r for r in metrics["history"] if "eval/success_mean" in r]
    assert [r["step"] for r in evals] == [20, 40]  # every N steps and at the end
    assert all("train/loss_bc" in r for r in metrics["history"])
    assert (run_dir / "logs" / f"bc_{kind}_pointmaze_s0" / "scalars" / "train" / "loss_bc.csv").exists()
    ckpt = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert ckpt["step"] == 40 and "policy" in ckpt and "optimizer" in ckpt
    exported = torch.export.load(str(run_dir / "policy.pt2")).module()
    act = exported(torch.zeros(5, 6))
    assert act.shape == (5, 2) and (act.abs() <= 1).all()


@pytest.mark.slow  # subprocess smoke
def test_recipe_evaluates_in_the_env_of_its_knobs(tmp_path):
    # the paper's generalisation study evaluates cloned policies in envs wider than the demonstrated
    # one: env.knobs must reach the evaluation env (a recipe that ignored them would run 30-step episodes)
    run_dir = tmp_path / "knobs"
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "bc.py"), "task=pointmaze", "policy=fp", *TINY, "export=false",
         "+env.knobs.horizon=7", f"hydra.run.dir={run_dir}"],
        capture_output=True, text=True, timeout=120, env=env, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    final = json.loads((run_dir / "metrics.json").read_text())["summary"]["final"]
    assert 1 <= final["eval/length_mean"] <= 7


@pytest.mark.slow  # subprocess smoke
def test_resume_refuses_a_checkpoint_whose_env_the_code_now_builds_differently(tmp_path):
    # the config holds only the knobs given: without the env record in the checkpoint, a builder
    # default changed between the two halves would silently train the rest on another task
    from torchrl_fmirl.training.checkpoint import load_checkpoint, save_checkpoint

    run_dir = tmp_path / "run"
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}

    def run(steps: int) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, str(ROOT / "recipes" / "bc.py"), "task=pointmaze", "policy=fp", *TINY, "export=false",
             f"train.steps={steps}", f"hydra.run.dir={run_dir}"],
            capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)

    first = run(20)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    ckpt = load_checkpoint(run_dir / "checkpoint.pt")
    assert ckpt["env"]["settings"]["horizon"] == 400  # what the code built then
    ckpt["env"]["settings"]["horizon"] = 500  # as if that code's default had been 500
    save_checkpoint(ckpt, run_dir / "checkpoint.pt", recipe="bc")
    (run_dir / "metrics.json").unlink()  # as if killed before the end
    second = conftest.run_recipe("bc", ["--resume", str(run_dir)], tiny=False, check=False)
    assert second.returncode != 0
    assert "builds the run's env differently (horizon: 500 -> 400)" in second.stdout + second.stderr
    assert load_checkpoint(run_dir / "checkpoint.pt")["step"] == 20  # nothing trained on, nothing written over


def _history(run_dir: Path) -> list[dict]:
    """The logged rows of a finished run, without the timings (which differ from run to run)."""
    rows = json.loads((run_dir / "metrics.json").read_text())["history"]
    return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in rows]


@pytest.mark.slow  # three subprocess runs of the recipe
def test_a_run_directory_holding_a_run_is_refused_and_resume_continues_it_exactly(tmp_path):
    """A BC run killed right after a checkpoint (its directory as the uninterrupted run's at step 20:
    checkpoint.pt = that run's backup, CSV rows past it, no metrics.json) is refused by a fresh start
    into it (which would take over its history), and ``--resume`` continues it into the uninterrupted
    run's history, row for row."""
    from torchrl_fmirl.training.checkpoint import load_checkpoint

    full, killed = tmp_path / "full", tmp_path / "killed"
    conftest.run_recipe("bc", ["task=pointmaze", "policy=fp", "export=false"], full)
    shutil.copytree(full, killed)
    (killed / "checkpoint.prev.pt").replace(killed / "checkpoint.pt")
    (killed / "metrics.json").unlink()
    assert load_checkpoint(killed / "checkpoint.pt")["step"] == 20
    fresh = conftest.run_recipe("bc", ["task=pointmaze", "policy=fp", "export=false"], killed, check=False)
    assert fresh.returncode != 0
    assert "already holds a run (checkpoint.pt)" in fresh.stdout + fresh.stderr
    assert f"--resume {killed}" in fresh.stdout + fresh.stderr
    assert load_checkpoint(killed / "checkpoint.pt")["step"] == 20 and not (killed / "metrics.json").exists()
    resumed = conftest.run_recipe("bc", ["--resume", str(killed)], tiny=False)
    assert f"resumed {killed} at step 20 from checkpoint.pt" in resumed.stdout + resumed.stderr
    assert _history(killed) == _history(full) and [r["step"] for r in _history(full)] == [20, 40]


NAN_AFTER = """
import sys
import torch
import torchrl_fmirl.training.bc_update as bc_update
real, calls = bc_update.BCUpdate.loss, [0]
def loss(self):  # the loss of the 26th step (step 25) on is NaN, as after a diverging update
    calls[0] += 1
    return real(self) * (float("nan") if calls[0] > 25 else 1.0)
bc_update.BCUpdate.loss = loss
sys.path.insert(0, "recipes")
import bc
sys.argv = ["recipes/bc.py", *sys.argv[1:]]
bc.cli()
"""


@pytest.mark.slow  # a subprocess run of the recipe
def test_a_nan_loss_keeps_the_last_good_checkpoint(tmp_path):
    """A NaN loss_bc at step 25 stops the run naming the step and the last good checkpoint (step 20),
    which is not written over (nor its backup); the live state goes to checkpoint.nonfinite.pt. Catches
    the recipe checkpointing, or applying, a step whose loss is NaN."""
    from torchrl_fmirl.training.checkpoint import load_checkpoint

    run_dir = tmp_path / "run"
    env = {**os.environ, **conftest.RECIPE_ENV}
    proc = subprocess.run([sys.executable, "-c", NAN_AFTER, "task=pointmaze", "policy=fp", *TINY, "export=false",
                           f"hydra.run.dir={run_dir}"], capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "NonFiniteLossError" in out, out[-3000:]
    assert "loss_bc = nan at step 25; the last good checkpoint" in out and "(step 20) was not written over" in out
    assert "checkpoint.nonfinite.pt" in out and "train.lr" in out
    good = load_checkpoint(run_dir / "checkpoint.pt")
    assert good["step"] == 20 and all(torch.isfinite(v).all() for v in good["policy"].values()
                                      if torch.is_tensor(v) and v.is_floating_point())
    assert not (run_dir / "checkpoint.prev.pt").exists() and not (run_dir / "metrics.json").exists()
    assert load_checkpoint(run_dir / "checkpoint.nonfinite.pt")["step"] == 25  # where the loss went NaN


@pytest.mark.parametrize("time_embedding", ["sinusoidal", "two_feature"])
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("mode", [ExplorationType.DETERMINISTIC, ExplorationType.RANDOM])
def test_fast_inference_acts_as_the_full_field(kind, mode, time_embedding):
    """Acting without autograd conditions the field once per call (the state's share of the input
    projection, the time grid's embeddings): the same actions as one full field pass per step, up to
    float rounding, for the deterministic and the sampled chains (the same draws in the same order)."""
    torch.manual_seed(3)
    policy = small_policy(kind, ds=4, da=3, steps=25, time_embedding=time_embedding)
    with torch.no_grad():  # a field far from its init: weights and biases of order 1
        for p in policy.parameters():
            p.add_(0.3 * torch.randn_like(p))
    policy.module.fit_normalization(torch.randn(100, 4) * 2 + 1)
    obs = TensorDict({"observation": torch.randn(16, 4) * 2 + 1}, [16])
    acted = {}
    for fast in (True, False):
        policy.module.fast_inference = fast
        torch.manual_seed(7)
        with torch.no_grad(), set_exploration_type(mode):
            acted[fast] = policy(obs.clone())["action"]
    torch.testing.assert_close(acted[True], acted[False], atol=1e-5, rtol=1e-5)
    assert acted[True].std() > 0.05  # not a degenerate (clipped or constant) action set
    with torch.no_grad(), set_exploration_type(mode):  # another draw: the comparison can fail
        torch.manual_seed(8)
        other = policy(obs.clone())["action"]
    if mode == ExplorationType.RANDOM:
        assert not torch.allclose(other, acted[True], atol=1e-3)


@pytest.mark.parametrize("kind", KINDS)
def test_fast_inference_check_catches_a_wrong_time_grid(kind, monkeypatch):
    """The comparison above fails for a kernel conditioned on the time grid shifted by one step."""
    from torchrl_fmirl.baselines.action_models import StateConditionedField

    torch.manual_seed(3)
    policy = small_policy(kind, ds=4, da=3, steps=25)
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.3 * torch.randn_like(p))
    obs = TensorDict({"observation": torch.randn(16, 4)}, [16])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        policy.module.fast_inference = False
        full = policy(obs.clone())["action"]
        right = StateConditionedField.conditioned
        monkeypatch.setattr(StateConditionedField, "conditioned",
                            lambda self, o, times: right(self, o, times + 1.0 / 25))
        policy.module.fast_inference = True
        shifted = policy(obs.clone())["action"]
    assert not torch.allclose(shifted, full, atol=1e-5, rtol=1e-5)


def test_the_two_feature_time_embedding_barely_tells_times_apart():
    """The authors' FP time input (an MLP to 2 features, a LayerNorm over them) carries about one
    bounded feature: at initialization its 2 normalized features are ±(1, −1) up to the affine part
    at every t, against the sinusoidal embedding's distinct features. Catches the option building
    the sinusoidal embedding, or a LayerNorm over more than the 2 features."""
    from torchrl_fmirl.baselines.action_models import StateConditionedField, TwoFeatureTimeEmbedding

    torch.manual_seed(0)
    emb = TwoFeatureTimeEmbedding(8)
    t = torch.linspace(0, 1, 101)
    with torch.no_grad():
        two = emb.mlp(t.unsqueeze(-1))
    torch.testing.assert_close(two[:, 0], -two[:, 1], atol=1e-4, rtol=0)  # one feature, mirrored
    assert bool((two.abs() <= 1.0 + 1e-4).all())
    field = StateConditionedField(3, 2, 16, 1, time_embedding="two_feature")
    assert isinstance(field.time_embedding, TwoFeatureTimeEmbedding)
    with pytest.raises(ValueError, match="time_embedding must be"):
        StateConditionedField(3, 2, 16, 1, time_embedding="fourier")
