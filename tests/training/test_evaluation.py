"""evaluate_policy on an unbatched env (one episode after another) and on a batched one (B side
by side): the same episodes where the seeds line up, each ended at its own first done."""
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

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


class _BlinkingSuccess(EnvBase):
    """Succeeds at step ``blink`` only and ends at step ``end`` (one per sub-env, or one for all):
    success reached, then lost unless the episode ends at ``blink``."""

    def __init__(self, batch: tuple = (), blink: int = 2, end=4):
        super().__init__(batch_size=torch.Size(batch))
        self.blink, self.end = blink, torch.as_tensor(end).reshape(-1, 1) if batch else torch.tensor(end)
        shape = (*batch, 1)
        # success is an observation entry (as the info reader of make_env writes it), not a done key
        self.observation_spec = Composite(observation=Unbounded(shape),
                                          success=Categorical(2, shape, dtype=torch.bool), shape=batch)
        self.action_spec = Unbounded(shape)
        self.reward_spec = Unbounded(shape)
        self.full_done_spec = Composite(
            done=Categorical(2, shape, dtype=torch.bool), terminated=Categorical(2, shape, dtype=torch.bool),
            shape=batch)

    def _reset(self, td):
        shape = (*self.batch_size, 1)
        return TensorDict({"observation": torch.zeros(shape), "done": torch.zeros(shape, dtype=torch.bool),
                           "terminated": torch.zeros(shape, dtype=torch.bool),
                           "success": torch.zeros(shape, dtype=torch.bool)}, self.batch_size)

    def _step(self, td):
        t = td["observation"] + 1
        over = t >= self.end
        return TensorDict({"observation": t, "reward": torch.ones_like(t), "done": over, "terminated": over,
                           "success": t == self.blink}, self.batch_size)

    def _set_seed(self, seed):
        return seed


@pytest.mark.parametrize("batch", [(), (3,)])
def test_success_at_any_step_and_at_the_last_step_are_reported_apart(batch):
    """The authors count an episode that touched the goal; the expert tools count where it ended."""
    policy = TensorDictModule(lambda obs: torch.zeros_like(obs), ["observation"], ["action"])
    out = evaluate_policy(_BlinkingSuccess(batch), policy, 2, max_steps=10)
    assert (out["success_mean"], out["final_success_mean"], out["length_mean"]) == (1.0, 0.0, 4.0)
    held = evaluate_policy(_BlinkingSuccess(batch, blink=4), policy, 2, max_steps=10)
    assert (held["success_mean"], held["final_success_mean"]) == (1.0, 1.0)


def test_final_success_is_read_at_each_sub_envs_own_end():
    """Sub-envs ending at steps 2, 3, 4, successful at step 2 only: only the first ends successful
    (catches the last step of the round read in place of each episode's own last step)."""
    policy = TensorDictModule(lambda obs: torch.zeros_like(obs), ["observation"], ["action"])
    out = evaluate_policy(_BlinkingSuccess((3,), blink=2, end=[2, 3, 4]), policy, 3, max_steps=10)
    assert out["success_mean"] == 1.0 and out["final_success_mean"] == pytest.approx(1 / 3)
    assert out["length_mean"] == 3.0
