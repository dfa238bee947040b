"""The speed switches of recipes/fmirl_ppo.py (its `speed:` section) compute what the plain path does.

- fused PPO epochs (``speed.fused_ppo``, torchrl_fmirl/training/ppo_update.py) vs the loss module on
  tensordict minibatches: the same logged losses and the same parameters after several epochs, on a
  fixed seed (same permutations, same generated pairs, same reparameterization noise), with and
  without the regularizer, for both ``fm.action`` modes, a last minibatch shorter than the others,
  the fused Adam kernel (``speed.fused_adam``) and ``torch.compile`` (``speed.compile_ppo``);
  tolerances cover float reordering only (a wrong term moves the losses by far more);
- the NaN/inf guard still stops the fused path before the optimizer step;
- flushing denormals (``speed.flush_denormal``) leaves the discriminator's updates as they were on
  data whose backward produces millions of denormal numbers;
- the batched envs (``speed.env_backend``: ``vector``, gymnasium's SyncVectorEnv under one torchrl
  wrapper, and ``lean``, one EnvBase doing the transforms' work inline) give exactly the transitions
  of the SerialEnv of GymEnvs for the same seed: observations, rewards, done/terminated/truncated,
  step counts, episode returns and success, across resets, with the recipe's ObservationNorm and
  action clip too; the lean collector policy (``speed.lean_policy``) collects the actor's batches;
- the whole recipe with the speed switches on and off logs the same losses.
"""
import contextlib
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_fmirl import FMRegularizedPPOLoss, make_student
from torchrl_fmirl.envs import make_env
from torchrl_fmirl.objectives import GeneratedPairPool
from torchrl_fmirl.training.ppo_update import FusedPPOUpdate, fused_supported, ppo_epochs, use_fused_adam
from torchrl_fmirl.training.run import (
    NonFiniteLossError,
    guarded_total_loss,
)

OBS, ACT = 11, 3


def _setup(fm_coeff=2.0, fm_action="mean", n=100, hidden=(32, 32), seed=0):
    """A student, its FM-regularized loss with a pool of generated pairs, Adam, and a batch with
    the keys GAE writes; the same numbers for the same seed."""
    torch.manual_seed(seed)
    actor, critic = make_student(OBS, ACT, hidden_sizes=hidden, observation_key="observation_norm")

    def sample(num):  # stands in for disc.sample: any pairs in the actor's input space
        return TensorDict({"observation": torch.randn(num, OBS), "action": torch.rand(num, ACT) * 2 - 1}, [num])

    pool = GeneratedPairPool(sample, 64)
    loss = FMRegularizedPPOLoss(actor, critic, fm_coeff=fm_coeff, generator=pool if fm_coeff > 0 else None,
                                num_generated=16, fm_action=fm_action, clip_epsilon=0.2, entropy_coeff=1e-2,
                                critic_coeff=0.5, normalize_advantage=True, loss_critic_type="l2")
    loss.set_keys(observation="observation_norm")
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    obs = torch.randn(n, OBS)
    with torch.no_grad():  # behaviour log-probs near the current policy's, so some ratios clip and some do not
        dist = actor.get_dist(TensorDict({"observation_norm": obs}, [n]))
        action = dist.sample()
        log_prob = dist.log_prob(action) + 0.3 * torch.randn(n)
    flat = TensorDict({"observation_norm": obs, "action": action, "action_log_prob": log_prob,
                       "advantage": torch.randn(n, 1), "value_target": torch.randn(n, 1)}, [n])
    if fm_coeff > 0:
        pool.refresh()
    return loss, opt, flat


def _total(out, what):
    return guarded_total_loss(out, what, 1, lambda: None)


def _run(fast: bool, *, fused_adam=None, compile=False, epochs=3, minibatch=32, **setup):
    loss, opt, flat = _setup(**setup)
    fused = None
    if fast:
        use_fused_adam(opt, fast if fused_adam is None else fused_adam)
        fused = FusedPPOUpdate(loss, opt, max_grad_norm=0.5, total_loss=_total, compile=compile)
    torch.manual_seed(123)  # the draws of the epochs: permutations, pool indices, regularizer noise
    row = ppo_epochs(loss, opt, flat, epochs=epochs, minibatch=minibatch, max_grad_norm=0.5, total_loss=_total,
                     fused=fused)
    return row, [p.detach().clone() for p in loss.parameters()]


def _assert_same(a, b, atol):
    (row_a, params_a), (row_b, params_b) = a, b
    assert row_a.keys() == row_b.keys()
    for key in row_a:
        assert row_a[key] == pytest.approx(row_b[key], rel=atol, abs=atol), key
    for pa, pb in zip(params_a, params_b):
        torch.testing.assert_close(pa, pb, atol=atol, rtol=atol)


@pytest.mark.parametrize("fm_coeff,fm_action", [(2.0, "mean"), (2.0, "sample"), (0.0, "mean")])
def test_fused_ppo_matches_plain(fm_coeff, fm_action):
    """100 rows in minibatches of 32 (the last one has 4), 3 epochs = 12 updates; the plain Adam on
    both sides, so only the loss path differs."""
    plain = _run(False, fm_coeff=fm_coeff, fm_action=fm_action)
    fast = _run(True, fused_adam=False, fm_coeff=fm_coeff, fm_action=fm_action)
    _assert_same(plain, fast, atol=1e-5)
    assert plain[0]["train/clip_fraction"] > 0  # the clipped branch is exercised
    if fm_coeff > 0:
        assert plain[0]["train/loss_fm_regularization"] > 0


def test_fused_ppo_differs_when_the_regularizer_action_differs():
    """The comparison above can fail: `sample` and `mean` give different losses on the same seed."""
    mean = _run(True, fused_adam=False, fm_action="mean")
    sample = _run(True, fused_adam=False, fm_action="sample")
    assert mean[0]["train/loss_fm_regularization"] != pytest.approx(sample[0]["train/loss_fm_regularization"],
                                                                     rel=1e-3)


def test_fused_adam_and_fused_ppo_match_plain():
    """The recipe's default fast path (fused PPO + fused Adam) vs the plain path with plain Adam."""
    _assert_same(_run(False), _run(True, fused_adam=True), atol=1e-5)


def test_compiled_ppo_matches_plain():
    """``torch.compile`` of the fused loss (two static shapes: 32 and the last 4 rows)."""
    _assert_same(_run(False), _run(True, fused_adam=True, compile=True), atol=1e-4)


def test_compile_failure_falls_back_to_eager(broken_compile):
    """speed.compile_ppo where inductor cannot compile (e.g. no C++ compiler): a warning, then the
    same updates eagerly."""
    with pytest.warns(RuntimeWarning, match="runs eagerly"):
        fast = _run(True, fused_adam=False, compile=True)
    _assert_same(_run(False), fast, atol=1e-5)


def test_fused_ppo_guard_stops_before_the_step():
    loss, opt, flat = _setup()
    flat["advantage"][3] = float("nan")
    before = [p.detach().clone() for p in loss.parameters()]
    fused = FusedPPOUpdate(loss, opt, max_grad_norm=0.5, total_loss=_total)
    with pytest.raises(NonFiniteLossError, match="loss_objective"):
        ppo_epochs(loss, opt, flat, epochs=1, minibatch=100, max_grad_norm=0.5, total_loss=_total, fused=fused)
    for p, q in zip(before, loss.parameters()):
        assert torch.equal(p, q)


def test_fused_ppo_rejects_what_it_does_not_compute():
    loss, opt, _ = _setup()
    assert fused_supported(loss) is None
    clipped = FMRegularizedPPOLoss(loss.actor_network, loss.critic_network, fm_coeff=0.0, clip_value=0.2)
    assert "clip_value" in fused_supported(clipped)
    with pytest.raises(ValueError, match="plain path"):
        FusedPPOUpdate(clipped, opt, max_grad_norm=0.5)
    # ClipPPOLoss options kept only in private attributes, read through public ones here
    asymmetric = FMRegularizedPPOLoss(loss.actor_network, loss.critic_network, fm_coeff=0.0, clip_epsilon=(0.1, 0.3))
    assert "asymmetric clip" in fused_supported(asymmetric)
    per_head = FMRegularizedPPOLoss(loss.actor_network, loss.critic_network, fm_coeff=0.0,
                                    entropy_coeff={"action": 0.01})
    assert "entropy coefficient map" in fused_supported(per_head)


TINY_FLOAT = torch.finfo(torch.float32).tiny  # the smallest normal float32


def _flushes_denormals() -> bool:
    """Whether float32 arithmetic on the calling thread flushes denormal results to 0."""
    return bool((torch.tensor([TINY_FLOAT]) / 4) == 0)


@contextlib.contextmanager
def _float_mode(flush: bool):
    """The process-wide state the denormal regime depends on, set here and restored after, so that
    no earlier test's leftovers change it: ``torch.set_flush_denormal`` switches only the calling
    thread, and intra-op worker threads keep the mode of the thread that started them, hence one
    thread (everything runs where the mode was set); float32 (``TINY_FLOAT`` is float32's);
    autograd on."""
    threads, dtype, was_flushing = torch.get_num_threads(), torch.get_default_dtype(), _flushes_denormals()
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float32)
    try:
        supported = torch.set_flush_denormal(flush)  # False where the CPU has no such mode
        assert _flushes_denormals() == (flush and supported), "the flush-denormal mode did not take effect"
        with torch.enable_grad():
            yield
    finally:
        torch.set_flush_denormal(was_flushing)
        torch.set_default_dtype(dtype)
        torch.set_num_threads(threads)


def _saturated_discriminator_updates(flush: bool, count_denormals: bool):
    """4 FM-discriminator updates (the recipe's Hopper config at the paper's logit scale) on agent
    data far from the expert, where the sigmoid saturates and the backward runs through denormal
    numbers. Returns the logged rows, the parameters after, and (``count_denormals``) the number of
    nonzero denormal entries and of gradients seen in the backward through the modules' outputs."""
    import functools

    from conftest import compose_recipe
    from torchrl_fmirl import components_from_config
    from torchrl_fmirl.data import load_demonstrations
    from torchrl_fmirl.training.steps import sample_rows, update_discriminator

    # the paper's logit scale (T = 0.1, summed squared errors): the separated batches saturate the sigmoid
    cfg = compose_recipe("task=hopper", "discriminator.temperature=0.1", "discriminator.dim_reduction=sum",
                         "discriminator.time_sampling=stratified")
    demos = load_demonstrations("hopper")[:4096]
    with _float_mode(flush):
        torch.manual_seed(0)
        parts = components_from_config(cfg, OBS, ACT)
        disc = parts.discriminator
        disc.fit_normalization(demos["observation"], demos["action"])
        opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
        n = 1024
        agent = TensorDict({"observation": demos["observation"][:n] + 3 * torch.randn(n, OBS),
                            "action": demos["action"][:n]}, [n])
        counts = {"denormals": 0, "gradients": 0}

        def tally(g):
            counts["gradients"] += 1
            counts["denormals"] += int(((g != 0) & (g.abs() < TINY_FLOAT)).sum())

        def count(module, inputs, output):
            if isinstance(output, torch.Tensor) and output.requires_grad:
                output.register_hook(tally)

        if count_denormals:
            for module in disc.modules():
                module.register_forward_hook(count)
        rows = [update_discriminator(parts.loss, opt, demos, functools.partial(sample_rows, agent), steps=1,
                                     batch_size=256, total_loss=_total) for _ in range(4)]
        return rows, [q.detach().clone() for q in disc.parameters()], counts


def test_flush_denormal_keeps_the_discriminator_updates():
    """speed.flush_denormal: the same discriminator losses and parameters on data whose backward
    produces denormals (the regime it speeds up: the first run counts them)."""
    plain_rows, plain_params, counts = _saturated_discriminator_updates(False, True)
    assert counts["denormals"] > 1000, counts  # {"gradients": 0}: the hooks saw no backward at all
    flushed_rows, flushed_params, _ = _saturated_discriminator_updates(True, False)
    for a, b in zip(plain_rows, flushed_rows):
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=1e-5, abs=1e-6), key
    for a, b in zip(plain_params, flushed_params):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


def _rollout(env, steps, policy=None):
    torch.manual_seed(7)  # the random actions
    return env.rollout(steps, policy, break_when_any_done=False)


def _assert_same_rollouts(a, b):
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), key


def _assert_same_specs(a, b):
    for name in ("full_observation_spec", "full_action_spec", "full_reward_spec", "full_done_spec", "full_state_spec"):
        assert getattr(a, name) == getattr(b, name), name


@pytest.mark.parametrize("backend,kind", [("vector", "VectorGymEnv"), ("lean", "LeanVectorEnv")])
@pytest.mark.parametrize("task,knobs", [("hopper", {"horizon": 40}), ("pointmaze", {"horizon": 30})])
def test_batched_env_gives_the_serial_env_transitions(task, knobs, backend, kind):
    """Same seed, same actions: every entry of every step equal (observations, rewards, the three
    done flags, step counts, episode returns, success), across terminations (Hopper falls under
    random actions), truncations (the short horizons) and the resets after them."""
    serial = make_env(task, num_envs=3, seed=11, **knobs)
    batched = make_env(task, num_envs=3, seed=11, backend=backend, **knobs)
    assert kind in (type(batched).__name__, type(getattr(batched, "base_env", batched)).__name__)
    _assert_same_specs(serial, batched)
    a, b = _rollout(serial, 100), _rollout(batched, 100)
    _assert_same_rollouts(a, b)
    assert a["next", "done"].sum() > 3  # resets happened: Hopper falls, the maze truncates at its horizon
    assert a["next", "terminated" if task == "hopper" else "truncated"].any()


def test_lean_env_with_the_recipe_transforms():
    """TaskEnvFactory (what the recipe's collector builds): the lean env's inline ObservationNorm
    (non-trivial statistics) and action clip (a policy acting far outside [-1, 1]) vs the
    torchrl transforms on the SerialEnv."""
    from tensordict.nn import TensorDictModule

    from torchrl_fmirl.training.task import TaskEnvFactory

    loc, scale = torch.randn(OBS), torch.rand(OBS) + 0.5
    serial = TaskEnvFactory("hopper", {}, 4, 9, loc, scale, "serial")()
    lean = TaskEnvFactory("hopper", {}, 4, 9, loc, scale, "lean")()
    _assert_same_specs(serial, lean)
    wild = TensorDictModule(lambda o: 3 * torch.randn(o.shape[0], ACT), in_keys=["observation_norm"],
                            out_keys=["action"])
    a, b = _rollout(serial, 120, wild), _rollout(lean, 120, wild)
    _assert_same_rollouts(a, b)
    assert (a["action"].abs() > 1).any()  # the clip mattered: the envs saw clipped actions, the data keeps the raw ones


def test_batched_envs_differ_for_another_seed():
    """The comparisons above can fail: another seed gives other transitions."""
    for backend in ("vector", "lean"):
        a = _rollout(make_env("hopper", num_envs=2, seed=11, backend=backend), 20)
        b = _rollout(make_env("hopper", num_envs=2, seed=12, backend=backend), 20)
        assert not torch.equal(a["observation"], b["observation"])


def test_lean_policy_collects_the_actor_batches():
    """speed.lean_policy: the recipe's collector (lean env) with LeanGaussianPolicy vs the
    ProbabilisticActor: the same batch, entry for entry (the same RNG draws for the actions)."""
    from torchrl_fmirl.training.collection import LeanGaussianPolicy
    from torchrl_fmirl.training.collectors import make_collector
    from torchrl_fmirl.training.task import (
        NORM_KEY,
        TaskEnvFactory,
    )

    batches = []
    for lean in (False, True):
        torch.manual_seed(0)
        actor, _ = make_student(OBS, ACT, hidden_sizes=(32, 32), observation_key=NORM_KEY)
        factory = TaskEnvFactory("hopper", {}, 2, 3, torch.zeros(OBS), torch.ones(OBS), "lean")
        torch.manual_seed(1)
        collector = make_collector(factory, LeanGaussianPolicy(actor) if lean else actor, frames_per_batch=128,
                                   total_frames=256)
        batches.append(torch.cat([b.reshape(-1) for b in collector]))
        collector.shutdown()
    _assert_same_rollouts(*batches)
    assert batches[0]["next", "done"].any()


def test_env_factory_reads_the_speed_switch():
    from omegaconf import OmegaConf

    from torchrl_fmirl.training.task import env_factory

    norm = type("Norm", (), {"loc": torch.zeros(11), "scale": torch.ones(11)})()
    cfg = OmegaConf.create({"task": {"name": "hopper"}, "env": {"knobs": {}}, "speed": {"env_backend": "lean"}})
    assert env_factory(cfg, norm, 2, 0).backend == "lean"
    assert type(env_factory(cfg, norm, 2, 0)()).__name__ == "LeanVectorEnv"
    cfg.speed.env_backend = "serial"
    assert env_factory(cfg, norm, 2, 0).backend == "serial"
    cfg.speed.env_backend = "fast"
    with pytest.raises(ValueError, match="speed.env_backend"):
        env_factory(cfg, norm, 2, 0)
    del cfg["speed"]  # the other recipes' configs have no speed section
    assert env_factory(cfg, norm, 2, 0).backend == "serial"


ROOT = Path(__file__).resolve().parents[2]
PLAIN = ["speed.env_backend=serial", "speed.lean_policy=false", "speed.fused_ppo=false", "speed.fused_adam=false",
         "speed.flush_denormal=false", "speed.compile_ppo=false"]


def test_recipe_logs_the_same_losses_with_and_without_the_speed_switches(tmp_path):
    """recipes/fmirl_ppo.py end to end (pointmaze, 2 iterations, a checkpoint after each): the
    default switches (lean env and policy, fused PPO, fused Adam, flush-denormal; no compile below
    500k frames) vs all off: the same env rewards, the same discriminator and PPO losses per
    iteration."""
    from recipe_compare import assert_same_logs

    assert_same_logs(tmp_path, ["discriminator.updates_per_batch=2", "checkpoint.interval_batches=1"], PLAIN,
                     ("train/env_reward_mean", "disc/loss_discriminator", "train/learned_reward_mean",
                      "train/loss_objective", "train/loss_critic", "train/loss_entropy",
                      "train/loss_fm_regularization", "train/kl_approx"))
