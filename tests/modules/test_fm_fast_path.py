"""The FM discriminator's fast path (``FastPath``, the ``speed.fm_*`` switches of recipes/fmirl_ppo.py and
``speed.fused_adam_discriminator``) computes what the plain path does, on a fixed seed:

- distances and logits (common random numbers and independent draws, antithetic and stratified t, with
  and without autograd, several chunks of draws and of network rows), the reward of
  ``FMRewardTransform.reward``, the generator's ``sample`` (Euler and midpoint), and discriminator
  updates (losses and parameters after a few Adam steps);
- tolerances cover float reordering only (``TOL``); each comparison is also run against a deliberately
  broken fast path (the time grid gathered one step off, the labels swapped in the shared first layer, the
  ODE's step times shifted by one, a wrong Adam step) and must then fail, so a real bug of that kind would
  be caught.
"""
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_fmirl.modules.discriminator import FastPath, FlowMatchingDiscriminator
from torchrl_fmirl.modules.ode import evaluation_times, integrate
from torchrl_fmirl.modules.vector_field import ConditionalVectorField
from torchrl_fmirl.objectives.discriminator_loss import FlowMatchingDiscriminatorLoss
from torchrl_fmirl.training.steps import sample_rows, update_discriminator
from torchrl_fmirl.transforms.fm_reward import FMRewardTransform

OBS, ACT = 5, 2
TOL = dict(rtol=1e-5, atol=2e-5)  # float reordering (sums, fused adds, gathered rows) moves values by ~1e-6
ALL_ON = {"fm_time_grid": True, "fm_shared_first_linear": True, "fm_inference_kernels": True,
          "fm_chunk_rows": 96, "fused_adam_discriminator": True}
SWITCHES = [{"fm_time_grid": True}, {"fm_shared_first_linear": True}, {"fm_inference_kernels": True},
            {"fm_chunk_rows": 96}, {"fm_chunk_rows": 7}, ALL_ON]
IDS = ["time_grid", "shared_first_linear", "inference_kernels", "chunk_rows96", "chunk_rows7", "all"]


def _disc(speed=None, *, scheme="antithetic", crn=True, max_chunk_rows=1 << 16, opt=None):
    torch.manual_seed(0)
    disc = FlowMatchingDiscriminator(OBS, ACT, hidden_dim=32, num_layers=3, num_samples=1, time_sampling=scheme,
                                     noise_scale=0.5, common_random_numbers=crn, fm_num_steps=100,
                                     max_chunk_rows=max_chunk_rows)
    disc.fit_normalization(torch.randn(200, OBS) * 2 + 1, torch.rand(200, ACT) * 2 - 1)
    disc.expert_fit_steps += 1
    if speed is not None:
        disc.configure_speed(speed, opt)
    return disc


def _data(n=150):
    g = torch.Generator().manual_seed(7)
    return torch.randn(n, OBS, generator=g) * 2 + 1, torch.rand(n, ACT, generator=g) * 2 - 1


def _close(a, b) -> bool:
    return torch.allclose(a, b, **TOL)


def _distances(disc, S=10, grad=False):
    obs, act = _data()
    torch.manual_seed(3)
    with torch.set_grad_enabled(grad):
        return disc.distance(obs, act, None, num_samples=S)


# ---------------------------------------------------------------------------- distance / logit
@pytest.mark.parametrize("speed", SWITCHES, ids=IDS)
@pytest.mark.parametrize("crn", [True, False], ids=["crn", "independent"])
@pytest.mark.parametrize("grad", [False, True], ids=["no_grad", "grad"])
def test_distance_matches_plain(speed, crn, grad):
    # max_chunk_rows=500: three chunks of draws for 150 points x 2 labels x S = 10
    plain = _distances(_disc(scheme="antithetic", crn=crn, max_chunk_rows=500), grad=grad)
    fast = _distances(_disc(speed, scheme="antithetic", crn=crn, max_chunk_rows=500), grad=grad)
    assert fast.shape == plain.shape == (150, 2)
    assert _close(fast, plain), (fast - plain).abs().max()


@pytest.mark.parametrize("scheme", ["stratified", "uniform"])
def test_distance_matches_plain_without_time_grid(scheme):
    """Non-grid times: the time-grid switch must leave the per-row embedding in place."""
    plain = _distances(_disc(scheme=scheme))
    fast = _distances(_disc(ALL_ON, scheme=scheme))
    assert _close(fast, plain)


def test_logit_gradients_match_plain():
    """The training pass (S = 1, both labels): the same gradients for every parameter."""
    grads = []
    for speed in (None, ALL_ON):
        disc = _disc(speed)
        obs, act = _data(64)
        torch.manual_seed(3)
        disc.logit(obs, act, num_samples=1).square().mean().backward()
        grads.append([p.grad.clone() for p in disc.parameters()])
    for a, b in zip(*grads):
        assert _close(a, b), (a - b).abs().max()


def test_a_field_the_fast_path_cannot_call_runs_plain_and_says_so(caplog):
    """A user's own vector field (no ConditionalVectorField entry points) with the switches on: the
    distances are the plain path's, and the reason is logged (catches a silent fallback or a fast
    path that calls methods the field lacks)."""

    class Wrapped(torch.nn.Module):  # the same field, exposing only what the plain path calls
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, x, t, c):
            return self.inner(x, t, c)

        def forward_labels(self, x, t, labels):  # both labels on common random numbers
            return self.inner.forward_labels(x, t, labels)

    plain = _disc()
    custom = _disc()
    custom.vector_field = Wrapped(custom.vector_field)
    with caplog.at_level("INFO", logger="torchrl_fmirl"):
        custom.configure_speed(ALL_ON)
    assert any("Wrapped is not a ConditionalVectorField" in r.getMessage() for r in caplog.records)
    assert torch.equal(_distances(plain), _distances(custom))


def test_time_grid_off_by_one_is_caught(monkeypatch):
    plain = _distances(_disc())
    real = ConditionalVectorField.embed_time_grid
    monkeypatch.setattr(ConditionalVectorField, "embed_time_grid",
                        lambda self, index, G: real(self, (index + 1).clamp(max=G - 1), G))
    assert not _close(_distances(_disc({"fm_time_grid": True})), plain)


def test_shared_first_linear_label_mixup_is_caught(monkeypatch):
    plain = _distances(_disc())
    real = ConditionalVectorField.forward_labels
    monkeypatch.setattr(ConditionalVectorField, "forward_labels",
                        lambda self, x, t, labels, **kw: real(self, x, t, labels.flip(0), **kw)
                        if kw.get("share_first_linear") else real(self, x, t, labels, **kw))
    assert not _close(_distances(_disc({"fm_shared_first_linear": True})), plain)


def test_sub_chunk_misalignment_is_caught(monkeypatch):
    """Row chunks that pair points with another point's draws."""
    plain = _distances(_disc())
    disc = _disc({"fm_chunk_rows": 96})
    real = disc._errors_both
    monkeypatch.setattr(disc, "_errors_both", lambda x1s, t, x0, *a: real(x1s.roll(1, 0), t, x0, *a))
    assert not _close(_distances(disc), plain)


# ---------------------------------------------------------------------------- reward
def _reward(speed):
    disc = _disc(speed)
    transform = FMRewardTransform(disc, reward_type="airl_positive", num_samples=10, logit_normalization="rms",
                                  offset=5.0)
    obs, act = _data()
    torch.manual_seed(4)
    first = transform.reward(obs, act)  # also sets the running mean square
    return torch.stack((first, transform.reward(obs, act)))


@pytest.mark.parametrize("speed", SWITCHES, ids=IDS)
def test_reward_matches_plain(speed):
    plain, fast = _reward(None), _reward(speed)
    assert _close(fast, plain), (fast - plain).abs().max()
    assert plain.std() > 0.1  # a reward that varies, not a clipped constant


# ---------------------------------------------------------------------------- generator
def _sample(speed, solver="euler", steps=40):
    disc = _disc(speed)
    torch.manual_seed(5)
    out = disc.sample(300, steps=steps, solver=solver)
    return torch.cat((out["observation"], out["action"], out["denormalized", "observation"]), -1)


@pytest.mark.parametrize("solver", ["euler", "midpoint"])
@pytest.mark.parametrize("speed", [{"fm_inference_kernels": True}, ALL_ON], ids=["inference_kernels", "all"])
def test_sample_matches_plain(speed, solver):
    plain, fast = _sample(None, solver), _sample(speed, solver)
    assert _close(fast, plain), (fast - plain).abs().max()


def test_evaluation_times_are_the_solvers():
    seen = []
    integrate(lambda x, t: seen.append(t[0].clone()) or torch.zeros_like(x), torch.zeros(3, 2), steps=7,
              solver="midpoint")
    assert torch.equal(evaluation_times(7, "midpoint"), torch.stack(seen))


def test_sample_step_time_shift_is_caught(monkeypatch):
    import torchrl_fmirl.modules.discriminator as module

    plain = _sample(None)
    real = module.evaluation_times
    monkeypatch.setattr(module, "evaluation_times", lambda steps, solver, device=None:
                        torch.cat((real(steps, solver, device=device)[1:], torch.ones(1))))
    assert not _close(_sample({"fm_inference_kernels": True}), plain)


def test_sample_label_mixup_is_caught(monkeypatch):
    plain = _sample(None)
    real = ConditionalVectorField.input_bias
    monkeypatch.setattr(ConditionalVectorField, "input_bias", lambda self, t, c: real(self, t, 1 - int(c)))
    assert not _close(_sample({"fm_inference_kernels": True}), plain)


# ---------------------------------------------------------------------------- discriminator updates
def _updates(speed, steps=4, sabotage=None):
    disc = _disc()
    opt = torch.optim.Adam(disc.parameters(), lr=1e-2)
    if speed is not None:
        disc.configure_speed(speed, opt)
    if sabotage is not None:
        sabotage(opt)
    loss = FlowMatchingDiscriminatorLoss(disc, num_samples=1, fm_bc_coeff=1.0)
    obs, act = _data(300)
    demos = TensorDict({"observation": obs[:150], "action": act[:150]}, [150])
    agent = TensorDict({"observation": obs[150:], "action": act[150:]}, [150])
    torch.manual_seed(6)
    out = update_discriminator(loss, opt, demos, lambda n: sample_rows(agent, n), steps=steps, batch_size=64,
                               total_loss=lambda o, what: sum(v for k, v in o.items() if k.startswith("loss_")))
    return out, [p.detach().clone() for p in disc.parameters()]


def _same_updates(a, b) -> bool:
    (out_a, params_a), (out_b, params_b) = a, b
    losses = all(abs(out_a[k] - out_b[k]) <= TOL["atol"] + TOL["rtol"] * abs(out_a[k]) for k in out_a)
    return losses and all(_close(x, y) for x, y in zip(params_a, params_b))


@pytest.mark.parametrize("speed", [{"fm_time_grid": True}, {"fm_shared_first_linear": True},
                                   {"fused_adam_discriminator": True}, ALL_ON],
                         ids=["time_grid", "shared_first_linear", "fused_adam", "all"])
def test_discriminator_updates_match_plain(speed):
    plain, fast = _updates(None), _updates(speed)
    assert set(plain[0]) == set(fast[0]) and "disc/loss_fm_bc" in plain[0]
    assert _same_updates(plain, fast), {k: (plain[0][k], fast[0][k]) for k in plain[0]}


def test_wrong_adam_step_is_caught():
    def sabotage(opt):  # a kernel that got the bias correction wrong would move the parameters like this
        for group in opt.param_groups:
            group["betas"] = (0.8, 0.999)

    assert not _same_updates(_updates(None), _updates({"fused_adam_discriminator": True}, sabotage=sabotage))


# ---------------------------------------------------------------------------- configuration
def test_recipe_speed_section_turns_every_switch_on():
    speed = OmegaConf.load(Path(__file__).parents[2] / "recipes/config/fmirl_ppo.yaml").speed
    opt = torch.optim.Adam(_disc().parameters())
    disc = _disc(speed, opt=opt)
    assert disc.fast_path == FastPath(time_grid=True, shared_first_linear=True, inference_kernels=True,
                                      chunk_rows=4096)
    assert all(g["fused"] for g in opt.param_groups)
    assert _disc({}).fast_path == FastPath()  # no keys: the plain path


@pytest.mark.parametrize("bad", [{"fm_time_grid": "yes"}, {"fm_chunk_rows": -1}, {"fm_chunk_rows": 1.5}])
def test_configure_speed_rejects_bad_values(bad):
    with pytest.raises(ValueError, match="speed.fm_"):
        _disc(bad)


FM_PLAIN = ["speed.fm_time_grid=false", "speed.fm_shared_first_linear=false", "speed.fm_inference_kernels=false",
            "speed.fm_chunk_rows=0", "speed.fused_adam_discriminator=false"]


@pytest.mark.slow
def test_recipe_logs_the_same_losses_with_and_without_the_fm_switches(tmp_path):
    """recipes/fmirl_ppo.py end to end (pointmaze, 2 iterations, antithetic t, S = 4 with rows chunked
    by 8): the fm_* switches and the fused discriminator Adam on (the yaml's defaults) vs off."""
    from recipe_compare import assert_same_logs

    assert_same_logs(tmp_path, ["discriminator.updates_per_batch=3", "speed.fm_chunk_rows=8"], FM_PLAIN,
                     ("disc/loss_discriminator", "disc/loss_fm_bc", "train/learned_reward_mean",
                      "train/learned_reward_std",
                      "fm/generator_mean_error", "train/loss_objective", "train/loss_fm_regularization"))
