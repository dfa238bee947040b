"""The logit's scale, the reward built on it, the shipped profiles' generators, and the choices
where the paper and the authors' code differ (reduction over dimensions, temperature, the
regularizer's action, the update order)."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from conftest import compose_recipe
from torchrl_fmirl import FlowMatchingDiscriminator, FMRewardTransform, components_from_config, make_student
from torchrl_fmirl.modules.flow_path import sample_times
from torchrl_fmirl.objectives import FMRegularizedPPOLoss
from torchrl_fmirl.training.config_schema import check_config
from torchrl_fmirl.training.steps import pretrain_teacher, update_discriminator

PROFILES = ("paper", "reference_code", "fast")


def validate(cfg):
    check_config(cfg, "fmirl_ppo")


def batch(n=64, obs_dim=11, act_dim=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, obs_dim, generator=g), torch.randn(n, act_dim, generator=g).clamp(-1, 1)


# ---------------------------------------------------------------------------------- item 1
def test_dim_reduction_mean_is_sum_over_D():
    """sum (paper) and mean (authors) differ by exactly D = obs_dim + act_dim in every distance
    and logit: catches a reduction applied to one of Eq. 27/31 only, or over the wrong axis."""
    obs, act = batch()
    a = FlowMatchingDiscriminator(11, 3, hidden_dim=32, dim_reduction="sum")
    b = FlowMatchingDiscriminator(11, 3, hidden_dim=32, dim_reduction="mean")
    b.load_state_dict(a.state_dict())
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    torch.testing.assert_close(a.distance(obs, act, num_samples=4, generator=g()),
                               14 * b.distance(obs, act, num_samples=4, generator=g()))
    torch.manual_seed(1)
    fa = a.fm_loss(obs, act, 1, reduction="none")
    torch.manual_seed(1)
    torch.testing.assert_close(fa, 14 * b.fm_loss(obs, act, 1, reduction="none"))
    with pytest.raises(ValueError, match="dim_reduction"):
        FlowMatchingDiscriminator(11, 3, dim_reduction="max")


def test_reference_code_profile_is_the_authors_formula():
    """profile=reference_code computes the authors' logit and Hopper reward, by hand on a fixed
    batch: S = 1, t on the antithetic 100-step grid, x0 ~ N(0, I), independent draws per label,
    squared error averaged over the D inputs, no temperature, reward logit + 20; the regularizer
    takes the Gaussian mean, 1024 fresh pairs per minibatch (no pool), 0.5 x MSE."""
    cfg = compose_recipe("profile=reference_code", "task=hopper", "discriminator.hidden_dim=64")
    validate(cfg)
    parts = components_from_config(cfg, 11, 3)
    disc, reward = parts.discriminator, parts.reward_transform
    obs, act = batch(32)
    disc.fit_normalization(obs * 2 + 1, act)
    x1 = disc.normalize(obs, act)
    n, D = x1.shape

    def by_hand(generator):
        t = sample_times((2 * n, 1), "antithetic", jitter=disc.jitter, grid_size=100,
                         generator=generator).reshape(2, n, 1)
        x0 = torch.randn((2, n, 1, D), generator=generator)
        errs = []
        for c in (0, 1):
            xt = (1 - t[c, ..., None]) * x0[c] + t[c, ..., None] * x1[:, None]
            v = disc.vector_field(xt, t[c], torch.full((n, 1), c))
            errs.append((v - (x1[:, None] - x0[c])).pow(2).mean(-1).mean(-1))
        return errs[0] - errs[1]

    with torch.no_grad():
        expected = by_hand(torch.Generator().manual_seed(5))
        got = disc.logit(obs, act, num_samples=cfg.reward.num_samples, generator=torch.Generator().manual_seed(5))
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
        torch.manual_seed(7)
        expected_reward = by_hand(None) + 20.0
        torch.manual_seed(7)
        torch.testing.assert_close(reward.reward(obs, act), expected_reward, rtol=1e-5, atol=1e-5)
    assert cfg.reward.normalize and cfg.reward.logit_normalization == "none"
    assert (cfg.fm.action, cfg.fm.reduction, cfg.fm.coeff, cfg.fm.pool_size, cfg.fm.num_generated, cfg.fm.steps) == \
        ("mean", "mean", 0.5, 0, 1024, 40)
    assert cfg.update_order == "authors"


def test_drail_keeps_its_own_diffusion_settings_under_every_profile():
    """DRAIL's DDPM noise is unit-variance with no temperature whatever the FM profile says
    (the fast and paper profiles set noise_scale 0.5 and T = 0.1 for FM-IRL)."""
    for profile in PROFILES:
        cfg = compose_recipe("method=drail", f"profile={profile}", "task=hopper")
        d = components_from_config(cfg, 11, 3).discriminator
        assert (d.noise_scale, d.temperature, d.dim_reduction) == (1.0, 1.0, "mean"), profile


# ---------------------------------------------------------------------------------- item 2
def test_rms_reward_does_not_depend_on_temperature_or_reduction():
    """With logit_normalization=rms the reward of one network is the same at (sum, T = 0.1)
    and (mean, T = 1): the raw logits differ 140x. Catches a normalization by a statistic that
    is not proportional to the logit (e.g. a centred std would shift the sign)."""
    obs, act = batch(256)
    a = FlowMatchingDiscriminator(11, 3, hidden_dim=32, dim_reduction="sum", temperature=0.1)
    b = FlowMatchingDiscriminator(11, 3, hidden_dim=32, dim_reduction="mean", temperature=1.0)
    b.load_state_dict(a.state_dict())
    rewards = []
    for disc in (a, b):
        t = FMRewardTransform(disc, reward_type="airl_positive", offset=5.0, num_samples=2,
                              logit_normalization="rms", logit_clip=5.0)
        torch.manual_seed(0)
        rewards.append(t.reward(obs, act))
    torch.testing.assert_close(rewards[0], rewards[1], rtol=1e-4, atol=1e-4)
    torch.manual_seed(0)
    raw = [FMRewardTransform(d, num_samples=2).reward(obs, act) for d in (a, b)]
    assert raw[0].abs().mean() > 50 * raw[1].abs().mean()


def test_rms_reward_keeps_the_sign_and_is_never_negative_with_offset_at_the_clip():
    """The normalized logit keeps the sign of the logit, is bounded by the clip, so offset = clip
    never pays a negative reward even for logits of -1000 (the old airl_positive with offset 20
    did); the running statistic is updated in training mode only."""
    disc = FlowMatchingDiscriminator(2, 1)
    t = FMRewardTransform(disc, reward_type="airl_positive", offset=5.0, logit_normalization="rms", logit_clip=5.0)
    logit = torch.cat([torch.full((90,), -1000.0), torch.full((10,), 200.0)])
    z = t.normalize_logit(logit)
    assert (torch.sign(z) == torch.sign(logit)).all()
    assert z.abs().max() <= 5.0 and (z + t.offset >= 0).all()
    assert int(t.logit_stats.batches) == 1
    ms = t.logit_stats.mean_square.clone()
    t.eval()
    t.normalize_logit(logit * 3)
    assert int(t.logit_stats.batches) == 1 and torch.equal(t.logit_stats.mean_square, ms)
    t.train()
    t.normalize_logit(logit * 3)
    torch.testing.assert_close(t.logit_stats.mean_square, ms * (1 - 0.1) + 0.1 * (logit * 3).pow(2).mean())


@pytest.mark.parametrize("task", ["hopper", "walker2d"])
def test_fast_profile_never_pays_to_fall(task):
    """On the tasks that end when the robot falls the shipped default reward is bounded below
    by 0; catches an offset smaller than the clip, or the unnormalized logit coming back."""
    cfg = compose_recipe(f"task={task}")
    validate(cfg)
    r = cfg.reward
    assert r.type == "airl_positive" and r.logit_normalization == "rms" and r.offset >= r.logit_clip


def test_survival_control_is_a_constant_reward_without_discriminator():
    cfg = compose_recipe("method=survival", "task=hopper", "reward.offset=5")
    validate(cfg)
    parts = components_from_config(cfg, 11, 3)
    obs, act = batch(8)
    assert torch.equal(parts.reward_transform.reward(obs, act), torch.full((8,), 5.0))
    assert cfg.discriminator.updates_per_batch == 0 and cfg.fm.coeff == 0 and cfg.discriminator.pretrain_steps == 0


# ---------------------------------------------------------------------------------- item 3
MEAN = torch.tensor([1.5, -1.0, 0.5, 0.8, -0.6])
STD = torch.tensor([0.5, 0.3, 1.0, 0.2, 0.4])


def _toy(n, expert, g):
    x = torch.randn(n, 5, generator=g)
    x = MEAN + STD * x if expert else x
    return TensorDict({"observation": x[:, :3], "action": x[:, 3:]}, [n])


def generator_mean_error(cfg, updates: int) -> torch.Tensor:
    """Train the profile's discriminator as the recipe does (pre-training, then ``updates``
    discriminator steps of expert vs agent minibatches at its lr, batch size and loss terms) on
    a 5-D Gaussian toy, and return |E[G(c = 1)] − E_expert| / std_expert per dimension."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    parts = components_from_config(cfg, 3, 2)
    disc = parts.discriminator
    demos, agent = _toy(4096, True, g), _toy(4096, False, g)
    disc.fit_normalization(demos["observation"], demos["action"])
    d = cfg.discriminator
    opt = torch.optim.Adam(disc.parameters(), lr=d.lr, betas=tuple(d.adam_betas))
    if d.pretrain_steps:
        pretrain_teacher(disc, opt, demos, d.pretrain_steps, d.pretrain_batch_size)
    update_discriminator(parts.loss, opt, demos, lambda n: agent[torch.randint(4096, (n,))], steps=updates,
                         batch_size=d.batch_size,
                         total_loss=lambda out, _: sum(v for k, v in out.items() if k.startswith("loss_")))
    s = disc.sample(2000, steps=cfg.fm.steps)
    x = torch.cat([s["denormalized", "observation"], s["denormalized", "action"]], -1)
    return (x.mean(0) - MEAN).abs() / STD


# each trains a teacher as the recipe does (1000 pre-training steps + 800 updates): 20-40 s on an idle core
@pytest.mark.slow
@pytest.mark.parametrize("profile", ["fast", "paper", "reference_code"])
def test_every_shipped_profile_has_an_expert_like_generator(profile):
    """The c = 1 samples of each shipped profile, after a fixed budget of 800 discriminator
    updates (plus the profile's own pre-training), have the expert's mean within 0.3 expert
    std in every dimension. Fails for a profile trained by the BCE alone (the pre-fix paper
    profile: about 2 std off), whose c = 1 field the BCE cannot pin down."""
    overrides = [f"profile={profile}", "task=pointmaze"]
    if profile == "reference_code":
        overrides.append("discriminator.hidden_dim=256")  # 1024 wide: the same result, 10x the test time
    err = generator_mean_error(compose_recipe(*overrides), updates=800)
    assert err.max() < 0.3, err


@pytest.mark.slow  # 800 teacher updates: ~20 s on an idle core
def test_the_generator_check_fails_on_a_bce_only_teacher():
    """The same check on the paper's Eq. 5 alone (no FM term on expert data, no pre-training):
    the c = 1 samples are far from the expert (about 7 std in one dimension at this budget)."""
    cfg = compose_recipe("profile=paper", "task=pointmaze", "discriminator.fm_bc_coeff=0",
                         "discriminator.pretrain_steps=0")
    assert generator_mean_error(cfg, updates=800).max() > 1.0


def test_an_unfitted_generator_warns_and_the_recipe_refuses_it():
    """fm.coeff > 0 with neither an FM term on expert data nor pre-training: the components warn
    (sample with c = 1 before any expert fm_loss step) and the recipe raises unless allowed."""
    disc = FlowMatchingDiscriminator(3, 2, hidden_dim=16)
    with pytest.warns(UserWarning, match="never fitted"):
        disc.sample(4, steps=2)
    disc2 = FlowMatchingDiscriminator(3, 2, hidden_dim=16)
    disc2.fm_loss(torch.randn(8, 3), torch.randn(8, 2), 1).backward()
    assert disc2.generator_fitted
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        disc2.sample(4, steps=2)
    bad = ("profile=paper", "discriminator.fm_bc_coeff=0", "discriminator.pretrain_steps=0")
    with pytest.raises(ValueError, match="allow_unfitted_generator"):
        validate(compose_recipe(*bad))
    validate(compose_recipe(*bad, "fm.allow_unfitted_generator=true"))
    validate(compose_recipe(*bad, "fm.coeff=0"))


# ---------------------------------------------------------------------------------- regularizer, order
def test_regularizer_sample_action_trains_the_log_std_and_mean_does_not():
    """fm.action=sample (Eq. 11's a ~ π(·|s_G)) gives the log-std a regularizer gradient; the
    authors' mean does not. Catches 'sample' silently falling back to the mean."""
    grads = {}
    for action in ("mean", "sample"):
        torch.manual_seed(0)
        actor, critic = make_student(3, 2, hidden_sizes=(16,))
        pairs = TensorDict({"observation": torch.randn(64, 3), "action": torch.randn(64, 2)}, [64])
        loss = FMRegularizedPPOLoss(actor, critic, fm_coeff=1.0, num_generated=64, fm_action=action,
                                    generator=lambda n: pairs[:n])  # noqa: B023  (called in this iteration)
        loss.regularization(TensorDict({}, [])).backward()
        log_std = [p for n, p in actor.named_parameters() if "log_std" in n or "scale" in n]
        assert log_std, [n for n, _ in actor.named_parameters()]
        grads[action] = sum(float(p.grad.abs().sum()) if p.grad is not None else 0.0 for p in log_std)
    assert grads["mean"] == 0.0 and grads["sample"] > 0.0
    with pytest.raises(ValueError, match="fm_action"):
        FMRegularizedPPOLoss(*make_student(3, 2), fm_action="mode")


def test_update_order_is_a_validated_choice():
    validate(compose_recipe("update_order=paper"))
    with pytest.raises(ValueError, match="update_order"):
        validate(compose_recipe("update_order=sideways"))
    with pytest.raises(ValueError, match="AIRL"):
        validate(compose_recipe("update_order=paper", "method=airl"))
