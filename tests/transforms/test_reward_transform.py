"""FMRewardTransform and DiscountedReturnNormalization."""
import functools
import math

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

import conftest
from torchrl_fmirl import DiscountedReturnNormalization, FMRewardTransform
from torchrl_fmirl.testing import make_rollout, make_transitions

OBS, ACT = 3, 1  # Pendulum-v1


make_disc = functools.partial(conftest.make_disc, OBS, ACT)


def seeded(fn, seed=0):
    torch.manual_seed(seed)
    return fn()


@pytest.mark.parametrize("reward_type", ["airl", "gail", "airl_positive", "raw"])
def test_reward_types_from_the_logit(reward_type):
    disc = make_disc()
    t = FMRewardTransform(disc, reward_type=reward_type, num_samples=8, offset=20.0)
    td = make_transitions(OBS, ACT, (5, 3), seed=0)
    out = seeded(lambda: t(td.clone()))
    r = out["next", "reward"]
    assert r.shape == (5, 3, 1)
    logit = seeded(lambda: disc.logit(td["observation"], td["action"], num_samples=8)).unsqueeze(-1)
    d = torch.sigmoid(logit)
    expected = {
        "airl": torch.log(d) - torch.log1p(-d),  # Eq. 6: log D − log(1 − D)
        "gail": -torch.log1p(-d),
        "airl_positive": torch.log(d) - torch.log1p(-d) + 20.0,
        "raw": d,
    }[reward_type]
    torch.testing.assert_close(r, expected, rtol=1e-4, atol=1e-4)


def test_airl_reward_is_exactly_the_logit():
    disc = make_disc(temperature=0.1)
    t = FMRewardTransform(disc, num_samples=4)
    obs, act = torch.randn(64, OBS), torch.randn(64, ACT)
    r = seeded(lambda: t.reward(obs, act))
    logit = seeded(lambda: disc.logit(obs, act, num_samples=4))
    assert torch.equal(r, logit)


@pytest.mark.parametrize("scale", [1e8, 1e30])
@pytest.mark.parametrize("reward_type", ["airl", "gail", "raw"])
def test_reward_finite_under_extreme_weights(scale, reward_type):
    disc = make_disc()
    with torch.no_grad():
        for p in disc.parameters():
            p.mul_(scale)
    t = FMRewardTransform(disc, reward_type=reward_type, num_samples=4, temperature=1e-3)
    r = t.reward(1e4 * torch.randn(32, OBS), 1e4 * torch.randn(32, ACT))
    assert torch.isfinite(r).all()


def test_bad_arguments_raise():
    disc = make_disc()
    with pytest.raises(ValueError, match="reward_type"):
        FMRewardTransform(disc, reward_type="wasserstein")
    with pytest.raises(ValueError, match="num_samples"):
        FMRewardTransform(disc, num_samples=0)
    with pytest.raises(ValueError, match="Unknown FMRewardTransform arguments"):
        FMRewardTransform(disc, nosie_scale=0.5)
    t = FMRewardTransform(disc, observation_key="obs_missing")
    with pytest.raises(ValueError, match="obs_missing"):
        t(make_transitions(OBS, ACT, 3))


class _ConstantPolicy(torch.nn.Module):
    """Deterministic, RNG-free policy so that the only random draws are the reward's."""

    def forward(self, td):
        td["action"] = 0.3 * torch.ones(*td.batch_size, ACT)
        return td


def _env(with_reward=None):
    env = TransformedEnv(GymEnv("Pendulum-v1"), DoubleToFloat())
    if with_reward is not None:
        env.append_transform(with_reward)
    env.set_seed(0)
    return env


def test_same_rewards_in_env_collector_postproc_and_replay_buffer():
    """One point per network chunk makes the random draws identical whatever the batching, so
    the three ways of using the transform must give bit-identical rewards."""
    S = 4
    disc = make_disc(max_chunk_rows=2 * S)
    # three transforms sharing ONE live discriminator (a transform has a single parent)
    transform, postproc, rb_transform = (FMRewardTransform(disc, num_samples=S) for _ in range(3))
    steps = 6

    env = _env(transform)
    assert env.reward_spec.shape == (1,)
    torch.manual_seed(0)
    in_env = env.rollout(steps, _ConstantPolicy(), break_when_any_done=False)
    r_env = in_env["next", "reward"]

    raw_env = _env()
    collector = Collector(raw_env, _ConstantPolicy(), frames_per_batch=steps, total_frames=steps,
                          postproc=postproc, auto_register_policy_transforms=False)
    torch.manual_seed(0)
    batch = next(iter(collector))
    collector.shutdown()
    torch.testing.assert_close(batch["observation"], in_env["observation"])
    assert torch.equal(batch["next", "reward"], r_env)

    raw = _env().rollout(steps, _ConstantPolicy(), break_when_any_done=False)
    assert not torch.equal(raw["next", "reward"], r_env)  # the env reward was replaced
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(steps), batch_size=steps, transform=rb_transform)
    rb.extend(raw)
    torch.manual_seed(0)
    sampled = rb[torch.arange(steps)]
    torch.testing.assert_close(sampled["observation"], in_env["observation"])
    assert torch.equal(sampled["next", "reward"], r_env)


def test_custom_reward_key_updates_reward_spec():
    disc = make_disc()
    env = TransformedEnv(GymEnv("Pendulum-v1"), DoubleToFloat())
    env.append_transform(FMRewardTransform(disc, num_samples=2, reward_key="fm_reward"))
    assert "fm_reward" in env.full_reward_spec.keys()
    td = env.rollout(3, _ConstantPolicy())
    assert td["next", "fm_reward"].shape == (3, 1)
    assert "reward" in td["next"].keys()


# ----------------------------------------------------------------------- reward normalization
def _manual_discounted_norm(rewards, dones, gamma, eps=1e-8):
    """Reference: running discounted return per env, statistics over all returns seen."""
    n_env, T = rewards.shape
    ret = torch.zeros(n_env)
    seen = []
    for t in range(T):
        ret = ret * gamma + rewards[:, t]
        seen.append(ret.clone())
        ret = torch.where(dones[:, t], torch.zeros_like(ret), ret)
    allr = torch.stack(seen).reshape(-1)
    count = 1e-4 + allr.numel()
    mean = allr.mean() * allr.numel() / count  # noqa: F841  (for reference: only the scale is used)
    var = (allr.var(unbiased=False) * allr.numel() + allr.mean() ** 2 * (1e-4 * allr.numel() / count)
           + 1e-4) / count
    return rewards / (var + eps).sqrt()


def test_discounted_return_normalization_matches_reference():
    td = make_rollout(OBS, ACT, num_envs=3, num_steps=20, episode_length=7, seed=0)
    norm = DiscountedReturnNormalization(gamma=0.9)
    out = norm(td.clone())
    expected = _manual_discounted_norm(td["next", "reward"].squeeze(-1), td["next", "done"].squeeze(-1), 0.9)
    torch.testing.assert_close(out["next", "reward"].squeeze(-1), expected, rtol=1e-4, atol=1e-5)
    assert norm.return_stats.count > 60


def test_discounted_return_normalization_env_and_batch_agree():
    steps = 12
    env_norm = DiscountedReturnNormalization(gamma=0.95)
    env = TransformedEnv(GymEnv("Pendulum-v1"), DoubleToFloat())
    env.append_transform(env_norm)
    env.set_seed(0)
    stepped = env.rollout(steps, _ConstantPolicy(), break_when_any_done=False)
    raw_env = TransformedEnv(GymEnv("Pendulum-v1"), DoubleToFloat())
    raw_env.set_seed(0)
    raw = raw_env.rollout(steps, _ConstantPolicy(), break_when_any_done=False)
    batch_norm = DiscountedReturnNormalization(gamma=0.95)
    batched = batch_norm(raw.clone())
    torch.testing.assert_close(env_norm.return_stats.var, batch_norm.return_stats.var)
    # the env version scales each step by the statistics up to that step, the batch version
    # by those of the whole batch: the last step agrees exactly
    torch.testing.assert_close(stepped["next", "reward"][-1], batched["next", "reward"][-1])
    assert math.isfinite(float(batched["next", "reward"].abs().max()))


def test_discounted_return_normalization_rejects_bad_gamma():
    with pytest.raises(ValueError, match="gamma"):
        DiscountedReturnNormalization(gamma=1.5)
