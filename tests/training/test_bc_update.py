"""recipes/bc.py's gradient step (torchrl_fmirl/training/bc_update.py): the fast path (plain tensors,
fused Adam, torch.compile) computes what the loss module on TensorDict minibatches does.

Each check runs several steps from one seed on both paths and compares the losses and the
parameters; tolerances cover float reordering only (a changed draw, a wrong row or a missing
normalization moves the loss by far more, which the "differs" checks confirm)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_fmirl.baselines import make_bc_loss, make_bc_policy
from torchrl_fmirl.training.bc_update import BCUpdate, make_bc_update

ROOT = Path(__file__).resolve().parents[2]
DS, DA = 5, 2


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _demos(n=60, seed=1):
    g = torch.Generator().manual_seed(seed)
    # raw observations far from N(0, I): a path that skipped the normalization would differ
    return TensorDict({"observation": 3.0 + 5.0 * torch.randn(n, DS, generator=g),
                       "action": torch.rand(n, DA, generator=g) * 2 - 1}, [n])


def _run(kind, *, fast, fused_adam=False, compile=False, steps=6, seed=0, demos=None):
    """Losses and final parameters of ``steps`` BC steps from ``seed``."""
    torch.manual_seed(0)
    demos = _demos() if demos is None else demos
    extra = {"steps": 8} if kind == "fp" else {"num_steps": 8}
    policy = make_bc_policy(kind, DS, DA, hidden_dim=32, num_layers=2, num_time_frequencies=4, **extra)
    policy.module.fit_normalization(demos["observation"])
    loss = make_bc_loss(policy)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2, fused=fused_adam or None)
    update = BCUpdate(loss, opt, demos, batch_size=16, max_grad_norm=0.5, fast=fast, compile=compile)
    torch.manual_seed(seed)
    losses = []
    for _ in range(steps):
        value = update.loss()
        update.apply(value)
        losses.append(float(value.detach()))
    return torch.tensor(losses), [p.detach().clone() for p in loss.parameters()]


def _assert_same(a, b, atol):
    torch.testing.assert_close(a[0], b[0], atol=atol, rtol=atol)
    for pa, pb in zip(a[1], b[1]):
        torch.testing.assert_close(pa, pb, atol=atol, rtol=atol)


@pytest.mark.parametrize("kind", ["fp", "dp"])
def test_fast_step_matches_the_loss_module(kind):
    """Same rows, same draws (a_0 and t / k and ε), same normalization: equal to float rounding."""
    _assert_same(_run(kind, fast=False), _run(kind, fast=True), atol=1e-6)


@pytest.mark.parametrize("kind", ["fp", "dp"])
def test_fused_adam_matches_plain_adam(kind):
    _assert_same(_run(kind, fast=False), _run(kind, fast=True, fused_adam=True), atol=1e-5)


def test_the_comparison_sees_another_draw():
    """The equality above is not vacuous: another seed (other rows and noise) differs."""
    a, b = _run("fp", fast=False), _run("fp", fast=True, seed=1)
    assert not torch.allclose(a[0], b[0], atol=1e-3)


def test_compiled_step_matches_plain():
    """torch.compile of the loss and its backward; the draws stay eager, so the numbers match."""
    _assert_same(_run("fp", fast=False, steps=3), _run("fp", fast=True, fused_adam=True, compile=True, steps=3),
                 atol=1e-4)


def test_compile_failure_falls_back_to_eager(broken_compile):
    with pytest.warns(RuntimeWarning, match="runs eagerly"):
        fast = _run("fp", fast=True, compile=True)
    _assert_same(_run("fp", fast=False), fast, atol=1e-6)


def test_rejects_what_it_cannot_step():
    demos = _demos()
    policy = make_bc_policy("fp", DS, DA, hidden_dim=16, num_layers=1)
    opt = torch.optim.Adam(policy.parameters())
    with pytest.raises(ValueError, match="reduction='mean'"):
        BCUpdate(make_bc_loss(policy, reduction="sum"), opt, demos, 8, None)
    with pytest.raises(ValueError, match="batch_size"):
        BCUpdate(make_bc_loss(policy), opt, demos, 0, None)
    with pytest.raises(ValueError, match="non-empty"):
        BCUpdate(make_bc_loss(policy), opt, demos[:0], 8, None)


def test_config_switches():
    """make_bc_update reads the speed section: fused Adam set on the optimizer, compile_bc auto by steps,
    a bad value named; no section: the plain path."""
    demos = _demos()
    policy = make_bc_policy("fp", DS, DA, hidden_dim=16, num_layers=1)

    def make(speed, steps=100):
        cfg = OmegaConf.create({"train": {"batch_size": 8, "max_grad_norm": 1.0, "steps": steps},
                                **({"speed": speed} if speed is not None else {})})
        opt = torch.optim.Adam(policy.parameters())
        return make_bc_update(cfg, make_bc_loss(policy), opt, demos), opt

    update, opt = make({"fused_bc": True, "fused_adam": True, "compile_bc": "auto"})
    assert update.fast and not update.compiled and opt.param_groups[0]["fused"]
    assert make({"fused_bc": True, "compile_bc": "auto"}, steps=10_000)[0].compiled
    update, opt = make(None)
    assert not update.fast and not opt.param_groups[0].get("fused")
    with pytest.raises(ValueError, match="speed.compile_bc"):
        make({"compile_bc": "yes"})


@pytest.mark.slow  # two subprocess runs of the recipe
def test_recipe_logs_the_same_losses_with_and_without_the_speed_switches(tmp_path):
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    rows = {}
    for name, extra in (("fast", []), ("plain", ["speed.fused_bc=false", "speed.fused_adam=false",
                                                  "speed.compile_bc=false",
                                                  "speed.inference_kernels=false"])):
        run_dir = tmp_path / name
        proc = subprocess.run(
            [sys.executable, str(ROOT / "recipes" / "bc.py"), "task=pointmaze", "policy=fp", "train.steps=40",
             "eval.interval_steps=20", "eval.episodes=1", "eval.final_episodes=1", "eval.num_envs=1",
             "task.max_episode_steps=20", "network.hidden_dim=32", "network.num_layers=2", "export=false",
             "logger.backend=", *extra, f"hydra.run.dir={run_dir}"],
            capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        rows[name] = json.loads((run_dir / "metrics.json").read_text())["history"]
    assert len(rows["fast"]) == len(rows["plain"]) > 0
    for rf, rp in zip(rows["fast"], rows["plain"]):
        assert rf["train/loss_bc"] == pytest.approx(rp["train/loss_bc"], rel=1e-4, abs=1e-6)
        if "eval/return_mean" in rf:  # the evaluation acts with and without the inference kernels
            assert rf["eval/return_mean"] == pytest.approx(rp["eval/return_mean"], rel=1e-4, abs=1e-4)
