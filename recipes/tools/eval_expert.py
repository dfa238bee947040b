"""Measure an expert (scripted or RL-trained): success rate (at each episode's last step) and return.

Example::

    python recipes/tools/eval_expert.py --task pointmaze --expert planner --num-episodes 100 --seed 1000
    python recipes/tools/eval_expert.py --task fetch_pick --expert scripted --knob noise_scale=2.0
"""
from __future__ import annotations

import argparse

from torchrl_fmirl.data import collect_episodes, episode_final_success, episode_returns
from torchrl_fmirl.envs import make_env, parse_knobs
from torchrl_fmirl.experts import EXPERTS, make_expert


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", required=True, choices=sorted(EXPERTS))
    p.add_argument("--expert", required=True)
    p.add_argument("--num-episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--knob", action="append", default=[], metavar="KEY=VALUE",
                   help="env knob for make_env, repeatable (e.g. noise_scale=2.0 for fetch_pick)")
    args = p.parse_args(argv)
    knobs = parse_knobs(args.knob)
    env = make_env(args.task, seed=args.seed, **knobs)
    td = collect_episodes(env, make_expert(args.task, args.expert, env), args.num_episodes,
                          progress=True)
    ret = episode_returns(td).double()
    out = {"task": args.task, "expert": args.expert, "knobs": knobs, "episodes": args.num_episodes,
           "transitions": td.shape[0], "return_mean": ret.mean().item(), "return_std": ret.std(unbiased=False).item()}
    if ("next", "success") in td.keys(True):
        s = episode_final_success(td).double()
        out.update(success_mean=s.mean().item(), success_std=s.std(unbiased=False).item())
    print(out)
    return out


def cli() -> None:
    """The ``fmirl-eval-expert`` command (``python recipes/tools/eval_expert.py`` from a checkout)."""
    main()


if __name__ == "__main__":
    cli()
