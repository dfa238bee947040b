"""The teacher flow model: path, time sampling, ODE, vector field, FlowMatchingDiscriminator."""
import functools
import math

import pytest
import torch
from tensordict.nn import TensorDictModule

import conftest
from torchrl_fmirl.modules import ConditionalVectorField, integrate, interpolate, sample_times, target_velocity
from torchrl_fmirl.testing import make_transitions

OBS, ACT = 5, 2


def test_path_endpoints_and_velocity():
    x0, x1 = torch.randn(4, 3), torch.randn(4, 3)
    torch.testing.assert_close(interpolate(x0, x1, torch.zeros(4)), x0)
    torch.testing.assert_close(interpolate(x0, x1, torch.ones(4)), x1)
    t = torch.rand(4)
    # d/dt of the straight path is the target velocity
    h = 1e-3
    num = (interpolate(x0, x1, t + h) - interpolate(x0, x1, t)) / h
    torch.testing.assert_close(num, target_velocity(x0, x1), atol=1e-2, rtol=1e-2)


@pytest.mark.parametrize("scheme", ["stratified", "antithetic", "uniform"])
def test_sample_times_range(scheme):
    t = sample_times((64, 10), scheme, grid_size=100)
    assert t.shape == (64, 10)
    assert (t >= 0).all() and (t <= 1).all()


def test_stratified_times_fill_each_stratum():
    S = 10
    t = sample_times((200, S), "stratified")
    stratum = (t * S).floor().long()
    assert (stratum == torch.arange(S)).all()
    mid = sample_times((3, S), "stratified", jitter=0.0)
    torch.testing.assert_close(mid, ((torch.arange(S) + 0.5) / S).expand(3, S))


def test_antithetic_times_are_mirrored_grid_points():
    n = 100
    t = sample_times((7, 4), "antithetic", grid_size=n).reshape(-1)
    pairs = t.reshape(-1, 2)
    torch.testing.assert_close(pairs.sum(-1), torch.ones(pairs.shape[0]))
    k = t * n - 0.5
    torch.testing.assert_close(k, k.round(), atol=1e-4, rtol=0)
    odd = sample_times((5, 1), "antithetic", grid_size=n)  # S = 1 pairs across points
    assert odd.shape == (5, 1)


def test_sample_times_rejects_bad_input():
    with pytest.raises(ValueError, match="Unknown time sampling"):
        sample_times((2, 2), "sobol")
    with pytest.raises(ValueError, match="jitter"):
        sample_times((2, 2), "stratified", jitter=2.0)
    with pytest.raises(ValueError, match="S >= 1"):
        sample_times((2, 0), "uniform")


def test_integrate_constant_and_linear_fields():
    x0 = torch.randn(8, 3)
    c = torch.randn(3)
    torch.testing.assert_close(integrate(lambda x, t: c.expand_as(x), x0, steps=3), x0 + c)
    # v = t: exact answer x0 + 1/2; midpoint is exact for fields linear in t, Euler is not
    lin = lambda x, t: t.unsqueeze(-1).expand_as(x)  # noqa: E731
    torch.testing.assert_close(integrate(lin, x0, steps=4, solver="midpoint"), x0 + 0.5)
    assert not torch.allclose(integrate(lin, x0, steps=4, solver="euler"), x0 + 0.5)
    with pytest.raises(ValueError, match="solver"):
        integrate(lin, x0, solver="rk4")


def test_vector_field_shapes_and_shared_labels():
    vf = ConditionalVectorField(OBS + ACT, 32, 2)
    x, t = torch.randn(6, 3, OBS + ACT), torch.rand(6, 3)
    out = vf(x, t, torch.ones(6, 3, dtype=torch.long))
    assert out.shape == x.shape
    both = vf.forward_labels(x, t, torch.tensor([0, 1]))
    assert both.shape == (2, 6, 3, OBS + ACT)
    torch.testing.assert_close(both[1], out)
    torch.testing.assert_close(both[0], vf(x, t, torch.zeros(6, 3, dtype=torch.long)))
    assert not torch.allclose(both[0], both[1])  # the label matters


make_disc = functools.partial(conftest.make_disc, OBS, ACT, num_samples=8)


def test_distance_shapes():
    disc = make_disc()
    obs, act = torch.randn(4, 3, OBS), torch.randn(4, 3, ACT)
    assert disc.distance(obs, act).shape == (4, 3, 2)
    assert disc.distance(obs, act, 1).shape == (4, 3)
    labels = torch.randint(2, (4, 3))
    assert disc.distance(obs, act, labels).shape == (4, 3)
    assert disc.logit(obs, act).shape == (4, 3)
    assert (disc.distance(obs, act) >= 0).all()
    p = disc.probability(obs, act)
    assert ((p > 0) & (p < 1)).all()


def test_crn_both_labels_equal_single_label_draws():
    """With CRN, Dist₁ from the joint call uses exactly the draws of a single-label call."""
    disc = make_disc()
    obs, act = torch.randn(10, OBS), torch.randn(10, ACT)
    both = disc.distance(obs, act, generator=torch.Generator().manual_seed(3))
    one = disc.distance(obs, act, 1, generator=torch.Generator().manual_seed(3))
    zero = disc.distance(obs, act, 0, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(both[:, 1], one)
    torch.testing.assert_close(both[:, 0], zero)
    indep = disc.distance(obs, act, common_random_numbers=False, generator=torch.Generator().manual_seed(3))
    assert not torch.allclose(indep, both)


def test_logit_is_distance_difference_over_temperature():
    disc = make_disc(temperature=0.1)
    obs, act = torch.randn(10, OBS), torch.randn(10, ACT)
    d = disc.distance(obs, act, generator=torch.Generator().manual_seed(1))
    logit = disc.logit(obs, act, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(logit, (d[:, 0] - d[:, 1]) / 0.1)


def test_distance_is_chunked_and_still_one_pass_per_chunk():
    """S = 100 on a 4096 batch never puts more than max_chunk_rows rows through the network."""
    disc = make_disc(max_chunk_rows=1 << 15)
    rows = []
    disc.vector_field.input_proj.register_forward_hook(lambda m, i, o: rows.append(i[0].numel() // i[0].shape[-1]))
    obs, act = torch.randn(4096, OBS), torch.randn(4096, ACT)
    with torch.no_grad():
        logit = disc.logit(obs, act, num_samples=100)
    assert logit.shape == (4096,) and torch.isfinite(logit).all()
    assert max(rows) <= 1 << 15
    assert sum(rows) == 4096 * 100  # CRN: the label-free input layer runs once for both labels


def test_chunking_does_not_change_the_estimate():
    disc = make_disc(num_samples=400)
    obs, act = torch.randn(16, OBS), torch.randn(16, ACT)
    with torch.no_grad():
        full = disc.distance(obs, act)
        disc.max_chunk_rows = 2 * 400  # one point per chunk
        chunked = disc.distance(obs, act)
    torch.testing.assert_close(full, chunked, rtol=0.1, atol=0.0)


def test_normalization_fit_and_observation_norm():
    disc = make_disc()
    obs = 3.0 + 2.0 * torch.randn(1000, OBS)
    obs[:, 0] = 7.0  # constant feature keeps scale 1
    act = torch.randn(1000, ACT)
    disc.fit_normalization(obs, act)
    x = disc.normalize(obs, act)
    s, a = disc.split(x)
    torch.testing.assert_close(s[:, 1:].mean(0), torch.zeros(OBS - 1), atol=1e-4, rtol=0)
    torch.testing.assert_close(s[:, 1:].std(0, unbiased=False), torch.ones(OBS - 1), atol=1e-4, rtol=0)
    torch.testing.assert_close(s[:, 0], torch.zeros(1000))
    torch.testing.assert_close(a, act)  # action_norm False (the paper)
    raw_obs, raw_act = disc.denormalize(x)
    torch.testing.assert_close(raw_obs, obs)
    # the torchrl ObservationNorm it hands out maps observations identically
    td = make_transitions(OBS, ACT, 1000)
    td["observation"] = obs
    torch.testing.assert_close(disc.observation_norm()(td)["observation"], s)


def test_sample_returns_normalized_and_denormalized():
    disc = make_disc(fm_num_steps=5)
    disc.fit_normalization(5 + torch.randn(100, OBS))
    out = disc.sample(7, solver="midpoint")
    assert out.batch_size == (7,)
    assert out["observation"].shape == (7, OBS) and out["action"].shape == (7, ACT)
    raw_obs, raw_act = disc.denormalize(torch.cat((out["observation"], out["action"]), -1))
    torch.testing.assert_close(out["denormalized", "observation"], raw_obs)
    torch.testing.assert_close(out["denormalized", "action"], raw_act)


def test_tensordict_module_wrapping():
    disc = make_disc()
    module = TensorDictModule(disc, in_keys=["observation", "action"], out_keys=["logit"])
    td = module(make_transitions(OBS, ACT, (3, 4)))
    assert td["logit"].shape == (3, 4)


def test_fm_loss_gradients_reach_only_the_vector_field():
    disc = make_disc()
    disc.fit_normalization(torch.randn(64, OBS) * 3 + 1, torch.randn(64, ACT))
    buffers = {k: v.clone() for k, v in disc.named_buffers()}
    obs, act = torch.randn(32, OBS), torch.randn(32, ACT)
    loss = disc.fm_loss(obs, act, 1)
    assert loss.ndim == 0
    loss.backward()
    vf = {id(p) for p in disc.vector_field.parameters()}
    for name, p in disc.named_parameters():
        if id(p) in vf:  # every vector-field parameter takes part (none is dead)
            assert p.grad is not None and p.grad.abs().sum() > 0, name
        else:
            assert p.grad is None or p.grad.abs().sum() == 0, name
    assert disc.fm_loss(obs, act, torch.randint(2, (32,)), reduction="none").shape == (32,)
    for name, b in disc.named_buffers():  # statistics and bounds are not changed by the loss
        assert not b.requires_grad, name
        if name != "expert_fit_steps":  # counts the c = 1 (expert) FM steps taken
            assert torch.equal(b, buffers[name]), name
    assert int(disc.expert_fit_steps) == int(buffers["expert_fit_steps"]) + 1


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda d: d.distance(torch.randn(4, OBS + 1), torch.randn(4, ACT)),
         "observation must have trailing dimension"),
        (lambda d: d.distance(torch.randn(4, OBS), torch.randn(4, ACT + 1)), "action must have trailing dimension"),
        (lambda d: d.distance(torch.randn(4, OBS), torch.randn(5, ACT)), "batch shapes differ"),
        (lambda d: d.distance(torch.full((4, OBS), float("nan")), torch.randn(4, ACT)), "non-finite"),
        (lambda d: d.distance(torch.randn(4, OBS), torch.randn(4, ACT), torch.tensor([0, 1, 2, 1])),
         "labels must be 0"),
        (lambda d: d.distance(torch.randn(4, OBS), torch.randn(4, ACT), torch.tensor([0, 1])), "label shape"),
        (lambda d: d.distance(torch.randn(4, OBS), torch.randn(4, ACT), num_samples=0), "num_samples"),
        (lambda d: d.logit(torch.randn(4, OBS), torch.randn(4, ACT), temperature=0.0), "temperature"),
        (lambda d: d.sample(0), "num must be"),
        (lambda d: d.fit_normalization(torch.empty(0, OBS)), "empty"),
    ],
)
def test_bad_input_raises_clear_errors(call, match):
    with pytest.raises(ValueError, match=match):
        call(make_disc())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"time_sampling": "sobol"}, "time_sampling"),
        ({"noise_scale": 0.0}, "noise_scale"),
        ({"temperature": -1.0}, "temperature"),
        ({"num_samples": 0}, "num_samples"),
        ({"fm_num_steps": 0}, "fm_num_steps"),
    ],
)
def test_bad_settings_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_disc(**kwargs)


@pytest.mark.parametrize("scale", [1e6, 1e30])
def test_distance_finite_under_extreme_weights(scale):
    disc = make_disc()
    with torch.no_grad():
        for p in disc.parameters():
            p.mul_(scale)
    obs, act = 1e3 * torch.randn(16, OBS), torch.randn(16, ACT)
    with torch.no_grad():
        d, logit = disc.distance(obs, act), disc.logit(obs, act)
    assert torch.isfinite(d).all() and torch.isfinite(logit).all()
    assert math.isfinite(float(disc.fm_loss(obs, act, 1).detach()))


def test_action_bounds_clip_before_scoring():
    disc = make_disc(action_low=-1.0, action_high=1.0)
    obs, act = torch.randn(8, OBS), 5 * torch.randn(8, ACT)
    x = disc.normalize(obs, act)
    torch.testing.assert_close(disc.split(x)[1], act.clamp(-1, 1))
    g = torch.Generator().manual_seed(0)
    d1 = disc.distance(obs, act, generator=g)
    d2 = disc.distance(obs, act.clamp(-1, 1), generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(d1, d2)
    with pytest.raises(ValueError, match="action_low"):
        make_disc(action_low=1.0, action_high=-1.0)
