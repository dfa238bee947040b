"""Evaluate a saved FM-IRL student on a task and print success/return.

    python recipes/tools/evaluate.py --policy runs/fmirl_ppo/pointmaze/<run>/student.pt2 --task pointmaze
    python recipes/tools/evaluate.py --policy <run>/student.pt2 --task fetch_pick --noise-scale 1.5 --episodes 100

The student file is the torch.export program written by the training recipes (raw observation →
deterministic action; it loads with plain `torch.export.load(path).module()`), or a `.safetensors` student
(`export_student(policy, "student.safetensors")`: an MLP's weights and architecture, rebuilt here without
torch.export or pickle). Either is checked before anything in it is read as code. The last printed line is JSON.
"""
from __future__ import annotations

import argparse
import json

from tensordict.nn import TensorDictModule

from torchrl_fmirl.envs import make_env
from torchrl_fmirl.training import evaluate_policy, load_student
from torchrl_fmirl.training.export import UnsafeStudentError


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="student.pt2 written by a training recipe, or a student.safetensors")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--noise-scale", type=float, default=None, help="generalisation knob (fetch_pick, hand_rotate)")
    p.add_argument("--max-steps", type=int, default=1000)
    args = p.parse_args()

    knobs = {} if args.noise_scale is None else {"noise_scale": args.noise_scale}
    try:  # checked before torch opens it: no pickle, no guard code, ATen operators only, no
        # shape text but size formulas; a .safetensors student: its metadata and tensors
        student = load_student(args.policy)
    except (UnsafeStudentError, FileNotFoundError) as err:
        raise SystemExit(f"evaluate.py --policy: {err}") from None
    env = make_env(args.task, seed=args.seed, **knobs)
    policy = TensorDictModule(student, in_keys=["observation"], out_keys=["action"])
    result = evaluate_policy(env, policy, args.episodes, max_steps=args.max_steps)
    result.update(task=args.task, episodes=args.episodes, seed=args.seed, noise_scale=args.noise_scale,
                  policy=args.policy)
    for key in ("success_mean", "return_mean"):
        if key in result:
            std = result[key.replace("mean", "std")]
            print(f"{key.replace('_mean', '')}: {result[key]:.4f} ± {std:.4f}")
    print(json.dumps(result))


def cli() -> None:
    """The ``fmirl-evaluate`` command (``python recipes/tools/evaluate.py`` from a checkout)."""
    main()


if __name__ == "__main__":
    cli()
