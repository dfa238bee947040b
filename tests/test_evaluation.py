"""evaluate_policy on an unbatched env (one episode after another) and on a batched one (B side
by side): the same episodes where the seeds line up, each ended at its own first done."""
import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_fmirl.envs import make_env
from torchrl_fmirl.training import evaluate_policy


def _policy(env):
    torch.manual_seed(0)
    obs, act = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    return TensorDictModule(torch.nn.Sequential(torch.nn.Linear(obs, act), torch.nn.Tanh()),
                            ["observation"], ["action"])


@pytest.mark.parametrize("task, steps", [("hopper", 200), ("pointmaze", 40)])
def test_batched_evaluation_runs_the_sequential_episodes(task, steps):
    policy = _policy(make_env(task))
    # one sub-env continues one RNG stream, as the unbatched env does: the same 3 episodes
    sequential = evaluate_policy(make_env(task, seed=5), policy, 3, max_steps=steps)
    assert evaluate_policy(make_env(task, num_envs=1, seed=5), policy, 3, max_steps=steps) == sequential
    # sub-env 0 of a batch seeded 5 runs the unbatched env's first episode; the others are not counted
    first = evaluate_policy(make_env(task, seed=5), policy, 1, max_steps=steps)
    assert evaluate_policy(make_env(task, num_envs=3, seed=5), policy, 1, max_steps=steps) == first


def test_batched_episodes_stop_at_their_own_done():
    """Hopper falls at different steps per sub-env: a sub-env's steps after its fall must not count."""
    env = make_env("hopper", num_envs=4, seed=0)
    policy = _policy(env)
    out = evaluate_policy(env, policy, 8, max_steps=1000)
    lengths = []
    for k in range(4):  # the same episodes, one sub-env's seed at a time
        single = make_env("hopper", seed=k)
        lengths += [evaluate_policy(single, policy, 1, max_steps=1000)["length_mean"]]
    assert out["length_mean"] < 1000 and min(lengths) < 1000
    first_round = evaluate_policy(make_env("hopper", num_envs=4, seed=0), policy, 4, max_steps=1000)
    assert first_round["length_mean"] == pytest.approx(sum(lengths) / 4)
