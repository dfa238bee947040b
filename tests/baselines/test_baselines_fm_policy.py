"""Online-updated FM policies (torchrl_fmirl.baselines.fm_policy, fm_policy_losses, fm_density):
FM-PPO, FM-A2C and FPO losses on synthetic TensorDicts, the FM-PPO density (Eq. 21), FPO's ratio,
and subprocess smoke runs of recipes/fm_policy_rl.py."""
import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_fmirl import make_student
from torchrl_fmirl.baselines import (
    FlowMatchingBCPolicy,
    FlowMatchingRLPolicy,
    FMA2CLoss,
    FMPPOLoss,
    FPOLoss,
    cfm_losses,
    flow_log_prob,
    flow_model_of,
    make_action_value_network,
    make_fm_policy_loss,
    rademacher_probes,
)

ROOT = Path(__file__).resolve().parents[2]
ALGOS = ["fm_ppo", "fm_a2c", "fpo"]
DS, DA, B = 4, 2, 32
SMALL = {"hidden_dim": 32, "num_layers": 2, "num_time_frequencies": 8}


def make_parts(algo, steps=5, **loss_kwargs):
    torch.manual_seed(0)
    actor = FlowMatchingRLPolicy(DS, DA, steps=steps, low=-1.0, high=1.0, **SMALL)
    _, critic = make_student(DS, DA, hidden_sizes=(32, 32))
    qvalue = make_action_value_network(DS, DA, hidden_sizes=(32, 32)) if algo == "fm_a2c" else None
    loss = make_fm_policy_loss(algo, actor, critic, qvalue, **loss_kwargs)
    return actor, critic, qvalue, loss


def rollout(actor, n=B):
    td = TensorDict({"observation": torch.randn(n, DS)}, [n])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
    td["advantage"] = torch.randn(n, 1)
    td["value_target"] = torch.randn(n, 1)
    return td


def test_policy_contract():
    actor = FlowMatchingRLPolicy(DS, DA, steps=4, low=-0.5, high=0.5, **SMALL)
    assert actor.in_keys == ["observation"] and actor.out_keys == ["action", "fm_action", "fm_noise"]
    td = rollout(actor)
    assert td["action"].shape == td["fm_action"].shape == td["fm_noise"].shape == (B, DA)
    assert (td["action"].abs() <= 0.5).all()
    assert torch.equal(td["action"], td["fm_action"].clamp(-0.5, 0.5))
    model = actor.model
    assert torch.allclose(model.integrate(td["observation"], td["fm_noise"]), td["fm_action"])  # a = Φθ(ξ; s)
    with set_exploration_type(ExplorationType.DETERMINISTIC):  # ξ = 0: one repeatable action
        a = actor(TensorDict({"observation": td["observation"]}, [B]))
        b = actor(TensorDict({"observation": td["observation"]}, [B]))
    assert (a["fm_noise"] == 0).all() and torch.equal(a["action"], b["action"])
    bc = FlowMatchingBCPolicy(DS, DA, steps=4, **SMALL)  # FP's model: the same pieces
    assert flow_model_of(bc) is bc.module and flow_model_of(actor) is actor.model
    actor.model.load_state_dict(bc.module.state_dict())
    with pytest.raises(ValueError, match="3 out_keys"):
        FlowMatchingRLPolicy(DS, DA, out_keys=["action"])
    with pytest.raises(ValueError, match="steps"):
        FlowMatchingRLPolicy(DS, DA, steps=0)
    with pytest.raises(TypeError, match="flow-matching policy"):
        flow_model_of(torch.nn.Linear(2, 2))


@pytest.mark.parametrize("algo", ALGOS)
def test_loss_keys_set_keys_and_shapes(algo):
    actor, _, _, loss = make_parts(algo)
    td = loss.prepare_rollout(rollout(actor))
    expected = {"fm_ppo": {"action_log_prob": (B,), "fm_probe": (B, 1, DA)},
                "fpo": {"fpo_noise": (B, 8, DA), "fpo_time": (B, 8), "fpo_cfm_loss": (B, 8)}, "fm_a2c": {}}[algo]
    for key, shape in expected.items():
        assert td[key].shape == shape, key
    out = loss(td)
    assert sorted(out.keys()) == sorted(loss.out_keys)
    assert {"loss_objective", "loss_critic"} <= set(out.keys())
    for key, value in out.items():
        assert value.shape == () and torch.isfinite(value), key
    assert set(loss.in_keys) <= set(td.keys(True))

    # renamed keys: the policy reads ("agent", "obs"), the critics read it too
    torch.manual_seed(0)
    actor2 = FlowMatchingRLPolicy(DS, DA, steps=5, in_keys=[("agent", "obs")], out_keys=["action", "raw", "fm_noise"],
                                  **SMALL)
    _, critic2 = make_student(DS, DA, hidden_sizes=(32, 32), observation_key=("agent", "obs"))
    q2 = (make_action_value_network(DS, DA, observation_key=("agent", "obs"), action_key="raw")
          if algo == "fm_a2c" else None)
    loss2 = make_fm_policy_loss(algo, actor2, critic2, q2)
    loss2.set_keys(observation=("agent", "obs"), action="raw", value_target="ret")
    assert ("agent", "obs") in loss2.in_keys and "raw" in loss2.in_keys and "ret" in loss2.in_keys
    td2 = TensorDict({"agent": {"obs": td["observation"]}, "raw": td["fm_action"], "advantage": td["advantage"],
                      "ret": td["value_target"]}, [B])
    out2 = loss2(loss2.prepare_rollout(td2))
    assert torch.isfinite(out2["loss_objective"])
    with pytest.raises(ValueError, match="'fm_action' not found"):
        loss(td.exclude("fm_action"))


@pytest.mark.parametrize("algo", ALGOS)
def test_gradients_reach_only_the_policy_and_the_critics(algo):
    actor, critic, qvalue, loss = make_parts(algo)
    td = loss.prepare_rollout(rollout(actor))
    if algo != "fm_a2c":  # move away from the old parameters so that the ratio is not flat
        with torch.no_grad():
            for p in actor.parameters():
                p.add_(0.01 * torch.randn_like(p))
    groups = {"policy": actor, "critic": critic, **({"qvalue": qvalue} if qvalue is not None else {})}
    reaches = {"loss_objective": {"policy"}, "loss_critic": {"critic", "qvalue"} & set(groups)}
    if algo == "fm_ppo":
        loss.entropy_coeff = 0.1
        reaches["loss_entropy"] = {"policy"}
    for key, allowed in reaches.items():
        loss.zero_grad(set_to_none=True)
        loss(td)[key].backward()
        for name, module in groups.items():
            got = any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())
            assert got == (name in allowed), (key, name)


def test_fpo_ratio_is_exactly_one_at_identical_parameters():
    actor, _, _, loss = make_parts("fpo", num_samples=4)
    assert isinstance(loss, FPOLoss)
    td = loss.prepare_rollout(rollout(actor))
    noise, time = td["fpo_noise"].clone(), td["fpo_time"].clone()
    assert torch.equal(loss.cfm_losses(td), td["fpo_cfm_loss"])  # same (ε, t), same θ: ℓ_new == ℓ_old
    out = loss(td)
    assert out["ratio"] == 1.0 and out["kl_approx"] == 0.0 and out["clip_fraction"] == 0.0
    loss.prepare_rollout(td)  # stored draws are kept (only ℓ_old is recomputed)
    assert torch.equal(td["fpo_noise"], noise) and torch.equal(td["fpo_time"], time)
    # the stored ℓ_old is the CFM loss of Eq. 38 at a_1 = the taken action
    m = actor.model
    t, eps = time[:, 0], noise[:, 0]
    a_t = (1 - t).unsqueeze(-1) * eps + t.unsqueeze(-1) * td["fm_action"]
    ref = (m.velocity(a_t, m.normalize(td["observation"]), t) - (td["fm_action"] - eps)).pow(2).mean(-1)
    assert torch.allclose(td["fpo_cfm_loss"][:, 0], ref, atol=1e-6)
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    assert loss(td)["ratio"] != 1.0
    with pytest.raises(ValueError, match="time must have shape"):
        cfm_losses(m, td["observation"], td["fm_action"], noise, time[:, :2])


def test_fm_ppo_log_prob_consistency():
    actor, _, _, loss = make_parts("fm_ppo", steps=5)
    assert isinstance(loss, FMPPOLoss)
    td = loss.prepare_rollout(rollout(actor))
    logp = td["action_log_prob"]
    assert logp.shape == (B,) and torch.isfinite(logp).all()
    assert torch.equal(loss.log_prob(td), logp)  # with the graph (the loss) == without (the rollout)
    out = loss(td)
    assert out["ratio"] == 1.0 and out["kl_approx"] == 0.0 and out["entropy"] == -logp.mean()
    # exact trace vs Hutchinson with many probes
    m, obs, act = actor.model, td["observation"][:4], td["fm_action"][:4]
    exact = flow_log_prob(m, obs, act)
    hutch = flow_log_prob(m, obs, act, rademacher_probes((4,), 2000, DA))
    assert torch.allclose(exact, hutch, atol=0.02)
    with pytest.raises(ValueError, match="probes must have shape"):
        flow_log_prob(m, obs, act, torch.ones(4, DA))
    # a zero field is the identity flow: log π(a | s) = log N(a; 0, I)
    head = m.field.head[-1]
    with torch.no_grad():
        head.weight.zero_()
        head.bias.zero_()
    std_normal = torch.distributions.Normal(0.0, 1.0).log_prob(act).sum(-1)
    assert torch.allclose(flow_log_prob(m, obs, act), std_normal, atol=1e-5)


def test_fm_ppo_density_matches_the_sampler_in_1d():
    """Eq. 21 with K = 10 backward Euler steps integrates to ≈ 1 and has the samples' mean/std."""
    torch.manual_seed(0)
    actor = FlowMatchingRLPolicy(3, 1, steps=10, **SMALL)
    m, obs = actor.model, torch.randn(3)
    grid = torch.linspace(-10, 10, 2001).unsqueeze(-1)
    p = flow_log_prob(m, obs.expand(2001, 3), grid).exp()
    dx = 20 / 2000
    mass = float(p.sum() * dx)
    mean = float((p * grid.squeeze(-1)).sum() * dx / mass)
    std = float(((p * grid.squeeze(-1) ** 2).sum() * dx / mass - mean ** 2) ** 0.5)
    with torch.no_grad():
        a = m.integrate(obs.expand(20000, 3), torch.randn(20000, 1)).squeeze(-1)
    assert abs(mass - 1) < 0.03
    assert abs(mean - float(a.mean())) < 0.05 and abs(std - float(a.std())) < 0.05


def test_fm_a2c_objective_is_minus_q_of_the_reparameterised_action():
    actor, critic, qvalue, loss = make_parts("fm_a2c")
    assert isinstance(loss, FMA2CLoss)
    td = rollout(actor)
    torch.manual_seed(3)
    out = loss(td)
    torch.manual_seed(3)  # the loss draws ξ ~ N(0, I) with the same generator state
    xi = torch.randn(B, DA)
    q_in = TensorDict({"observation": td["observation"],
                       "fm_action": actor.model.integrate(td["observation"], xi)}, [B])
    assert torch.allclose(out["loss_objective"], -qvalue(q_in)["state_action_value"].mean(), atol=1e-6)
    bad_q = make_action_value_network(DS, DA, action_key="other")
    with pytest.raises(ValueError, match="lacks the loss's action key"):
        FMA2CLoss(actor, critic, bad_q)(td)


def test_bad_arguments():
    actor = FlowMatchingRLPolicy(DS, DA, **SMALL)
    _, critic = make_student(DS, DA, hidden_sizes=(32, 32))
    with pytest.raises(ValueError, match="Unknown FM-policy algorithm"):
        make_fm_policy_loss("ppo", actor, critic)
    with pytest.raises(ValueError, match="needs a qvalue_network"):
        make_fm_policy_loss("fm_a2c", actor, critic)
    with pytest.raises(ValueError, match="clip_epsilon"):
        FMPPOLoss(actor, critic, clip_epsilon=0.0)
    with pytest.raises(ValueError, match="trace_estimator"):
        FMPPOLoss(actor, critic, trace_estimator="skilling")
    with pytest.raises(ValueError, match="num_samples"):
        FPOLoss(actor, critic, num_samples=0)
    with pytest.raises(TypeError, match="critic_network"):
        FPOLoss(actor, torch.nn.Linear(DS, 1))
    loss = FMPPOLoss(actor, critic)
    td = loss.prepare_rollout(rollout(actor))
    td["advantage"] = torch.randn(B, 3)
    with pytest.raises(ValueError, match="advantage must have shape"):
        loss(td)


# ------------------------------------------------------------------------------- recipe
LEARNED = ["reward=learned", "discriminator.hidden_dim=32", "discriminator.num_layers=2",
           "discriminator.updates_per_batch=2", "discriminator.batch_size=64", "discriminator.pretrain_steps=5",
           "learned_reward.num_samples=4"]


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
@pytest.mark.parametrize("algo,reward", [("fm_ppo", "true"), ("fm_a2c", "true"), ("fpo", "true"), ("fpo", "learned")])
def test_recipe_smoke_pointmaze(algo, reward, tmp_path):
    from conftest import run_recipe

    run_dir = tmp_path / f"{algo}_{reward}"
    run_recipe("fm_policy_rl", [f"algo={algo}", *(LEARNED if reward == "learned" else ["reward=true"])], run_dir,
               timeout=120)
    for name in ("checkpoint.pt", "metrics.json", "learning_curve.png", "hydra/config.yaml"):
        assert (run_dir / name).exists(), name
    metrics = json.loads((run_dir / "metrics.json").read_text())
    summary, history = metrics["summary"], metrics["history"]
    assert summary["algorithm"] == algo and summary["reward"] == reward and summary["frames"] >= 256
    assert "eval/success_mean" in summary["final"] and summary["update_step_s_median"] > 0
    row = history[-1]
    for key in ("train/loss_objective", "train/loss_critic", "time/update_step_s", "time/prepare_rollout_s"):
        assert key in row and row[key] == row[key], key  # present and not NaN
    if algo != "fm_a2c":
        assert "train/ratio" in row and "train/clip_fraction" in row
    if reward == "learned":
        assert "disc/d_expert" in row and "train/learned_reward_mean" in row
        assert "discriminator" in torch.load(run_dir / "checkpoint.pt", weights_only=True)
