"""The hand-fused SAC update (``make_expert_sac(..., fast=True)``, :class:`FastSACUpdate`) against
the torchrl path it replaces (``SACLoss`` forward + autograd + ``Adam.step`` + ``SoftUpdate.step``).

Both paths start from identical parameters (same seed), see the same batch and the same random
draws (``torch.manual_seed`` before each step: the fast path draws the next-state noise, then the
current one, in ``SACLoss``'s order). Compared: the step's ``loss_actor`` / ``loss_qvalue`` /
``loss_alpha`` / ``alpha`` / ``entropy`` at every step and every parameter, target parameter and
Adam moment after N=3 steps.

Tolerances. In float64 both paths agree to ~1e-14 (only the order of floating-point operations
differs: one fused ``bmm`` over both Q-nets, a 2B-row actor matmul, closed-form gradients, fused
Adam); we allow 1e-9, far below any real bug: a wrong soft-update tau shifts the target critics by
~1e-6 after one step, a wrong target entropy moves ``log_alpha`` by ~lr = 3e-4, a missing done-mask
changes the critic loss by O(1) (``test_comparison_catches_bugs`` checks that each of these fails).
In float32 (the trainer's dtype) rounding is ~1e-7 relative, and Adam's first steps (≈ lr·sign(g))
do not amplify it except for gradients within rounding of 0: losses rtol 1e-5, parameters atol 1e-5
(3% of one Adam step).
"""
from __future__ import annotations

import copy
import io

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_fmirl.experts.rl import (
    CHECKPOINT_DIR,
    FastSACUpdate,
    make_expert_sac,
    make_sac_actor,
    make_sac_qvalue,
    sac_step,
)

LOSS_KEYS = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


def build(obs_dim, act_dim, hidden, fast, dtype=torch.float64, low=-1.0, high=1.0, tau=0.005, compile=False):
    torch.manual_seed(0)  # identical initial parameters for both paths
    actor = make_sac_actor(obs_dim, act_dim, hidden, low, high).to(dtype)
    qvalue = make_sac_qvalue(obs_dim, act_dim, hidden).to(dtype)
    spec = Bounded(torch.as_tensor(low, dtype=dtype).expand(act_dim),
                   torch.as_tensor(high, dtype=dtype).expand(act_dim), shape=(act_dim,), dtype=dtype)
    loss, target, optim = make_expert_sac(actor, qvalue, spec, tau=tau, fast=fast, compile=compile)
    return actor, (loss, target, optim)


def make_batch(obs_dim, act_dim, batch, dtype=torch.float64, seed=1):
    g = torch.Generator().manual_seed(seed)
    terminated = torch.rand(batch, 1, generator=g) < 0.3  # a done-mask that matters
    truncated = torch.rand(batch, 1, generator=g) < 0.1
    return TensorDict({
        "observation": torch.randn(batch, obs_dim, generator=g, dtype=dtype),
        "action": torch.rand(batch, act_dim, generator=g, dtype=dtype) * 2 - 1,
        "next": {"observation": torch.randn(batch, obs_dim, generator=g, dtype=dtype),
                 "reward": torch.randn(batch, 1, generator=g, dtype=dtype),
                 "done": terminated | truncated, "terminated": terminated},
    }, [batch])


def run(sac, batches, fast, seed=10):
    outs = []
    for i, batch in enumerate(batches):
        torch.manual_seed(seed + i)
        out = sac_step(*sac, batch.clone(), fast=fast)
        outs.append({k: out[k].detach().clone() for k in LOSS_KEYS})
    return outs


def close(actual, expected, rtol, atol, what):
    """``assert_close`` at (rtol, atol), at least float32 rounding (1e-6) for float32 tensors: SACLoss
    keeps ``log_alpha`` (hence ``alpha`` and its Adam state) in float32 even for float64 networks."""
    if actual.dtype != torch.float64:
        rtol, atol = max(rtol, 1e-6), max(atol, 1e-6)
    torch.testing.assert_close(actual, expected, rtol=rtol, atol=atol, msg=lambda m: f"{what}: {m}")


def assert_same(plain, fast, plain_outs, fast_outs, rtol, atol):
    for step, (op, of) in enumerate(zip(plain_outs, fast_outs)):
        for k in LOSS_KEYS:
            close(of[k], op[k], rtol, atol, f"step {step} {k}")
    sp, sf = plain[0].state_dict(), fast[0].state_dict()
    assert list(sp) == list(sf)
    for k in sp:  # parameters, target critics, buffers
        close(sf[k], sp[k], 0.0, atol, k)
    op_state, of_state = plain[2].state_dict()["state"], fast[2].state_dict()["state"]
    assert op_state.keys() == of_state.keys()
    for i in op_state:
        assert float(of_state[i]["step"]) == float(op_state[i]["step"])
        for k in ("exp_avg", "exp_avg_sq"):
            close(of_state[i][k], op_state[i][k], rtol, atol, f"adam state {i} {k}")


CASES = {  # obs_dim, act_dim, hidden, batch, low, high
    "bounds_pm1": (5, 3, (32, 32), 30, -1.0, 1.0),  # batch * act_dim not a multiple of 16 (RNG layout)
    "scaled_bounds_3_layers": (4, 2, (16, 24, 16), 20, [-2.0, 0.0], [1.0, 0.5]),  # TanhNormal's affine part
}


@pytest.mark.parametrize("case", list(CASES))
def test_fast_matches_torchrl_float64(case):
    obs_dim, act_dim, hidden, batch, low, high = CASES[case]
    _, plain = build(obs_dim, act_dim, hidden, fast=False, low=low, high=high)
    _, fast = build(obs_dim, act_dim, hidden, fast=True, low=low, high=high)
    batches = [make_batch(obs_dim, act_dim, batch, seed=s) for s in (1, 2, 3)]
    assert_same(plain, fast, run(plain, batches, fast=False), run(fast, batches, fast=None), rtol=1e-9, atol=1e-9)


def test_fast_matches_torchrl_float32_trainer_sizes():
    """Hopper sizes, the recipe's dtype and batch: 256x256 nets, batch 256."""
    _, plain = build(11, 3, (256, 256), fast=False, dtype=torch.float32)
    _, fast = build(11, 3, (256, 256), fast=True, dtype=torch.float32)
    batches = [make_batch(11, 3, 256, dtype=torch.float32, seed=s) for s in (1, 2, 3)]
    assert_same(plain, fast, run(plain, batches, fast=False), run(fast, batches, fast=None), rtol=1e-5, atol=1e-5)


def test_compiled_fast_path_matches_torchrl():
    """``compile=True`` (torch.compile of the gradient computation; ~10-30 s of compilation)."""
    obs_dim, act_dim, hidden, batch, low, high = CASES["scaled_bounds_3_layers"]
    _, plain = build(obs_dim, act_dim, hidden, fast=False, low=low, high=high)
    _, fast = build(obs_dim, act_dim, hidden, fast=True, low=low, high=high, compile=True)
    assert fast[0].__dict__["_fmirl_fast_update"].compiled
    batches = [make_batch(obs_dim, act_dim, batch, seed=s) for s in (1, 2, 3)]
    assert_same(plain, fast, run(plain, batches, fast=False), run(fast, batches, fast=None), rtol=1e-9, atol=1e-9)


def test_a_failed_compile_runs_the_update_eagerly(broken_compile):
    """--compile-update (the trainer's default) where inductor cannot compile: a warning, then the
    eager fast update, the same steps as torchrl's."""
    obs_dim, act_dim, hidden, batch, low, high = CASES["scaled_bounds_3_layers"]
    _, plain = build(obs_dim, act_dim, hidden, fast=False, low=low, high=high)
    _, fast = build(obs_dim, act_dim, hidden, fast=True, low=low, high=high, compile=True)
    batches = [make_batch(obs_dim, act_dim, batch, seed=s) for s in (1, 2, 3)]
    with pytest.warns(RuntimeWarning, match="--compile-update: .* runs eagerly"):
        out = run(fast, batches, fast=None)
    assert not fast[0].__dict__["_fmirl_fast_update"].compiled
    assert_same(plain, fast, run(plain, batches, fast=False), out, rtol=1e-9, atol=1e-9)


def test_shipped_walker2d_checkpoint_resumes_on_fast_path():
    """The shipped resumable Walker2d state (trained weights, Adam moments) loads into the fast path,
    whose first step matches the torchrl path's from the same state (float32)."""
    path = CHECKPOINT_DIR / "resume" / "walker2d_sac_checkpoint.pt"
    if not path.is_file():
        pytest.skip(f"no {path}")
    state = torch.load(path, map_location="cpu", weights_only=True)
    w_in = state["loss"]["actor_network_params.module.0.module.0.0.weight"]
    w_out = state["loss"]["actor_network_params.module.0.module.0.4.weight"]
    obs_dim, act_dim, hidden = w_in.shape[1], w_out.shape[0] // 2, tuple(state["args"]["hidden"])
    sacs = []
    for fast in (False, True):
        _, sac = build(obs_dim, act_dim, hidden, fast=fast, dtype=torch.float32)
        own = copy.deepcopy(state)  # Optimizer.load_state_dict keeps the given tensors: one copy each
        sac[0].load_state_dict(own["loss"])
        sac[2].load_state_dict(own["optim"])
        sacs.append(sac)
    batches = [make_batch(obs_dim, act_dim, 256, dtype=torch.float32, seed=s) for s in (1, 2)]
    outs = [run(sacs[0], batches, fast=False), run(sacs[1], batches, fast=None)]
    assert_same(sacs[0], sacs[1], *outs, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("bug", ["target_entropy", "done_mask", "tau"])
def test_comparison_catches_bugs(bug):
    """The float64 comparison fails on a fast path with a wrong target entropy, one that ignores the
    done-mask, or one with a wrong soft-update tau."""
    obs_dim, act_dim, hidden, batch, low, high = CASES["bounds_pm1"]
    _, plain = build(obs_dim, act_dim, hidden, fast=False)
    _, fast = build(obs_dim, act_dim, hidden, fast=True, tau=0.01 if bug == "tau" else 0.005)
    batches = [make_batch(obs_dim, act_dim, batch, seed=s) for s in (1, 2, 3)]
    fast_batches = batches
    if bug == "target_entropy":
        fast[0]._target_entropy.fill_(-act_dim / 2)
    elif bug == "done_mask":
        fast_batches = [b.clone() for b in batches]
        for b in fast_batches:
            b["next", "terminated"].zero_()
    plain_outs, fast_outs = run(plain, batches, fast=False), run(fast, fast_batches, fast=None)
    with pytest.raises(AssertionError):
        assert_same(plain, fast, plain_outs, fast_outs, rtol=1e-9, atol=1e-9)


def test_fast_path_keeps_modules_and_checkpoints():
    """Same parameter objects (the exported actor is the trained one), same state-dict keys, and a
    checkpoint of the plain path resumes on the fast one exactly as the plain path continues."""
    obs_dim, act_dim, hidden, batch = 5, 3, (32, 32), 30
    actor_p, plain = build(obs_dim, act_dim, hidden, fast=False)
    actor_f, fast = build(obs_dim, act_dim, hidden, fast=True)
    assert isinstance(fast[0].__dict__.get("_fmirl_fast_update"), FastSACUpdate)
    assert "_fmirl_fast_update" not in plain[0].__dict__
    loss_params = {id(p) for p in fast[0].parameters()}
    assert all(id(p) in loss_params for p in actor_f.parameters())
    assert list(actor_f.state_dict()) == list(actor_p.state_dict())
    assert list(fast[0].state_dict()) == list(plain[0].state_dict())
    batches = [make_batch(obs_dim, act_dim, batch, seed=s) for s in (1, 2, 3)]
    run(plain, batches[:2], fast=False)
    buf = io.BytesIO()  # what train_expert.py's save_checkpoint / load_checkpoint round trip does
    torch.save({"loss": plain[0].state_dict(), "optim": plain[2].state_dict()}, buf)
    buf.seek(0)
    ckpt = torch.load(buf, weights_only=True)
    # a fresh fast set resumes from the plain checkpoint (what train_expert.py --resume does)
    actor_r, resumed = build(obs_dim, act_dim, hidden, fast=True, dtype=torch.float64)
    resumed[0].load_state_dict(ckpt["loss"])
    resumed[2].load_state_dict(ckpt["optim"])
    assert all(id(p) in {id(q) for q in resumed[0].parameters()} for p in actor_r.parameters())
    out_p, out_r = run(plain, batches[2:], fast=False, seed=20), run(resumed, batches[2:], fast=None, seed=20)
    assert_same(plain, resumed, out_p, out_r, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(actor_r.state_dict(), actor_p.state_dict(), rtol=0, atol=1e-9)
    # and the fast path's checkpoint has the plain one's structure
    assert fast[2].state_dict()["param_groups"] == plain[2].state_dict()["param_groups"]


def test_fallbacks(caplog):
    obs_dim, act_dim, hidden, batch = 5, 3, (32, 32), 30
    _, plain = build(obs_dim, act_dim, hidden, fast=False)
    _, fast = build(obs_dim, act_dim, hidden, fast=True)
    # priority weights change what SACLoss computes: the fast path steps aside
    weighted = make_batch(obs_dim, act_dim, batch)
    weighted["priority_weight"] = torch.rand(batch, dtype=torch.float64)
    with caplog.at_level("INFO", logger="torchrl_fmirl"):
        assert not fast[0].__dict__["_fmirl_fast_update"].supports(weighted)
        assert not fast[0].__dict__["_fmirl_fast_update"].supports(weighted)
    # the reason is logged, once
    assert [r.getMessage() for r in caplog.records].count(
        "FastSACUpdate: the batch carries ['priority_weight'], which the fused update does not implement; "
        "such batches take torchrl's SACLoss path") == 1
    assert_same(plain, fast, run(plain, [weighted], fast=False), run(fast, [weighted], fast=None), rtol=1e-12,
                atol=1e-12)
    with pytest.raises(ValueError, match="no FastSACUpdate"):
        sac_step(*plain, make_batch(obs_dim, act_dim, batch), fast=True)
    with pytest.raises(ValueError, match="does not support"):
        FastSACUpdate(plain[0], plain[1], torch.optim.SGD(plain[0].parameters(), lr=0.1))
