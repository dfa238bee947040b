"""Does a trained run's reward prefer the expert's action to others at the same state?

An adversarial reward teaches a policy only through how it ranks actions at a state (what it
pays for the state alone is a baseline PPO's advantage removes). For each run directory this
loads the last checkpoint's discriminator and the reward transform's running logit statistics
under the run's own config, and scores actions with the reward the student was paid (the
transform in eval mode: frozen statistics, the run's ``reward.*`` settings):

- ``auc_random``: the probability that the expert's action a* earns more than an action drawn
  uniformly from the action box at the same state (ties count one half): 0.5 means the reward
  says nothing about the action there, 1 that it always prefers the expert's;
- ``prefers_expert``: at the states where the student's own action π(s) is more than
  ``--differ`` (Euclidean) from a*, the fraction where r(s, a*) > r(s, π(s)): whether the reward
  tells the student to move towards the expert where it acts differently.

States:

- ``demonstrations``: the run's demonstration transitions, a* their recorded action;
- ``student`` (with ``--expert KIND``): the states the trained student visits (its exported
  ``student.pt2``, deterministic, in the task's env), a* the expert's action in each: where the
  student is, not where the expert was.

    python benchmarks/reward_signal.py runs/grid_maze_1m/pointmaze/fmirl/frames1000000/seed0 \\
        runs/grid_maze_1m/pointmaze/drail/frames1000000/seed0 --expert planner
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
import yaml
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_fmirl.envs import make_env
from torchrl_fmirl.experts import make_expert
from torchrl_fmirl.training.checkpoint import load_checkpoint
from torchrl_fmirl.training.components import components_from_config
from torchrl_fmirl.training.config_schema import register_config_resolvers
from torchrl_fmirl.training.export import load_student
from torchrl_fmirl.training.task import (
    load_task_demonstrations,
    task_knobs,
)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="run directories (hydra/config.yaml, checkpoint.pt)")
    p.add_argument("--states", type=int, default=1000, help="states per source (drawn without replacement)")
    p.add_argument("--random-actions", type=int, default=16, help="uniform actions scored per state")
    p.add_argument("--expert", default=None, metavar="KIND",
                   help="an expert that acts on any state (pointmaze: planner; fetch_pick: scripted; hopper, "
                        "walker2d: sac): adds the student's own states")
    p.add_argument("--episodes", type=int, default=10, help="student episodes whose states are scored")
    p.add_argument("--differ", type=float, default=0.5, help="‖π(s) − a*‖ above which prefers_expert counts a state")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="also write the rows here")
    return p.parse_args(argv)


def run_config(run_dir: Path) -> DictConfig:
    """The composed config the run trained with (``hydra/config.yaml``, its ``hydra`` section
    dropped: it interpolates Hydra's runtime, which is not running here)."""
    path = run_dir / "hydra" / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir}: no hydra/config.yaml; pass a recipe's run directory")
    raw = yaml.safe_load(path.read_text()) or {}
    raw.pop("hydra", None)
    register_config_resolvers()
    return OmegaConf.create(raw)


def trained_reward(run_dir: Path, cfg: DictConfig, demos):
    """The run's reward transform on its last checkpoint's discriminator, in eval mode."""
    obs_dim, act_dim = demos["observation"].shape[-1], demos["action"].shape[-1]
    parts = components_from_config(cfg, obs_dim, act_dim)
    state = load_checkpoint(run_dir / "checkpoint.pt")
    parts.discriminator.load_state_dict(state["discriminator"])
    parts.reward_transform.logit_stats.load_state_dict(state["reward_stats"])
    if parts.reward_transform.transition_keys:  # AIRL's f(s, a, s') - log pi(a|s): not a function of (s, a)
        raise ValueError(f"{run_dir}: the {cfg.discriminator.kind} reward needs "
                         f"{sorted(parts.reward_transform.transition_keys)} besides (s, a); this measure scores "
                         "state-action rewards only")
    return parts.reward_transform.eval()


def auc(better: torch.Tensor, worse: torch.Tensor) -> float:
    """P(better > worse) for ``better [N]`` against each row of ``worse [N, K]``, ties one half."""
    diff = better[:, None] - worse
    return float(((diff > 0).float() + 0.5 * (diff == 0).float()).mean())


def score_states(reward, obs: torch.Tensor, expert_act: torch.Tensor, student_act: torch.Tensor | None,
                 low: torch.Tensor, high: torch.Tensor, k: int, differ: float, generator: torch.Generator) -> dict:
    """:data:`auc_random` and ``prefers_expert`` (see the module docstring) at states ``obs [N, ds]``
    with expert actions ``expert_act [N, da]`` and, if given, the student's ``student_act [N, da]``."""
    n = obs.shape[0]
    rand = low + (high - low) * torch.rand(n, k, low.numel(), generator=generator)
    r_expert = reward.reward(obs, expert_act)
    r_rand = reward.reward(obs[:, None].expand(n, k, obs.shape[-1]).reshape(n * k, -1),
                           rand.reshape(n * k, -1)).reshape(n, k)
    row = {"states": n, "auc_random": auc(r_expert, r_rand)}
    if student_act is not None:
        gap = (student_act - expert_act).norm(dim=-1)
        apart = gap > differ
        row["student_expert_gap_median"] = float(gap.median())
        row["states_apart"] = int(apart.sum())
        if apart.any():
            r_student = reward.reward(obs[apart], student_act[apart])
            row["prefers_expert"] = float((r_expert[apart] > r_student).float().mean())
    return row


def student_states(run_dir: Path, cfg: DictConfig, episodes: int, seed: int) -> torch.Tensor:
    """Observations ``[T, ds]`` of ``episodes`` episodes of the run's exported student
    (deterministic) in the task's env."""
    student = TensorDictModule(load_student(run_dir / "student.pt2"), in_keys=["observation"], out_keys=["action"])
    env = make_env(cfg.task.name, **task_knobs(cfg))
    env.set_seed(seed)
    try:
        steps = int(cfg.task.max_episode_steps) if "max_episode_steps" in cfg.task else 1000
        with torch.no_grad():
            obs = [env.rollout(steps, policy=student, break_when_any_done=True)["observation"]
                   for _ in range(episodes)]
    finally:
        env.close()
    return torch.cat([o.reshape(-1, o.shape[-1]) for o in obs]).float()


def expert_actions(expert, obs: torch.Tensor) -> torch.Tensor:
    """The expert's deterministic action in each state of ``obs [N, ds]`` (every expert of
    :func:`make_expert` is a TensorDict policy reading ``"observation"``)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return expert(TensorDict({"observation": obs}, batch_size=obs.shape[:1]))["action"].float()


def measure_run(run_dir: Path, args: argparse.Namespace) -> list[dict]:
    cfg = run_config(run_dir)
    demos = load_task_demonstrations(cfg)
    reward = trained_reward(run_dir, cfg, demos)
    disc = reward.discriminator
    low, high = disc.action_low.float(), disc.action_high.float()
    if not torch.isfinite(low).all() or not torch.isfinite(high).all():
        low, high = demos["action"].min(0).values, demos["action"].max(0).values
    g = torch.Generator().manual_seed(args.seed)
    torch.manual_seed(args.seed)
    base = {"run": str(run_dir), "task": cfg.task.name, "method": cfg.get("algorithm", cfg.discriminator.kind),
            "seed": int(cfg.seed)}
    pick = torch.randperm(demos.shape[0], generator=g)[:args.states]
    rows = [{**base, "source": "demonstrations",
             **score_states(reward, demos["observation"][pick].float(), demos["action"][pick].float(), None,
                            low, high, args.random_actions, args.differ, g)}]
    if args.expert:
        obs = student_states(run_dir, cfg, args.episodes, args.seed)
        obs = obs[torch.randperm(obs.shape[0], generator=g)[:args.states]]
        env = make_env(cfg.task.name, **task_knobs(cfg))
        try:
            expert = make_expert(cfg.task.name, args.expert, env)
            a_star = expert_actions(expert, obs)
        finally:
            env.close()
        with torch.no_grad():
            a_student = load_student(run_dir / "student.pt2")(obs).float()
        rows.append({**base, "source": "student", **score_states(reward, obs, a_star, a_student, low, high,
                                                                 args.random_actions, args.differ, g)})
    return rows


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for run_dir in args.runs:
        for row in measure_run(run_dir, args):
            extra = (f" | student vs expert action: median gap {row['student_expert_gap_median']:.3f}, "
                     f"{row['states_apart']} states apart, reward prefers the expert's there: "
                     f"{row.get('prefers_expert', float('nan')):.2f}") if "states_apart" in row else ""
            print(f"{row['task']} {row['method']} seed {row['seed']} | {row['source']} states ({row['states']}): "
                  f"P(r(s, a*) > r(s, uniform a)) = {row['auc_random']:.3f}{extra}", flush=True)
            rows.append(row)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
