"""Experts that produce this project's demonstrations (scripted, or RL-trained and shipped).

:func:`make_expert` maps ``(task, kind)`` to a policy for ``make_env(task)``;
:data:`EXPERTS` lists the kinds per task.
"""
from torchrl_fmirl.experts.fetch import FetchPickExpert
from torchrl_fmirl.experts.pointmaze import PointMazeExpert, maze_map_of, shortest_next_cells
from torchrl_fmirl.experts.rl import CHECKPOINT_DIR, SACExpert, load_sac_expert

__all__ = ["EXPERTS", "FetchPickExpert", "PointMazeExpert", "SACExpert", "load_sac_expert", "make_expert",
           "maze_map_of", "shortest_next_cells"]

EXPERTS: dict[str, dict] = {
    "pointmaze": {"planner": lambda env, **kw: PointMazeExpert.from_env(env, **kw)},
    "fetch_pick": {"scripted": lambda env, **kw: FetchPickExpert(**kw)},
    # SAC on the true reward (recipes/tools/train_expert.py), deterministic actions (deterministic=False:
    # sampled);
    # weights in torchrl_fmirl/experts/checkpoints/hopper_sac.pt
    "hopper": {"sac": lambda env, **kw: load_sac_expert("hopper", **kw)},
    # the best actor, and five sub-optimal ones at spread-out returns (the robustness study's IDs
    # 1-5, recipes/tools/export_suboptimal_experts.py)
    "walker2d": {
        "sac": lambda env, **kw: load_sac_expert("walker2d", **kw),
        **{f"sac_id{k}": (lambda env, k=k, **kw: load_sac_expert("walker2d", CHECKPOINT_DIR / f"walker2d_sac_id{k}.pt",
                                                                 **kw))
           for k in range(1, 6)},
    },
    # SAC on the authors' envs (docs/experts.md): antgoal_sac.pt and hand_rotate_sac.pt ship
    "antgoal": {"sac": lambda env, **kw: load_sac_expert("antgoal", **kw)},
    "hand_rotate": {"sac": lambda env, **kw: load_sac_expert("hand_rotate", **kw)},
}


def make_expert(task: str, kind: str, env, **kwargs):
    """The ``kind`` expert of ``task`` for ``env`` (a ``TensorDictModule``-like policy)."""
    if task not in EXPERTS:
        raise ValueError(f"No expert for task {task!r}; experts exist for {sorted(EXPERTS)}.")
    if kind not in EXPERTS[task]:
        raise ValueError(f"No {kind!r} expert for {task!r}; kinds: {sorted(EXPERTS[task])}.")
    return EXPERTS[task][kind](env, **kwargs)
