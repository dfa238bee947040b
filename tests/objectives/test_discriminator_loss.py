"""FlowMatchingDiscriminatorLoss: keys, shapes, gradients, exact BCE, bad input."""
import pytest
import torch
from tensordict import TensorDict
from torch.nn import functional as F

from torchrl_fmirl import FlowMatchingDiscriminator, FlowMatchingDiscriminatorLoss
from torchrl_fmirl.testing import make_discriminator_batch, make_transitions

OBS, ACT = 4, 2


def make(**kw):
    disc = FlowMatchingDiscriminator(OBS, ACT, hidden_dim=32, num_layers=2)
    return disc, FlowMatchingDiscriminatorLoss(disc, **kw)


def test_outputs_keys_and_scalars_with_different_batch_sizes():
    disc, loss = make(fm_bc_coeff=1.0, fm_agent_coeff=0.5, gp_coeff=10.0)
    out = loss(make_discriminator_batch(OBS, ACT, expert_size=48, agent_size=17, seed=0))
    assert set(out.keys()) == set(loss.out_keys)
    for key in ("loss_discriminator", "loss_fm_bc", "loss_fm_agent", "loss_gradient_penalty"):
        assert out[key].shape == () and out[key].requires_grad
    for key in ("d_expert", "d_agent", "accuracy_expert", "dist1_agent", "dist0_expert"):
        assert out[key].shape == () and not out[key].requires_grad


def test_diagnostics_follow_training_on_a_separable_batch():
    """d_expert / d_agent / accuracies move the right way when the discriminator learns (a check
    that can fail, unlike 0 <= mean sigmoid <= 1)."""
    torch.manual_seed(0)
    disc, loss = make()
    batch = make_discriminator_batch(OBS, ACT, 64, 64, seed=0, agent_shift=3.0)
    before = loss(batch)
    opt = torch.optim.Adam(disc.parameters(), lr=3e-3)
    for _ in range(60):
        out = loss(batch)
        opt.zero_grad()
        out["loss_discriminator"].backward()
        opt.step()
    after = loss(batch)
    assert float(after["loss_discriminator"]) < float(before["loss_discriminator"])
    assert float(after["d_expert"]) > 0.6 > 0.4 > float(after["d_agent"])
    assert float(after["accuracy_expert"]) > 0.8 and float(after["accuracy_agent"]) > 0.8


def test_optional_terms_absent_when_coefficients_are_zero():
    _, loss = make()
    out = loss(make_discriminator_batch(OBS, ACT, seed=0))
    loss_keys = {k for k in out.keys() if k.startswith("loss_")}
    assert loss_keys == {"loss_discriminator"}


def test_bce_matches_torch_bce():
    disc, loss = make(num_samples=3)
    batch = make_discriminator_batch(OBS, ACT, 20, 30, seed=1)
    torch.manual_seed(5)
    out = loss(batch)
    torch.manual_seed(5)
    obs = torch.cat((batch["expert", "observation"], batch["agent", "observation"]))
    act = torch.cat((batch["expert", "action"], batch["agent", "action"]))
    logit = disc.logit(obs, act, num_samples=3)
    d = torch.sigmoid(logit)
    # BCE(D, 1) over the expert batch + BCE(D, 0) over the agent batch, each a mean
    expected = F.binary_cross_entropy_with_logits(logit[:20], torch.ones(20)) + F.binary_cross_entropy_with_logits(
        logit[20:], torch.zeros(30)
    )
    torch.testing.assert_close(out["loss_discriminator"], expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out["d_expert"], d[:20].mean(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out["accuracy_agent"], (d[20:] < 0.5).float().mean())


def test_set_keys_reads_custom_nested_keys():
    disc, loss = make()
    loss.set_keys(
        expert_observation=("demo", "obs"), expert_action=("demo", "act"),
        agent_observation="observation", agent_action="action",
    )
    expert = make_transitions(OBS, ACT, 12, seed=0)
    td = make_transitions(OBS, ACT, 12, seed=1)
    td["demo"] = TensorDict({"obs": expert["observation"], "act": expert["action"]}, [12])
    out = loss(td)
    assert torch.isfinite(out["loss_discriminator"])
    assert loss.in_keys[0] == ("demo", "obs")


def test_gradients_reach_every_discriminator_parameter():
    disc, loss = make(fm_bc_coeff=1.0, gp_coeff=1.0)
    batch = make_discriminator_batch(OBS, ACT, 16, 16, seed=0)
    out = loss(batch)
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    total.backward()
    for name, p in disc.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_gradients_do_not_reach_the_producer_of_the_batch():
    disc, loss = make(fm_bc_coeff=1.0, gp_coeff=1.0)
    other = torch.nn.Linear(OBS, OBS)
    batch = make_discriminator_batch(OBS, ACT, 16, 16, seed=0)
    batch["agent", "observation"] = other(batch["agent", "observation"])  # connected to the loss
    expert_obs = batch["expert", "observation"].clone().requires_grad_(True)
    batch["expert", "observation"] = expert_obs
    out = loss(batch)
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    assert all(p.grad is None for p in other.parameters())
    assert expert_obs.grad is None


def test_missing_key_and_empty_batch_raise():
    _, loss = make()
    batch = make_discriminator_batch(OBS, ACT, 4, 4)
    del batch["agent", "action"]
    with pytest.raises(ValueError, match=r"key \('agent', 'action'\) not found"):
        loss(batch)
    empty = make_discriminator_batch(OBS, ACT, 4, 4)
    empty["agent"] = make_transitions(OBS, ACT, 0)
    with pytest.raises(ValueError, match="Empty batch"):
        loss(empty)


def test_nan_in_batch_and_wrong_dims_raise():
    _, loss = make()
    batch = make_discriminator_batch(OBS, ACT, 4, 4)
    batch["expert", "action"][0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        loss(batch)
    wrong = FlowMatchingDiscriminatorLoss.make_input(
        make_transitions(OBS + 1, ACT, 4), make_transitions(OBS + 1, ACT, 4)
    )
    with pytest.raises(ValueError, match="trailing dimension"):
        loss(wrong)


def test_negative_coefficients_raise_and_coefficients_are_schedulable():
    disc = FlowMatchingDiscriminator(OBS, ACT, hidden_dim=8, num_layers=1)
    with pytest.raises(ValueError, match="fm_bc_coeff"):
        FlowMatchingDiscriminatorLoss(disc, fm_bc_coeff=-1.0)
    with pytest.raises(ValueError, match="num_samples"):
        FlowMatchingDiscriminatorLoss(disc, num_samples=0)
    loss = FlowMatchingDiscriminatorLoss(disc, fm_bc_coeff=1.0)
    loss.fm_bc_coeff = 0.25
    assert isinstance(loss.fm_bc_coeff, torch.Tensor) and float(loss.fm_bc_coeff) == 0.25
