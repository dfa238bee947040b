"""Pick sub-optimal experts at spread-out return levels from a train_expert.py run's snapshots
(the robustness study's expert IDs 1–5: ID 1 the weakest, the last the strongest).

    python recipes/tools/export_suboptimal_experts.py --run runs/walker2d_sac --task walker2d --levels 5 \
        --export-dir torchrl_fmirl/experts/checkpoints

Every evaluation of ``recipes/tools/train_expert.py`` saves ``snapshots/<task>_sac_<frames>.pt/.json``
(the actor and its deterministic evaluation return). This script spaces ``--levels`` target
returns evenly between the weakest and the strongest snapshot and takes, for each target, the
snapshot closest to it (each snapshot at most once), then copies them as
``<task>_sac_id<k>.pt/.json`` (k = 1 … levels, ascending return); ``make_expert(task,
"sac_id<k>")`` loads them.
"""
from __future__ import annotations

import argparse
import json
import shlex
import shutil
import sys
from pathlib import Path

from torchrl_fmirl.experts.rl import list_snapshots


def pick_levels(rows: list[dict], levels: int) -> list[dict]:
    """``levels`` snapshots closest to evenly spaced returns between the weakest and the strongest."""
    if levels < 1 or levels > len(rows):
        raise SystemExit(f"--levels must be in [1, {len(rows)}] (the number of snapshots), got {levels}")
    lo = min(r["eval_return_mean"] for r in rows)
    hi = max(r["eval_return_mean"] for r in rows)
    targets = [hi] if levels == 1 else [lo + (hi - lo) * k / (levels - 1) for k in range(levels)]
    chosen, left = [], list(rows)
    for target in targets:
        best = min(left, key=lambda r: abs(r["eval_return_mean"] - target))
        chosen.append(best)
        left.remove(best)
    return sorted(chosen, key=lambda r: r["eval_return_mean"])


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, type=Path, help="train_expert.py output directory")
    p.add_argument("--task", required=True)
    p.add_argument("--levels", type=int, default=5)
    p.add_argument("--export-dir", required=True, type=Path)
    args = p.parse_args(argv)
    command = "python recipes/tools/export_suboptimal_experts.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    chosen = pick_levels(list_snapshots(args.run, args.task), args.levels)
    args.export_dir.mkdir(parents=True, exist_ok=True)
    for k, row in enumerate(chosen, start=1):
        name = f"{args.task}_sac_id{k}"
        shutil.copy2(row["pt"], args.export_dir / f"{name}.pt")
        info = {key: v for key, v in row.items() if key not in ("json", "pt")}
        info.update({"level_id": k, "selected_by": command})
        (args.export_dir / f"{name}.json").write_text(json.dumps(info, indent=2) + "\n")
        print(f"{name}: frames={row['frames']} return={row['eval_return_mean']:.1f} ± {row['eval_return_std']:.1f}")
    return chosen


def cli() -> None:
    """The ``fmirl-export-suboptimal-experts`` command (``python recipes/tools/export_suboptimal_experts.py``
    from a checkout)."""
    main()


if __name__ == "__main__":
    cli()
