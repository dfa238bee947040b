"""Choose the shipped RL expert of a train_expert.py run: re-evaluate its best snapshots on more
episodes (a selection seed, not the reporting seed) and export the best as ``<task>_sac.pt/.json``.

    python recipes/tools/select_expert.py --run runs/walker2d_sac --task walker2d --top 5 --episodes 20 \
        --seed 2000 --export-dir torchrl_fmirl/experts/checkpoints

Why: ``train_expert.py`` keeps the actor with the best *5-episode* evaluation, the maximum of many
noisy estimates (biased upwards, and locomotion policies that fall now and then look best on a
lucky draw). This script takes the ``--top`` snapshots by that evaluation, runs ``--episodes``
deterministic episodes of each with ``--seed``, and keeps the best mean (on tasks with a success
flag: the highest success rate at the episodes' last step, then the mean return). Report the chosen
expert on another seed (``recipes/tools/eval_expert.py --seed 1000``).
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from torchrl_fmirl.data import collect_episodes, episode_final_success, episode_returns
from torchrl_fmirl.envs import make_env
from torchrl_fmirl.experts.rl import list_snapshots, load_sac_expert
from torchrl_fmirl.training.atomic_files import write_bytes_atomic


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, type=Path, help="train_expert.py output directory")
    p.add_argument("--task", required=True)
    p.add_argument("--top", type=int, default=5, help="how many snapshots (best by their own evaluation)")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=2000, help="selection seed (report on another one)")
    p.add_argument("--export-dir", type=Path, default=None, help="copy <task>_sac.pt/.json here")
    args = p.parse_args(argv)
    if args.top < 1 or args.episodes < 1:
        raise SystemExit("--top and --episodes must be >= 1")
    command = "python recipes/tools/select_expert.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    candidates = sorted(list_snapshots(args.run, args.task), key=own_score, reverse=True)[: args.top]
    scored = []
    for row in candidates:
        env = make_env(args.task, seed=args.seed)
        episodes = collect_episodes(env, load_sac_expert(args.task, row["pt"]), args.episodes)
        env.close()
        returns = episode_returns(episodes).double()
        success = (float(episode_final_success(episodes).double().mean())
                   if ("next", "success") in episodes.keys(True) else None)
        scored.append({"return_mean": float(returns.mean()), "return_std": float(returns.std(unbiased=False)),
                       **({"success_mean": success} if success is not None else {}), "row": row})
        print(f"{row['pt'].name}: own eval {row['eval_return_mean']:.1f} -> {args.episodes} episodes, seed "
              f"{args.seed}: {scored[-1]['return_mean']:.1f} +- {scored[-1]['return_std']:.1f}"
              + (f", success {success:.2f}" if success is not None else ""), flush=True)
    chosen = max(scored, key=lambda x: (x.get("success_mean", 0.0), x["return_mean"]))
    best = chosen["row"]
    info = {k: v for k, v in best.items() if k not in ("json", "pt")}
    info["selection"] = {"command": command, "episodes": args.episodes, "seed": args.seed,
                         **{k: v for k, v in chosen.items() if k != "row"}, "snapshot": best["pt"].name,
                         "candidates": {x["row"]["pt"].name: round(x["return_mean"], 1) for x in scored}}
    if "success_mean" in chosen:
        info["selection"]["candidate_success"] = {x["row"]["pt"].name: x["success_mean"] for x in scored}
    weights = best["pt"].read_bytes()
    text = (json.dumps(info, indent=2) + "\n").encode()
    out = args.run / f"{args.task}_sac"
    for folder in [args.run, *([args.export_dir] if args.export_dir is not None else [])]:
        write_bytes_atomic(folder / f"{args.task}_sac.pt", weights)
        write_bytes_atomic(folder / f"{args.task}_sac.json", text)
    print(f"selected {best['pt'].name} (frames {best['frames']}): {chosen['return_mean']:.1f} +- "
          f"{chosen['return_std']:.1f}" + (f", success {chosen['success_mean']:.2f}" if "success_mean" in chosen
                                           else "") + f" -> {out}.pt")
    return info


def own_score(row: dict) -> tuple[float, float]:
    """A snapshot's own evaluation, success rate first where the task has one."""
    return row.get("eval_success_mean", 0.0), row["eval_return_mean"]


def cli() -> None:
    """The ``fmirl-select-expert`` command (``python recipes/tools/select_expert.py`` from a checkout)."""
    main()


if __name__ == "__main__":
    cli()
