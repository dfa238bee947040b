"""GAIL and DRAIL discriminators behind the common interface: losses, rewards, separation."""
import pytest
import torch

from torchrl_fmirl import (
    AdversarialDiscriminatorLoss,
    DRAILDiscriminator,
    FlowMatchingDiscriminatorLoss,
    FMRewardTransform,
    GAILDiscriminator,
)
from torchrl_fmirl.modules.drail import cosine_alpha_bar
from torchrl_fmirl.testing import eight_gaussians, make_discriminator_batch, make_transitions, roc_auc

OBS, ACT = 4, 2


def test_gail_loss_keys_shapes_and_gradients():
    disc = GAILDiscriminator(OBS, ACT, hidden_sizes=(32, 32))
    loss = AdversarialDiscriminatorLoss(disc, gp_coeff=10.0)
    out = loss(make_discriminator_batch(OBS, ACT, 40, 13, seed=0))
    assert set(out.keys()) == set(loss.out_keys)
    assert out["loss_discriminator"].shape == () and out["loss_gradient_penalty"].requires_grad
    (out["loss_discriminator"] + out["loss_gradient_penalty"]).backward()
    assert all(p.grad is not None for p in disc.parameters())
    assert not out["d_expert"].requires_grad


def test_gail_reward_through_the_shared_transform():
    disc = GAILDiscriminator(OBS, ACT, hidden_sizes=(16,))
    td = make_transitions(OBS, ACT, (3, 5), seed=0)
    r = FMRewardTransform(disc, reward_type="gail", num_samples=None)(td.clone())["next", "reward"]
    with torch.no_grad():
        logit = disc.logit(td["observation"], td["action"])
    torch.testing.assert_close(r.squeeze(-1), torch.nn.functional.softplus(logit))  # −log(1 − D)
    with pytest.raises(TypeError):  # GAIL has no Monte Carlo estimate: num_samples is not accepted
        FMRewardTransform(disc, num_samples=10)(td.clone())


def test_drail_logit_is_difference_of_denoising_losses_and_has_no_generator():
    disc = DRAILDiscriminator(OBS, ACT, hidden_dim=16, num_layers=1, num_samples=6)
    obs, act = torch.randn(7, OBS), torch.randn(7, ACT)
    d = disc.distance(obs, act, generator=torch.Generator().manual_seed(0))
    logit = disc.logit(obs, act, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(logit, (d[:, 0] - d[:, 1]) / disc.temperature)
    with pytest.raises(NotImplementedError, match="no generator"):
        disc.sample(4)
    t = torch.tensor([0.0, 0.5, 1.0])
    a = cosine_alpha_bar(t)
    assert a[0] < 1e-3 and a[2] > 0.999 and a[0] < a[1] < a[2]  # t = 1 is clean data


def test_drail_diffusion_loss_matches_eq_46():
    disc = DRAILDiscriminator(OBS, ACT, hidden_dim=16, num_layers=1, normalize_observations=False)
    x1 = torch.randn(5, OBS + ACT)
    eps, t = torch.randn(5, OBS + ACT), torch.rand(5)
    x_t = disc.noisy_input(eps, x1, t)
    a = cosine_alpha_bar(t).unsqueeze(-1)
    torch.testing.assert_close(x_t, a.sqrt() * x1 + (1 - a).sqrt() * eps)
    out = disc.vector_field(x_t, t, torch.ones(5, dtype=torch.long))
    torch.testing.assert_close(disc.regression_error(out, eps, x1, t), (out - eps).pow(2).sum(-1))


def _train(disc, loss_fn, steps, lr=3e-3):
    opt = torch.optim.Adam(disc.parameters(), lr)
    for _ in range(steps):
        e, a = eight_gaussians(256), eight_gaussians(256, radius=3.0)
        out = loss_fn(loss_fn.make_input({"observation": e[:, :1], "action": e[:, 1:]},
                                         {"observation": a[:, :1], "action": a[:, 1:]}))
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        opt.zero_grad()
        total.backward()
        opt.step()
    return disc.eval()


@pytest.mark.parametrize("kind", ["gail", "drail"])
def test_separation_on_the_2d_toy(kind):
    torch.manual_seed(0)
    if kind == "gail":
        disc = GAILDiscriminator(1, 1, hidden_sizes=(64, 64), normalize_observations=False)
        disc = _train(disc, AdversarialDiscriminatorLoss(disc), 300)
    else:
        disc = DRAILDiscriminator(1, 1, hidden_dim=64, num_layers=3, normalize_observations=False, num_samples=32)
        disc = _train(disc, FlowMatchingDiscriminatorLoss(disc, num_samples=4, fm_bc_coeff=1.0, fm_agent_coeff=1.0), 400)
    e, a = eight_gaussians(1000, seed=11), eight_gaussians(1000, radius=3.0, seed=12)
    with torch.no_grad():
        auc = roc_auc(disc.logit(e[:, :1], e[:, 1:]), disc.logit(a[:, :1], a[:, 1:]))
        same = roc_auc(disc.logit(e[:, :1], e[:, 1:]), disc.logit(*eight_gaussians(1000, seed=13).split(1, -1)))
    assert auc >= 0.95
    assert abs(same - 0.5) < 0.06
