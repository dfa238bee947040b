"""Statistical behaviour on a 2-D multimodal toy (fixed seeds, a few seconds each).

The joint x = (s, a) is 2-D: s = first coordinate, a = second. Expert: 8 Gaussians on a
radius-2 circle. Agent: the same 8 modes pushed out to radius 3 (a shifted copy).
"""
import math

import pytest
import torch

from torchrl_fmirl import FlowMatchingDiscriminator, FlowMatchingDiscriminatorLoss
from torchrl_fmirl.testing import eight_gaussians, roc_auc

MODE_CENTERS = 2.0 * torch.stack(
    (torch.cos(torch.arange(8) * math.pi / 4), torch.sin(torch.arange(8) * math.pi / 4)), -1
)


def split(x):
    return x[:, :1], x[:, 1:]


def train_discriminator(expert_fn, agent_fn, *, steps, seed=0, batch=256, lr=3e-3):
    torch.manual_seed(seed)
    disc = FlowMatchingDiscriminator(
        1, 1, hidden_dim=64, num_layers=3, normalize_observations=False, num_samples=32
    )
    loss_fn = FlowMatchingDiscriminatorLoss(disc, num_samples=4, fm_bc_coeff=1.0, fm_agent_coeff=1.0)
    opt = torch.optim.Adam(disc.parameters(), lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    for _ in range(steps):
        e, a = expert_fn(batch), agent_fn(batch)
        out = loss_fn(loss_fn.make_input(
            {"observation": e[:, :1], "action": e[:, 1:]}, {"observation": a[:, :1], "action": a[:, 1:]}
        ))
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        opt.zero_grad()
        total.backward()
        opt.step()
        sched.step()
    return disc.eval()


def shifted(n, seed=None):
    return eight_gaussians(n, radius=3.0, seed=seed)


@pytest.fixture(scope="module")
def trained():
    return train_discriminator(eight_gaussians, shifted, steps=400)


def test_separates_expert_from_shifted_agent(trained):
    e, a = eight_gaussians(1000, seed=11), shifted(1000, seed=12)
    with torch.no_grad():
        auc = roc_auc(trained.logit(*split(e)), trained.logit(*split(a)))
    assert auc >= 0.95


def test_two_samples_of_one_distribution_score_near_chance(trained):
    e1, e2 = eight_gaussians(2000, seed=21), eight_gaussians(2000, seed=22)
    with torch.no_grad():
        l1, l2 = trained.logit(*split(e1)), trained.logit(*split(e2))
    assert abs(roc_auc(l1, l2) - 0.5) < 0.05
    a1, a2 = shifted(2000, seed=23), shifted(2000, seed=24)
    with torch.no_grad():
        assert abs(roc_auc(trained.logit(*split(a1)), trained.logit(*split(a2))) - 0.5) < 0.05


def test_discriminator_trained_on_identical_distributions_is_near_chance():
    disc = train_discriminator(eight_gaussians, eight_gaussians, steps=150, seed=1)
    with torch.no_grad():
        d = disc.probability(*split(eight_gaussians(2000, seed=31)))
    assert abs(float(d.mean()) - 0.5) < 0.1


def test_generator_reproduces_the_expert_modes(trained):
    torch.manual_seed(3)
    s = trained.sample(4000, label=1, steps=50)
    x = torch.cat((s["observation"], s["action"]), -1)
    dist = torch.cdist(x, MODE_CENTERS)
    nearest = dist.min(1)
    share = torch.bincount(nearest.indices, minlength=8).float() / x.shape[0]
    assert share.min() > 0.07 and share.max() < 0.2  # every mode, none dominating (1/8 each)
    near = (nearest.values < 0.5).float().mean()
    prior_near = (torch.cdist(torch.randn(4000, 2), MODE_CENTERS).min(1).values < 0.5).float().mean()
    assert near > 0.5 and near > 3 * prior_near
    # the agent label generates the agent's (radius-3) modes instead
    s0 = trained.sample(2000, label=0, steps=50)
    r0 = torch.cat((s0["observation"], s0["action"]), -1).norm(dim=-1)
    assert abs(float(r0.median()) - 3.0) < 0.4 and abs(float(x.norm(dim=-1).median()) - 2.0) < 0.4


def _logit_std(disc, points, crn, repeats=60, S=10):
    with torch.no_grad():
        est = torch.stack([
            disc.logit(*split(points), num_samples=S, common_random_numbers=crn) for _ in range(repeats)
        ])
    return float(est.std(0).mean())


def test_common_random_numbers_cut_logit_variance_in_the_close_regime():
    """Agent close to the expert (rotated by 0.05 rad), the regime of adversarial training once
    the student imitates: CRN cuts the std of the S = 10 logit estimate by more than 10x
    (measured once at ~23x; independent draws give std ~1.7)."""
    disc = train_discriminator(eight_gaussians, lambda n: eight_gaussians(n, rotation=0.05), steps=250, seed=2)
    pts = eight_gaussians(64, seed=41)
    torch.manual_seed(4)
    std_crn, std_ind = _logit_std(disc, pts, True), _logit_std(disc, pts, False)
    assert std_crn < std_ind / 10.0, (std_crn, std_ind)


def test_common_random_numbers_never_hurt_in_the_far_regime(trained):
    """Far apart (radius 2 vs 3) the gain is smaller (measured ~2x) but still a gain."""
    pts = eight_gaussians(64, seed=42)
    torch.manual_seed(5)
    std_crn, std_ind = _logit_std(trained, pts, True), _logit_std(trained, pts, False)
    assert std_crn < std_ind, (std_crn, std_ind)
