"""benchmarks/reward_signal.py: how a trained run's reward ranks the expert's action against
others at the same state."""
from pathlib import Path

import pytest
import torch

from conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[2]
reward_signal = load_benchmark("reward_signal")


class DistanceReward:
    """A reward that pays ``-‖a − expert(s)‖`` (``expert(s) = tanh(s[:, :2])``), or nothing for the action
    (``ignores_action``): the two ends the measure must tell apart."""

    def __init__(self, ignores_action: bool = False):
        self.ignores_action = ignores_action

    @staticmethod
    def expert(obs):
        return torch.tanh(obs[:, :2])

    def reward(self, obs, act):
        if self.ignores_action:
            return obs.sum(-1)
        return -(act - self.expert(obs)).norm(dim=-1)


def test_auc_orders_and_counts_ties_half():
    better = torch.tensor([1.0, 2.0])
    assert reward_signal.auc(better, torch.zeros(2, 3)) == 1.0
    assert reward_signal.auc(better, torch.full((2, 3), 5.0)) == 0.0
    assert reward_signal.auc(better, better[:, None].expand(2, 3)) == 0.5
    assert reward_signal.auc(better, torch.tensor([[0.0, 9.0], [0.0, 9.0]])) == 0.5


def _score(reward, student_offset: float):
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(200, 4, generator=g)
    a_star = DistanceReward.expert(obs)
    student = (a_star + student_offset).clamp(-1, 1)
    return reward_signal.score_states(reward, obs, a_star, student, -torch.ones(2), torch.ones(2), k=8,
                                      differ=0.5, generator=g)


def test_a_reward_that_knows_the_expert_ranks_its_action_first_at_every_state():
    # each state's expert action against uniform draws and the student's (far) action at the same state:
    # a reshape that paired the draws with other states' rewards would not give 1
    row = _score(DistanceReward(), student_offset=1.0)
    assert row["auc_random"] > 0.95
    assert row["states_apart"] > 0 and row["prefers_expert"] == 1.0


def test_a_reward_blind_to_the_action_scores_one_half():
    row = _score(DistanceReward(ignores_action=True), student_offset=1.0)
    assert row["auc_random"] == 0.5
    assert row["prefers_expert"] == 0.0  # a tie is not a preference


def test_a_student_that_acts_like_the_expert_has_no_states_apart():
    row = _score(DistanceReward(), student_offset=0.0)
    assert row["states_apart"] == 0 and "prefers_expert" not in row


@pytest.mark.slow  # subprocess smoke: a tiny recipe run, then the measure on its run directory
@pytest.mark.parametrize("method", ["fmirl", "drail"])
def test_measures_a_trained_run_on_its_own_config(tmp_path, method):
    from conftest import run_recipe

    run_dir = tmp_path / method
    run_recipe("fmirl_ppo", [f"method={method}", "collector.total_frames=512"], run_dir)
    rows = reward_signal.main([str(run_dir), "--expert", "planner", "--states", "64", "--episodes", "1",
                               "--random-actions", "4"])
    assert [r["source"] for r in rows] == ["demonstrations", "student"]
    for row in rows:
        assert row["task"] == "pointmaze" and row["states"] > 0
        assert 0.0 <= row["auc_random"] <= 1.0
    assert rows[1]["student_expert_gap_median"] >= 0.0
