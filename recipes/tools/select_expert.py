"""Choose the shipped RL expert of a train_expert.py run: re-evaluate its best snapshots on more
episodes (a selection seed, not the reporting seed) and export the best as ``<task>_sac.pt/.json``.

    python recipes/tools/select_expert.py --run runs/walker2d_sac --task walker2d --top 5 --episodes 20 \
        --seed 2000 --export-dir torchrl_fmirl/experts/checkpoints

Why: ``train_expert.py`` keeps the actor with the best *5-episode* evaluation, the maximum of many
noisy estimates (biased upwards, and locomotion policies that fall now and then look best on a
lucky draw). This script takes the ``--top`` snapshots by that evaluation, runs ``--episodes``
deterministic episodes of each with ``--seed``, and keeps the best mean. Report the chosen
expert on another seed (``recipes/tools/eval_expert.py --seed 1000``).
"""
from __future__ import annotations

import argparse
import json
import shlex
import shutil
import sys
from pathlib import Path

from torchrl_fmirl.data import collect_episodes, episode_returns
from torchrl_fmirl.envs import make_env
from torchrl_fmirl.experts.rl import list_snapshots, load_sac_expert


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
    candidates = sorted(list_snapshots(args.run, args.task), key=lambda r: -r["eval_return_mean"])[: args.top]
    scored = []
    for row in candidates:
        env = make_env(args.task, seed=args.seed)
        returns = episode_returns(collect_episodes(env, load_sac_expert(args.task, row["pt"]), args.episodes)).double()
        env.close()
        scored.append((float(returns.mean()), float(returns.std(unbiased=False)), row))
        print(f"{row['pt'].name}: own eval {row['eval_return_mean']:.1f} -> {args.episodes} episodes, seed "
              f"{args.seed}: {scored[-1][0]:.1f} +- {scored[-1][1]:.1f}", flush=True)
    mean, std, best = max(scored, key=lambda x: x[0])
    info = {k: v for k, v in best.items() if k not in ("json", "pt")}
    info["selection"] = {"command": command, "episodes": args.episodes, "seed": args.seed, "return_mean": mean,
                         "return_std": std, "snapshot": best["pt"].name,
                         "candidates": {r["pt"].name: round(m, 1) for m, _, r in scored}}
    out = args.run / f"{args.task}_sac"
    shutil.copy2(best["pt"], out.with_suffix(".pt"))
    out.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
    if args.export_dir is not None:
        args.export_dir.mkdir(parents=True, exist_ok=True)
        for suffix in (".pt", ".json"):
            shutil.copy2(out.with_suffix(suffix), args.export_dir / f"{args.task}_sac{suffix}")
    print(f"selected {best['pt'].name} (frames {best['frames']}): {mean:.1f} +- {std:.1f} -> {out}.pt")
    return info


def cli() -> None:
    """The ``fmirl-select-expert`` command (``python recipes/tools/select_expert.py`` from a checkout)."""
    main()


if __name__ == "__main__":
    cli()
