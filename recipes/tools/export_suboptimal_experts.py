"""Pick sub-optimal experts at separated return levels from a train_expert.py run's snapshots
(the robustness study's expert IDs 1–5: ID 1 the weakest, the last the strongest).

    python recipes/tools/export_suboptimal_experts.py --run runs/walker2d_sub --task walker2d \
        --targets 265 1966 2662 4654 5357 --episodes 50 --seed 2000 \
        --export-dir torchrl_fmirl/experts/checkpoints

Every evaluation of ``recipes/tools/train_expert.py`` saves ``snapshots/<task>_sac_<frames>.pt/.json``
(the actor and its deterministic evaluation return, usually on a few episodes). Those returns are
too noisy to rank policies that still fall now and then, so this script:

1. sets one target return per level: ``--targets``, or ``--levels`` evenly spaced between the
   weakest and the strongest snapshot;
2. nominates, for each target, the ``--candidates`` snapshots whose training evaluation is
   closest to it (plus any ``--extra-candidate`` actor, such as the shipped expert);
3. re-evaluates every nominee on ``--episodes`` deterministic episodes of ``--seed`` (a selection
   seed: report the IDs on another one with ``recipes/tools/eval_expert.py``);
4. assigns one nominee per level: ascending, each level's re-evaluated mean above the one below
   by ``--separation`` standard errors of the difference, and among such assignments the one
   closest to the targets (smallest total distance). When no assignment is separated enough the
   script stops with the nominees' returns.

The chosen actors are copied as ``<task>_sac_id<k>.pt/.json`` (k = 1 … levels); the JSON keeps
the snapshot's training record and adds ``level`` (target, re-evaluated return, episodes, seed,
command). ``make_expert(task, "sac_id<k>")`` loads them.
"""
from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path

from torchrl_fmirl.envs import make_env
from torchrl_fmirl.experts.rl import list_snapshots, load_sac_expert
from torchrl_fmirl.training import evaluate_policy
from torchrl_fmirl.training.atomic_files import write_bytes_atomic


def level_targets(rows: list[dict], levels: int) -> list[float]:
    """``levels`` returns evenly spaced between the weakest and the strongest snapshot."""
    if levels < 1:
        raise SystemExit(f"--levels must be >= 1, got {levels}")
    lo = min(r["eval_return_mean"] for r in rows)
    hi = max(r["eval_return_mean"] for r in rows)
    return [hi] if levels == 1 else [lo + (hi - lo) * k / (levels - 1) for k in range(levels)]


def nominate(rows: list[dict], targets: list[float], per_target: int) -> list[dict]:
    """The union over ``targets`` of the ``per_target`` snapshots whose own evaluation is closest
    to each target, in snapshot order."""
    if per_target < 1:
        raise SystemExit(f"--candidates must be >= 1, got {per_target}")
    picked: set[int] = set()
    for target in targets:
        ranked = sorted(range(len(rows)), key=lambda i: abs(rows[i]["eval_return_mean"] - target))
        picked.update(ranked[:per_target])
    return [rows[i] for i in sorted(picked)]


def separated(lower: dict, upper: dict, z: float) -> bool:
    """``upper``'s mean return exceeds ``lower``'s by ``z`` standard errors of the difference."""
    se = math.sqrt(lower["return_std"] ** 2 / lower["episodes"] + upper["return_std"] ** 2 / upper["episodes"])
    return upper["return_mean"] - lower["return_mean"] > z * se


def assign_levels(scored: list[dict], targets: list[float], z: float) -> list[dict]:
    """One re-evaluated nominee per target, ascending and each ``z``-separated from the one below,
    with the smallest total distance ``Σ |return − target|`` (exact, by dynamic programming over
    the nominees sorted by return). ``scored`` rows carry ``return_mean``, ``return_std`` and
    ``episodes``; a row may serve one level only."""
    rows = sorted(scored, key=lambda r: r["return_mean"])
    goals = sorted(targets)
    inf = float("inf")
    # cost[k][i]: the best total for levels 0..k with level k served by rows[i]; back[k][i]: level k-1's row
    cost = [[abs(r["return_mean"] - goals[0]) for r in rows]]
    back: list[list[int | None]] = [[None] * len(rows)]
    for k in range(1, len(goals)):
        cost.append([inf] * len(rows))
        back.append([None] * len(rows))
        for i, upper in enumerate(rows):
            for j in range(i):
                if cost[k - 1][j] < inf and separated(rows[j], upper, z):
                    total = cost[k - 1][j] + abs(upper["return_mean"] - goals[k])
                    if total < cost[k][i]:
                        cost[k][i], back[k][i] = total, j
    last = min(range(len(rows)), key=lambda i: cost[-1][i], default=None)
    if last is None or cost[-1][last] == inf:
        reach = max((k for k in range(len(goals)) if any(c < inf for c in cost[k])), default=-1) + 1
        seen = ", ".join(f"{r['name']}: {r['return_mean']:.0f} ± {r['return_std']:.0f}" for r in rows)
        raise SystemExit(f"{len(goals)} levels requested, but at most {reach} of the nominees are ascending and "
                         f"{z} standard errors apart; re-evaluated nominees: {seen}. Nominate more (--candidates), "
                         "evaluate more episodes, ask for fewer levels, or train further.")
    picked = [last]
    for k in range(len(goals) - 1, 0, -1):
        picked.append(back[k][picked[-1]])
    return [{**rows[i], "target": goal} for i, goal in zip(reversed(picked), goals, strict=True)]


def extra_candidate(path: Path) -> dict:
    """A ``.pt`` actor with its ``.json`` beside it (e.g. the shipped expert) as a nominee."""
    meta = path.with_suffix(".json")
    if not path.is_file() or not meta.is_file():
        raise SystemExit(f"--extra-candidate {path}: needs the .pt and its .json beside it")
    return {**json.loads(meta.read_text()), "json": meta, "pt": path}


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, type=Path, help="train_expert.py output directory")
    p.add_argument("--task", required=True)
    level = p.add_mutually_exclusive_group()
    level.add_argument("--levels", type=int, default=5, help="evenly spaced targets between the run's extremes")
    level.add_argument("--targets", type=float, nargs="+", help="target returns, one per level")
    p.add_argument("--candidates", type=int, default=3, help="snapshots nominated per target")
    p.add_argument("--extra-candidate", type=Path, action="append", default=[], metavar="PT",
                   help="another actor to nominate (repeatable), e.g. the shipped expert")
    p.add_argument("--episodes", type=int, default=50, help="re-evaluation episodes per nominee")
    p.add_argument("--seed", type=int, default=2000, help="selection seed (report on another one)")
    p.add_argument("--num-envs", type=int, default=10, help="episodes run side by side")
    p.add_argument("--separation", type=float, default=3.0,
                   help="standard errors by which each level must exceed the one below")
    p.add_argument("--export-dir", required=True, type=Path)
    args = p.parse_args(argv)
    if args.episodes < 1 or args.num_envs < 1:
        raise SystemExit("--episodes and --num-envs must be >= 1")
    command = "python recipes/tools/export_suboptimal_experts.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    rows = list_snapshots(args.run, args.task)
    targets = args.targets if args.targets is not None else level_targets(rows, args.levels)
    nominees = nominate(rows, targets, args.candidates) + [extra_candidate(pt) for pt in args.extra_candidate]
    env = make_env(args.task, seed=args.seed, num_envs=min(args.num_envs, args.episodes))
    scored = []
    for row in nominees:
        res = evaluate_policy(env, load_sac_expert(args.task, row["pt"]), args.episodes, max_steps=100_000)
        scored.append({**row, "name": row["pt"].name, "return_mean": res["return_mean"],
                       "return_std": res["return_std"], "episodes": args.episodes})
        print(f"{row['pt'].name}: own eval {row['eval_return_mean']:.1f} -> {args.episodes} episodes, seed "
              f"{args.seed}: {res['return_mean']:.1f} ± {res['return_std']:.1f}", flush=True)
    env.close()
    chosen = assign_levels(scored, targets, args.separation)
    # read every chosen actor before writing any: a nominee may be one of the files being replaced
    # (--extra-candidate of an earlier export in the same folder)
    staged = [(k, row, row["pt"].read_bytes()) for k, row in enumerate(chosen, start=1)]
    args.export_dir.mkdir(parents=True, exist_ok=True)
    for k, row, weights in staged:
        name = f"{args.task}_sac_id{k}"
        # the nominee's own record, without this script's fields (an earlier export's level and command)
        info = {key: v for key, v in row.items() if key not in (
            "json", "pt", "name", "return_mean", "return_std", "episodes", "target", "level", "selected_by")}
        info["level_id"] = k
        info["level"] = {"target": row["target"], "return_mean": row["return_mean"], "return_std": row["return_std"],
                         "episodes": args.episodes, "seed": args.seed, "source": row["name"],
                         "selected_by": command}
        write_bytes_atomic(args.export_dir / f"{name}.pt", weights)
        write_bytes_atomic(args.export_dir / f"{name}.json", (json.dumps(info, indent=2) + "\n").encode())
        print(f"{name}: {row['name']} (frames {row.get('frames')}) {row['return_mean']:.1f} ± "
              f"{row['return_std']:.1f} (target {row['target']:.0f})")
    return chosen


def cli() -> None:
    """The ``fmirl-export-suboptimal-experts`` command (``python recipes/tools/export_suboptimal_experts.py``
    from a checkout)."""
    main()


if __name__ == "__main__":
    cli()
