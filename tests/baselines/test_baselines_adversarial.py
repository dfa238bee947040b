"""GAIL, DRAIL, AIRL, WAIL and VAIL discriminators behind the common interface: losses, rewards,
separation, the factory."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

from torchrl_fmirl import (
    AdversarialDiscriminatorLoss,
    AIRLDiscriminator,
    AIRLDiscriminatorLoss,
    DRAILDiscriminator,
    FlowMatchingDiscriminatorLoss,
    FMRewardTransform,
    GAILDiscriminator,
    VAILDiscriminator,
    VAILDiscriminatorLoss,
    WAILDiscriminator,
    WAILDiscriminatorLoss,
    components_from_config,
    make_discriminator,
    make_discriminator_loss,
    make_reward_transform,
    make_student,
)
from torchrl_fmirl.modules.drail import cosine_alpha_bar
from torchrl_fmirl.testing import (
    eight_gaussians,
    make_discriminator_batch,
    make_rollout,
    make_transitions,
    roc_auc,
)
from torchrl_fmirl.training.components import discriminator_input, discriminator_kind, policy_log_prob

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
        disc = _train(disc, FlowMatchingDiscriminatorLoss(disc, num_samples=4, fm_bc_coeff=1.0, fm_agent_coeff=1.0),
                      400)
    e, a = eight_gaussians(1000, seed=11), eight_gaussians(1000, radius=3.0, seed=12)
    with torch.no_grad():
        auc = roc_auc(disc.logit(e[:, :1], e[:, 1:]), disc.logit(a[:, :1], a[:, 1:]))
        same = roc_auc(disc.logit(e[:, :1], e[:, 1:]), disc.logit(*eight_gaussians(1000, seed=13).split(1, -1)))
    assert auc >= 0.95
    assert abs(same - 0.5) < 0.06


# ---------------------------------------------------------------------------- AIRL, WAIL, VAIL
def _with_transitions(batch, log_prob_scale=1.0, seed=0):
    """Add AIRL's inputs (next observation exists) to a make_discriminator_batch batch."""
    g = torch.Generator().manual_seed(seed)
    for side in ("expert", "agent"):
        n = batch[side].shape[0]
        batch[side, "action_log_prob"] = -log_prob_scale * torch.rand(n, generator=g)
        batch[side, "next", "terminated"] = torch.rand(n, 1, generator=g) < 0.2
    return batch


def _loss_total(out):
    return sum(v for k, v in out.items() if k.startswith("loss_"))


def test_airl_loss_keys_shapes_and_gradients_only_to_the_discriminator():
    disc = AIRLDiscriminator(OBS, ACT, hidden_sizes=(32, 32), gamma=0.9)
    actor, _ = make_student(OBS, ACT, hidden_sizes=(16,))
    loss = AIRLDiscriminatorLoss(disc, gp_coeff=10.0)
    batch = _with_transitions(make_discriminator_batch(OBS, ACT, 40, 13, seed=0))
    # log-probs that carry a graph into the policy: the loss must not train the policy
    dist = actor.get_dist(batch["expert"].clone())
    batch["expert", "action_log_prob"] = dist.log_prob(batch["expert", "action"])
    out = loss(batch)
    assert set(out.keys()) == set(loss.out_keys)
    assert all(out[k].shape == () for k in out.keys())
    _loss_total(out).backward()
    assert all(p.grad is not None for p in disc.parameters())
    assert all(p.grad is None for p in actor.parameters())
    assert not out["f_expert"].requires_grad and not out["d_expert"].requires_grad
    # configurable keys
    batch["expert", "lp"] = batch["expert"].pop("action_log_prob")
    loss.set_keys(expert_log_prob=("expert", "lp"))
    assert torch.isfinite(loss(batch)["loss_discriminator"])
    with pytest.raises(ValueError, match="action_log_prob"):
        loss(batch.exclude(("agent", "action_log_prob")))


def test_airl_shaping_term_and_done_mask():
    disc = AIRLDiscriminator(OBS, ACT, hidden_sizes=(16,), gamma=0.9, normalize_observations=False)
    obs, act, nxt = torch.randn(6, OBS), torch.randn(6, ACT), torch.randn(6, OBS)
    log_prob, done = -torch.rand(6), torch.tensor([0, 1, 0, 1, 0, 0], dtype=torch.bool)
    with torch.no_grad():
        g, h, h_next = disc.g(obs, act), disc.h(obs), disc.h(nxt)
        logit = disc.airl_logit(obs, act, nxt, done, log_prob)
        # Eq. 45: f = g + γ h(s′)(1 − done) − h(s); logit = f − log π
        torch.testing.assert_close(logit, g + 0.9 * h_next * (~done).float() - h - log_prob)
        # done masks h(s′): the next state does not matter at terminal transitions
        other = disc.airl_logit(obs, act, nxt + 5.0, done, log_prob)
        assert torch.equal(other[done], logit[done]) and not torch.allclose(other[~done], logit[~done])
        # h ≡ 0: the logit is g − log π
        for p in disc.h_net.parameters():
            p.zero_()
        torch.testing.assert_close(disc.airl_logit(obs, act, nxt, done.unsqueeze(-1), log_prob.unsqueeze(-1)),
                                   g - log_prob)
    assert disc.logit(obs, act, next_observation=nxt, done=done, log_prob=log_prob).shape == (6,)
    with pytest.raises(ValueError, match="next_observation"):
        disc.logit(obs, act)
    with pytest.raises(ValueError, match="done"):
        disc.f(obs, act, nxt, torch.full((6,), 0.5))
    state_only = AIRLDiscriminator(OBS, ACT, hidden_sizes=(16,), state_only=True)
    assert torch.equal(state_only.g(obs, act), state_only.g(obs, act + 1.0))


def test_airl_reward_through_the_shared_transform_batches_and_env():
    disc = AIRLDiscriminator(3, 1, hidden_sizes=(16,), gamma=0.99)
    td = make_rollout(3, 1, num_envs=2, num_steps=5, episode_length=3, seed=0)
    with torch.no_grad():
        f = disc.f(td["observation"], td["action"], td["next", "observation"], td["next", "terminated"])
        g = disc.g(td["observation"], td["action"])
    expected = {"airl": f - td["action_log_prob"], "airl_f": f, "airl_g": g}
    for reward_type, value in expected.items():
        r = FMRewardTransform(disc, reward_type=reward_type, num_samples=None)(td.clone())["next", "reward"]
        assert r.shape == (2, 5, 1) and torch.isfinite(r).all()
        torch.testing.assert_close(r.squeeze(-1), value)
    with pytest.raises(ValueError, match="action_log_prob"):
        FMRewardTransform(disc, num_samples=None)(td.exclude("action_log_prob"))
    # in an env, the log-prob comes from the policy that acted
    env = TransformedEnv(GymEnv("Pendulum-v1"), DoubleToFloat())
    env.append_transform(FMRewardTransform(disc, reward_type="airl", num_samples=None))
    env.set_seed(0)
    actor, _ = make_student(3, 1, hidden_sizes=(16,))
    ro = env.rollout(4, actor)
    with torch.no_grad():
        ref = disc.airl_logit(ro["observation"], ro["action"], ro["next", "observation"],
                              ro["next", "terminated"], ro["action_log_prob"])
    torch.testing.assert_close(ro["next", "reward"].squeeze(-1), ref)
    with pytest.raises(ValueError, match="return_log_prob=True"):
        env.rollout(2)  # random actions: no log-prob


def test_discriminator_input_adds_the_policy_log_prob_of_expert_actions():
    disc = AIRLDiscriminator(OBS, ACT, hidden_sizes=(16,))
    loss = AIRLDiscriminatorLoss(disc)
    actor, _ = make_student(OBS, ACT, hidden_sizes=(16,), observation_key="obs_norm")
    norm = disc.observation_norm(in_keys=["observation"], out_keys=["obs_norm"])
    expert = make_transitions(OBS, ACT, 7, seed=1)
    agent = actor(norm(make_transitions(OBS, ACT, 5, seed=2)))
    inp = discriminator_input(loss, expert, agent, policy=actor, observation_transform=norm)
    assert "action_log_prob" not in expert.keys()  # the caller's batch is left alone
    torch.testing.assert_close(inp["expert", "action_log_prob"],
                               policy_log_prob(actor, expert, observation_transform=norm))
    assert torch.equal(inp["agent", "action_log_prob"], agent["action_log_prob"])  # the collector's, kept
    assert set(inp.keys(True, True)) == set(loss.in_keys)
    assert torch.isfinite(loss(inp)["loss_discriminator"])
    with pytest.raises(ValueError, match="policy=actor"):
        discriminator_input(loss, expert, agent)


def test_wail_critic_loss_keys_gradients_and_reward():
    disc = WAILDiscriminator(OBS, ACT, hidden_sizes=(32, 32))
    loss = WAILDiscriminatorLoss(disc)
    assert float(loss.gp_coeff) == 10.0
    batch = make_discriminator_batch(OBS, ACT, 40, 13, seed=0)
    out = loss(batch)
    assert set(out.keys()) == set(loss.out_keys) and "loss_gradient_penalty" in out.keys()
    with torch.no_grad():
        f_e = disc.critic(batch["expert", "observation"], batch["expert", "action"])
        f_a = disc.critic(batch["agent", "observation"], batch["agent", "action"])
    # Eq. 43: the critic minimizes E_agent f − E_expert f
    torch.testing.assert_close(out["loss_discriminator"].detach(), f_a.mean() - f_e.mean())
    torch.testing.assert_close(out["wasserstein_estimate"], f_e.mean() - f_a.mean())
    _loss_total(out).backward()
    assert all(p.grad is not None for p in disc.parameters())
    td = make_transitions(OBS, ACT, (3, 5), seed=0)
    r = FMRewardTransform(disc, reward_type="wail", num_samples=None)(td.clone())["next", "reward"]
    assert r.shape == (3, 5, 1) and torch.isfinite(r).all()
    with torch.no_grad():
        torch.testing.assert_close(r.squeeze(-1), disc.critic(td["observation"], td["action"]))
    with pytest.raises(ValueError, match="not a logit"):
        FMRewardTransform(disc, reward_type="gail", num_samples=None)
    with pytest.raises(ValueError, match="WAILDiscriminator"):
        WAILDiscriminatorLoss(GAILDiscriminator(OBS, ACT))


def test_vail_loss_keys_gradients_and_deterministic_reward():
    disc = VAILDiscriminator(OBS, ACT, hidden_sizes=(32,), latent_dim=8, beta_init=0.5)
    loss = VAILDiscriminatorLoss(disc, gp_coeff=1.0)
    out = loss(make_discriminator_batch(OBS, ACT, 40, 13, seed=0))
    assert set(out.keys()) == set(loss.out_keys)
    assert {"loss_discriminator", "loss_bottleneck", "kl", "beta"} <= set(out.keys())
    torch.testing.assert_close(out["loss_bottleneck"].detach(), 0.5 * (out["kl"] - 0.5))  # β (KL − I_c)
    _loss_total(out).backward()
    assert all(p.grad is not None for p in disc.parameters())
    assert "beta" in disc.state_dict()  # checkpointed with the discriminator
    td = make_transitions(OBS, ACT, (3, 5), seed=0)
    t = FMRewardTransform(disc, reward_type="gail", num_samples=None)
    r1, r2 = t(td.clone())["next", "reward"], t(td.clone())["next", "reward"]
    assert r1.shape == (3, 5, 1) and torch.isfinite(r1).all()
    assert torch.equal(r1, r2)  # z = μ at reward time
    mu, log_std = disc.encode(td["observation"], td["action"])
    assert mu.shape == log_std.shape == (3, 5, 8)


def test_vail_beta_adapts_toward_the_information_constraint():
    batch = make_discriminator_batch(OBS, ACT, 32, 32, seed=0)
    disc = VAILDiscriminator(OBS, ACT, hidden_sizes=(16,), latent_dim=4, beta_init=0.1)
    high = VAILDiscriminatorLoss(disc, information_constraint=0.0, beta_lr=1e-2)  # KL > I_c: β grows
    out = high(batch)
    assert float(disc.beta) == pytest.approx(0.1 + 1e-2 * float(out["kl"]), rel=1e-5)
    assert float(out["beta"]) == pytest.approx(0.1)  # the loss used the β from before the step
    low = VAILDiscriminatorLoss(disc, information_constraint=1e6, beta_lr=1e-2)  # KL < I_c: β shrinks, ≥ 0
    before = float(disc.beta)
    low(batch)
    assert float(disc.beta) == 0.0 < before
    low.eval()
    disc.beta.fill_(0.3)
    low(batch)
    assert float(disc.beta) == pytest.approx(0.3)  # no update outside training mode
    fixed = VAILDiscriminatorLoss(disc, beta_lr=1.0, update_beta=False)
    fixed(batch)
    assert float(disc.beta) == pytest.approx(0.3)


@pytest.mark.parametrize("kind", ["airl", "wail", "vail"])
def test_new_baselines_rewards_and_losses_finite_under_extreme_weights(kind):
    disc = make_discriminator(kind, OBS, ACT, hidden_sizes=(16,))
    with torch.no_grad():
        for p in disc.parameters():
            p.mul_(1e3)
    td = make_rollout(OBS, ACT, 2, 4, seed=0)
    td["observation"] = 1e4 * td["observation"]
    r = make_reward_transform(disc)(td)["next", "reward"]
    assert torch.isfinite(r).all()
    batch = _with_transitions(make_discriminator_batch(OBS, ACT, 16, 16, seed=0))
    out = make_discriminator_loss(disc)(batch)
    assert all(torch.isfinite(v).all() for v in out.values())


def _toy_transitions(x):
    """The 2-D toy as transitions: s = x[:, :1], a = x[:, 1:], s′ = s, never terminal,
    log π = 0 (a uniform-density policy), so AIRL must separate through f."""
    n = x.shape[0]
    return {"observation": x[:, :1], "action": x[:, 1:], "action_log_prob": torch.zeros(n),
            "next": {"observation": x[:, :1].clone(), "terminated": torch.zeros(n, 1, dtype=torch.bool)}}


@pytest.mark.parametrize("kind", ["airl", "wail", "vail"])
def test_separation_of_the_new_baselines_on_the_2d_toy(kind):
    torch.manual_seed(0)
    common = dict(normalize_observations=False)
    if kind == "airl":
        disc = AIRLDiscriminator(1, 1, hidden_sizes=(64, 64), gamma=0.99, **common)
        loss = AIRLDiscriminatorLoss(disc)
    elif kind == "wail":
        disc = WAILDiscriminator(1, 1, hidden_sizes=(64, 64), **common)
        loss = WAILDiscriminatorLoss(disc)
    else:
        disc = VAILDiscriminator(1, 1, hidden_sizes=(64, 64), latent_dim=8, beta_init=0.01, **common)
        loss = VAILDiscriminatorLoss(disc)
    # WGAN-GP's Adam momentum (Gulrajani et al.: β = (0.5, 0.9)); the default one makes the critic seed-sensitive
    opt = torch.optim.Adam(disc.parameters(), 3e-3, betas=(0.5, 0.9) if kind == "wail" else (0.9, 0.999))
    for _ in range(300):
        e, a = eight_gaussians(256), eight_gaussians(256, radius=3.0)
        total = _loss_total(loss(loss.make_input(_toy_transitions(e), _toy_transitions(a))))
        opt.zero_grad()
        total.backward()
        opt.step()
    reward = FMRewardTransform(disc, reward_type={"airl": "airl", "wail": "wail", "vail": "gail"}[kind],
                               num_samples=None)

    def score(x):
        td = TensorDict(_toy_transitions(x), batch_size=[x.shape[0]])
        return reward(td)["next", "reward"]

    e, a = eight_gaussians(1000, seed=11), eight_gaussians(1000, radius=3.0, seed=12)
    r_e, r_a = score(e), score(a)
    assert torch.isfinite(r_e).all() and torch.isfinite(r_a).all()
    assert roc_auc(r_e, r_a) >= 0.9
    assert abs(roc_auc(r_e, score(eight_gaussians(1000, seed=13))) - 0.5) < 0.06
    if kind == "airl":  # the recovered reward g separates as well
        with torch.no_grad():
            assert roc_auc(disc.g(e[:, :1], e[:, 1:]), disc.g(a[:, :1], a[:, 1:])) >= 0.9


# ---------------------------------------------------------------------------- factory
def _compose(method):
    """The recipe's config for a method (no recipe import, no recipe-side validation)."""
    from conftest import compose_recipe

    return compose_recipe(f"method={method}", "task=pointmaze", "profile=fast")


@pytest.mark.parametrize("method", ["fmirl", "gail", "drail", "airl", "wail", "vail"])
def test_factory_builds_every_method_from_its_config(method):
    cfg = _compose(method)
    kind = {"fmirl": "fm"}.get(method, method)
    assert cfg.discriminator.kind == kind and (method == "fmirl" or cfg.fm.coeff == 0)
    # each kind's section holds its own keys only (small and fast networks)
    if kind in ("fm", "drail"):
        cfg.discriminator.hidden_dim, cfg.discriminator.num_layers = 16, 1
        assert "hidden_sizes" not in cfg.discriminator
    else:
        cfg.discriminator.hidden_sizes = [16]
        assert "temperature" not in cfg.discriminator and "hidden_dim" not in cfg.discriminator
    cfg.reward.num_samples = 4
    parts = components_from_config(cfg, OBS, ACT)
    assert parts.kind == kind and discriminator_kind(parts.discriminator) == kind
    assert parts.loss.discriminator is parts.discriminator is parts.reward_transform.discriminator
    assert parts.generative == (kind in ("fm", "drail"))
    expected_loss = {"fm": FlowMatchingDiscriminatorLoss, "drail": FlowMatchingDiscriminatorLoss,
                     "gail": AdversarialDiscriminatorLoss, "airl": AIRLDiscriminatorLoss,
                     "wail": WAILDiscriminatorLoss, "vail": VAILDiscriminatorLoss}[kind]
    assert type(parts.loss) is expected_loss
    if kind == "airl":
        assert float(parts.discriminator.gamma) == pytest.approx(cfg.ppo.gamma)
    if kind == "wail":
        assert float(parts.loss.gp_coeff) == 10.0
    actor, _ = make_student(OBS, ACT, hidden_sizes=(16,))
    expert = make_transitions(OBS, ACT, 9, seed=1)
    agent = actor(make_transitions(OBS, ACT, 6, seed=2))
    out = parts.loss(discriminator_input(parts.loss, expert, agent, policy=actor))
    assert torch.isfinite(_loss_total(out))
    r = parts.reward_transform(actor(make_rollout(OBS, ACT, 2, 3, seed=0)))["next", "reward"]
    assert r.shape == (2, 3, 1) and torch.isfinite(r).all()


def test_factory_rejects_unknown_kinds_and_options():
    with pytest.raises(ValueError, match="kind"):
        make_discriminator("bogus", OBS, ACT)
    with pytest.raises(ValueError, match="latent_dim"):
        make_discriminator("gail", OBS, ACT, latent_dim=3)
    disc = make_discriminator("vail", OBS, ACT, hidden_sizes=(8,), latent_dim=3)
    with pytest.raises(ValueError, match="fm_bc_coeff"):
        make_discriminator_loss(disc, fm_bc_coeff=1.0)
    assert make_reward_transform(disc).reward_type == "gail"
