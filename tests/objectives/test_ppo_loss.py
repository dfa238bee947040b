"""FMRegularizedPPOLoss: exact reduction to ClipPPOLoss, the Eq. 11 term, gradient routing."""
import copy
import functools

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from torchrl_fmirl import FlowMatchingDiscriminator, FMRegularizedPPOLoss, make_student
from torchrl_fmirl.testing import make_rollout

OBS, ACT = 6, 3


def rollout_with_advantage(loss, seed=0):
    td = make_rollout(OBS, ACT, num_envs=4, num_steps=16, episode_length=5, seed=seed)
    loss.make_value_estimator(gamma=0.99, lmbda=0.95)
    with torch.no_grad():
        loss.value_estimator(td, params=loss.critic_network_params, target_params=loss.target_critic_network_params)
    return td.reshape(-1)


def pair(fm_coeff, **kw):
    actor, critic = make_student(OBS, ACT, hidden_sizes=(32, 32))
    base = ClipPPOLoss(copy.deepcopy(actor), copy.deepcopy(critic), entropy_coeff=1e-3, critic_coeff=0.5,
                       normalize_advantage=True)
    reg = FMRegularizedPPOLoss(actor, critic, fm_coeff=fm_coeff, entropy_coeff=1e-3, critic_coeff=0.5,
                               normalize_advantage=True, **kw)
    return base, reg


def _raise(num):
    raise AssertionError("the generator must not be called when fm_coeff == 0")


def test_beta_zero_equals_clip_ppo_exactly():
    base, reg = pair(0.0, generator=_raise)
    td = rollout_with_advantage(base)
    torch.manual_seed(1)
    out_base = base(td.clone())
    torch.manual_seed(1)
    out_reg = reg(td.clone())
    assert set(out_reg.keys()) == set(out_base.keys()) | {"loss_fm_regularization"}
    for key in out_base.keys():
        assert torch.equal(out_base[key], out_reg[key]), key
    assert float(out_reg["loss_fm_regularization"]) == 0.0
    total_b = sum(v for k, v in out_base.items() if k.startswith("loss_"))
    total_r = sum(v for k, v in out_reg.items() if k.startswith("loss_"))
    assert torch.equal(total_b, total_r)
    total_b.backward()
    total_r.backward()
    for pb, pr in zip(base.parameters(), reg.parameters()):
        if pb.grad is not None or pr.grad is not None:
            assert torch.equal(pb.grad, pr.grad)


def test_regularizer_value_from_input_keys():
    _, reg = pair(2.0)
    td = rollout_with_advantage(reg)
    s_g, a_g = torch.randn(td.shape[0], OBS), torch.randn(td.shape[0], ACT)
    td["generated", "observation"] = s_g
    td["generated", "action"] = a_g
    out = reg(td)
    with reg.actor_network_params.to_module(reg.actor_network):
        from tensordict import TensorDict
        loc = reg.actor_network(TensorDict({"observation": s_g}, [s_g.shape[0]]))["loc"]
    expected = 2.0 * (loc - a_g).pow(2).sum(-1).mean()
    torch.testing.assert_close(out["loss_fm_regularization"], expected)


def test_mean_reduction_divides_by_action_dim():
    _, reg_sum = pair(1.0)
    td = rollout_with_advantage(reg_sum)
    td["generated", "observation"] = torch.randn(td.shape[0], OBS)
    td["generated", "action"] = torch.randn(td.shape[0], ACT)
    reg_mean = copy.deepcopy(reg_sum)
    reg_mean.fm_reduction = "mean"
    torch.testing.assert_close(reg_mean(td)["loss_fm_regularization"] * ACT, reg_sum(td)["loss_fm_regularization"])


def test_generator_draws_fresh_pairs_per_call():
    disc = FlowMatchingDiscriminator(OBS, ACT, hidden_dim=16, num_layers=1)
    calls = []

    def gen(num):
        calls.append(num)
        return disc.sample(num, steps=4)

    _, reg = pair(0.5, generator=gen, num_generated=37)
    td = rollout_with_advantage(reg)
    a = reg(td)["loss_fm_regularization"]
    b = reg(td)["loss_fm_regularization"]
    assert calls == [37, 37]
    assert not torch.equal(a, b)


def test_regularizer_gradient_reaches_only_the_actor():
    disc = FlowMatchingDiscriminator(OBS, ACT, hidden_dim=16, num_layers=1)
    _, reg = pair(1.0, generator=functools.partial(disc.sample, steps=3), num_generated=64)
    td = rollout_with_advantage(reg)
    out = reg(td)
    out["loss_fm_regularization"].backward()
    actor_grads = [p.grad for p in reg.actor_network_params.values(True, True)]
    assert any(g is not None and g.abs().sum() > 0 for g in actor_grads)
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in reg.critic_network_params.values(True, True))
    # only the mean network: the state-independent log-std gets no regularizer gradient
    log_std = [p for n, p in reg.actor_network_params.items(True, True) if "scale" in str(n)]
    assert log_std and all(p.grad is None or p.grad.abs().sum() == 0 for p in log_std)


def test_regularizer_detaches_the_generated_pairs():
    # disc.sample runs under no_grad, so a generator test built on it cannot fail: use one whose
    # pairs carry a graph
    gen_net = torch.nn.Linear(OBS + ACT, OBS + ACT)

    def generator(num):
        out = gen_net(torch.randn(num, OBS + ACT))
        return TensorDict({"observation": out[:, :OBS], "action": out[:, OBS:]}, [num])

    _, reg = pair(1.0, generator=generator, num_generated=64)
    reg(rollout_with_advantage(reg))["loss_fm_regularization"].backward()
    assert all(p.grad is None for p in gen_net.parameters())


def test_fm_coeff_is_schedulable_and_validated():
    _, reg = pair(2.0)
    reg.fm_coeff = 0.5
    assert isinstance(reg.fm_coeff, torch.Tensor) and float(reg.fm_coeff) == 0.5
    actor, critic = make_student(OBS, ACT, hidden_sizes=(8,))
    with pytest.raises(ValueError, match="fm_coeff"):
        FMRegularizedPPOLoss(actor, critic, fm_coeff=-1.0)
    with pytest.raises(ValueError, match="fm_reduction"):
        FMRegularizedPPOLoss(actor, critic, fm_reduction="max")


def test_missing_generated_pairs_raise():
    _, reg = pair(1.0)
    td = rollout_with_advantage(reg)
    with pytest.raises(ValueError, match="No generated pairs"):
        reg(td)


def test_set_keys_for_generated_pairs():
    _, reg = pair(1.0)
    reg.set_keys(generated_observation="s_g", generated_action="a_g")
    td = rollout_with_advantage(reg)
    td["s_g"] = torch.randn(td.shape[0], OBS)
    td["a_g"] = torch.randn(td.shape[0], ACT)
    assert reg(td)["loss_fm_regularization"] > 0


def test_student_has_one_state_independent_log_std():
    actor, critic = make_student(OBS, ACT, hidden_sizes=(16,))
    from tensordict import TensorDict
    td = TensorDict({"observation": torch.randn(10, OBS)}, [10])
    out = actor(td.clone())
    assert out["action"].shape == (10, ACT) and out["action_log_prob"].shape == (10,)
    torch.testing.assert_close(out["scale"], torch.ones(10, ACT))  # exp(0)
    assert critic(td.clone())["state_value"].shape == (10, 1)
    scale_params = [n for n, _ in actor.named_parameters() if "scale" in n]
    assert len(scale_params) == 1


def test_a_generated_pair_pool_serves_its_rows_and_says_which():
    """The pool's public API (what the fused PPO update reads instead of its private pool): no pool
    before the first draw; a draw is the rows ``indices`` names, from the same RNG; a refresh
    replaces the pool with a new solve."""
    from torchrl_fmirl.objectives import GeneratedPairPool

    calls = []

    def sample(num):
        calls.append(num)
        return TensorDict({"observation": torch.randn(num, 3), "action": torch.randn(num, 2)}, [num])

    pool = GeneratedPairPool(sample, 32)
    assert pool.pairs is None and not calls
    assert pool(8).shape == (8,) and calls == [32]  # the first draw generates the pool
    torch.manual_seed(1)
    drawn = pool(8)
    torch.manual_seed(1)
    idx = pool.indices(8)
    assert torch.equal(pool.pairs[idx]["observation"], drawn["observation"]) and calls == [32]
    before = pool.pairs
    assert pool.refresh() is pool.pairs and pool.pairs is not before and calls == [32, 32]


def _counting_solve(calls: list):
    """A pool's sample_fn whose pairs say which solve and row they came from."""
    def sample(num):
        calls.append(num)
        tag = torch.arange(num, dtype=torch.float32) + 1000 * len(calls)
        return TensorDict({"observation": tag[:, None].expand(num, 3).clone(), "action": torch.randn(num, 2),
                           "denormalized": {"action": torch.randn(num, 2)}}, [num])
    return sample


def test_a_partial_refresh_renews_the_oldest_rows_in_a_ring():
    """fm.pool_refresh < 1: each refresh solves ceil(fraction x size) pairs into the rows written
    longest ago, wrapping around, so after 1 / fraction refreshes every row is new once (catches a
    refresh that renews the same rows, the newest ones, or solves the whole pool)."""
    from torchrl_fmirl.objectives import GeneratedPairPool

    calls = []
    pool = GeneratedPairPool(_counting_solve(calls), 10, refresh_fraction=0.3)
    assert pool.refresh_rows == 3
    pool.refresh()
    assert calls == [10]  # the first pool is solved whole
    solve = [1] * 10  # which solve wrote each row
    for n, rows in enumerate([(0, 1, 2), (3, 4, 5), (6, 7, 8), (9, 0, 1), (2, 3, 4)], start=2):
        pool.refresh()
        for r in rows:
            solve[r] = n
        assert calls[-1] == 3
        assert (pool.pairs["observation"][:, 0] // 1000).long().tolist() == solve, f"refresh {n}"
    assert calls == [10] + [3] * 5
    with pytest.raises(ValueError, match="refresh_fraction"):
        GeneratedPairPool(_counting_solve([]), 10, refresh_fraction=0.0)


def test_a_partial_pool_resumes_exactly_from_its_state_dict():
    """The pool outlives an iteration when refreshes are partial: a pool rebuilt from its
    state_dict serves the same draws and renews the same rows next (catches a resume that solves a
    new pool or restarts the ring); a whole-refresh pool has no state."""
    from torchrl_fmirl.objectives import GeneratedPairPool

    pool = GeneratedPairPool(_counting_solve([]), 12, refresh_fraction=0.25)
    for _ in range(3):
        pool.refresh()
    state = pool.state_dict()
    assert state["cursor"] == 6 and set(state["pairs"]) == {"observation", "action", "denormalized.action"}
    restored = GeneratedPairPool(_counting_solve([None] * 3), 12, refresh_fraction=0.25)  # 3 solves before
    restored.load_state_dict(state)
    for a, b in ((pool, restored), (pool, restored)):
        torch.manual_seed(5)
        a.refresh()
        torch.manual_seed(6)
        da = a(7)
        torch.manual_seed(5)
        b.refresh()
        torch.manual_seed(6)
        db = b(7)
        assert (da == db).all()
    assert (pool.pairs == restored.pairs).all()
    with pytest.raises(ValueError, match="holds 12 pairs"):
        GeneratedPairPool(_counting_solve([]), 8, refresh_fraction=0.25).load_state_dict(state)
    whole = GeneratedPairPool(_counting_solve([]), 12)
    whole.refresh()
    assert whole.state_dict() == {}
