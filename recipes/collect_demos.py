"""Roll a scripted expert out into a demonstration set (tensordict memmap + metadata.json).

Example (the shipped PointMaze set)::

    python recipes/collect_demos.py --task pointmaze --expert planner --num-episodes 100 \
        --seed 0 --output torchrl_fmirl/data/demos/pointmaze --overwrite
"""
from __future__ import annotations

import argparse
import shlex
import sys
import time

from torchrl_fmirl.data import collect_episodes, load_metadata, save_demonstrations
from torchrl_fmirl.envs import make_env, task_spec
from torchrl_fmirl.experts import EXPERTS, make_expert


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", required=True, choices=sorted(EXPERTS))
    p.add_argument("--expert", required=True, help="expert kind, e.g. 'planner'")
    p.add_argument("--num-episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--output", required=True, help="directory to write")
    p.add_argument("--overwrite", action="store_true")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    command = "python recipes/collect_demos.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    env = make_env(args.task, seed=args.seed)
    expert = make_expert(args.task, args.expert, env)
    start = time.time()
    td = collect_episodes(env, expert, args.num_episodes, progress=True)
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
            "seed": args.seed,
            "command": command,
            "collect_seconds": round(time.time() - start, 1),
        },
        overwrite=args.overwrite,
    )
    meta = load_metadata(path)
    stats = {k: meta[k] for k in ("num_episodes", "num_transitions", "return_mean", "return_std",
                                  "success_mean", "success_std") if k in meta}
    print(f"wrote {path}: {stats}")
    return meta


if __name__ == "__main__":
    main()
