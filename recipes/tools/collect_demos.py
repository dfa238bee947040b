"""Roll a scripted expert out into a demonstration set (tensordict memmap + metadata.json).

Example (the shipped PointMaze set)::

    python recipes/tools/collect_demos.py --task pointmaze --expert planner --num-episodes 100 \
        --seed 0 --output torchrl_fmirl/data/demos/pointmaze --overwrite
"""
from __future__ import annotations

import argparse
import shlex
import sys
import time

import torch
from tensordict import TensorDictBase

from torchrl_fmirl.data import collect_episodes, episode_final_success, load_metadata, save_demonstrations
from torchrl_fmirl.data.coverage import coverage_scenarios, maze_metadata
from torchrl_fmirl.envs import make_env, parse_knobs, task_spec
from torchrl_fmirl.experts import EXPERTS, make_expert
from torchrl_fmirl.experts.pointmaze import maze_of


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", required=True, choices=sorted(EXPERTS),
                   help="a shipped task with a shipped expert; for an env or expert of your own, "
                        "torchrl_fmirl.data.collect_episodes(env, policy, n) and save_demonstrations")
    p.add_argument("--expert", required=True, help="expert kind, e.g. 'planner'")
    p.add_argument("--num-episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--output", required=True, help="directory to write")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--knob", action="append", default=[], metavar="KEY=VALUE",
                   help="env knob for make_env, repeatable (e.g. noise_scale=2.0 for fetch_pick)")
    p.add_argument("--coverage", type=float, default=None,
                   help="pointmaze: draw the episodes' start/goal cells from this fraction of the scenarios")
    p.add_argument("--coverage-seed", type=int, default=0, help="seed of the scenario choice of --coverage")
    p.add_argument("--actions", choices=("mean", "sampled"), default="mean",
                   help="SAC experts: mean (the tanh of the Gaussian mean) or sampled (drawn from the actor's "
                        "TanhNormal, as a stochastic evaluation pass writes them); the other experts act as they are")
    p.add_argument("--successful-only", action="store_true",
                   help="keep only the episodes that end in success (renumbered; the metadata records how many "
                        "of --num-episodes were kept)")
    return p.parse_args(argv)


def successful_episodes(td: TensorDictBase) -> TensorDictBase:
    """The transitions of the episodes of ``td`` whose last step succeeds, ``"episode"``
    renumbered 0, 1, ... in their order."""
    _, inverse = torch.unique_consecutive(td["episode"], return_inverse=True)
    keep = episode_final_success(td)[inverse]
    if not keep.any():
        raise SystemExit("--successful-only: no episode ended in success")
    out = td[keep]
    out["episode"] = torch.unique_consecutive(out["episode"], return_inverse=True)[1].to(td["episode"].dtype)
    return out


def main(argv=None) -> dict:
    args = parse_args(argv)
    command = "python recipes/tools/collect_demos.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    user_knobs = parse_knobs(args.knob)
    knobs = dict(user_knobs)
    if args.coverage is not None:
        if args.task != "pointmaze":
            raise SystemExit("--coverage is defined for the pointmaze task (maze start/goal cells), "
                             f"not {args.task!r}.")
        if "cell_pairs" in knobs:
            raise SystemExit("--coverage chooses the cell pairs itself; drop --knob cell_pairs=...")
        probe = make_env(args.task, **user_knobs)
        maze_map = maze_of(probe).maze_map
        probe.close()
        # without replacement: num_episodes >= the number of scenarios visits each one
        knobs.update(cell_pairs=coverage_scenarios(maze_map, args.coverage, args.coverage_seed), cycle_pairs=True)
    torch.manual_seed(args.seed)  # the draws of a sampling expert
    env = make_env(args.task, seed=args.seed, **knobs)
    if args.actions == "sampled" and not args.expert.startswith("sac"):
        raise SystemExit(f"--actions sampled is for the SAC experts; the {args.expert!r} expert of {args.task!r} "
                         "has no action distribution to sample (its own noise is a --knob or an expert option)")
    expert = make_expert(args.task, args.expert, env,
                         **({"deterministic": False} if args.actions == "sampled" else {}))
    start = time.time()
    td = collect_episodes(env, expert, args.num_episodes, progress=True)
    kept = None
    if args.successful_only:
        if ("next", "success") not in td.keys(True):
            raise SystemExit(f"--successful-only: task {args.task!r} has no success flag")
        td, kept = successful_episodes(td), {"collected_episodes": args.num_episodes}
    spec = task_spec(args.task)
    path = save_demonstrations(
        td,
        args.output,
        {
            "task": args.task,
            "env_id": spec.env_id,
            "horizon": spec.horizon,
            "metric": spec.metric,
            "expert": args.expert,
            **({"actions": args.actions} if args.expert.startswith("sac") else {}),
            "seed": args.seed,
            **({"knobs": user_knobs} if user_knobs else {}),
            **(kept or {}),
            "command": command,
            "collect_seconds": round(time.time() - start, 1),
            **(maze_metadata(maze_of(env), td) if args.task == "pointmaze" else {}),
            **({} if args.coverage is None else {"coverage": args.coverage, "coverage_seed": args.coverage_seed,
                                                  "num_scenarios": len(knobs["cell_pairs"])}),
        },
        overwrite=args.overwrite,
    )
    meta = load_metadata(path)
    stats = {k: meta[k] for k in ("num_episodes", "num_transitions", "return_mean", "return_std",
                                  "success_mean", "success_std") if k in meta}
    print(f"wrote {path}: {stats}")
    return meta


def cli() -> None:
    """The ``fmirl-collect-demos`` command (``python recipes/tools/collect_demos.py`` from a checkout)."""
    main()


if __name__ == "__main__":
    cli()
