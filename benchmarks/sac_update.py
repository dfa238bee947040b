"""Cost of one SAC gradient step of ``recipes/train_expert.py`` (what bounds RL-expert training here).

    python benchmarks/sac_update.py                 # Walker2d sizes, 1 and 2 threads, 3 repetitions
    python benchmarks/sac_update.py --threads 1 --repeats 5

One step = the recipe's update (``make_expert_sac`` + ``sac_step``): torchrl ``SACLoss`` (2 Q-nets,
a loop instead of vmap, learned temperature) on a batch of ``--batch`` random transitions, backward,
Adam, the ``SoftUpdate`` of the target Q-nets; 256×256 ReLU actor and critics. Also timed: one
``batch × 256 × 256`` matmul (a dense layer's forward at the batch size, the floor of the cost).
Each repetition times ``--steps`` steps after 20 warm-up steps; the median over repetitions is
reported, interleaved over thread counts. The last printed line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_fmirl.experts.rl import make_expert_sac, make_sac_actor, make_sac_qvalue, sac_step


def make_step(obs_dim: int, act_dim: int, batch: int):
    loss, target, optim = make_expert_sac(make_sac_actor(obs_dim, act_dim, (256, 256)),
                                          make_sac_qvalue(obs_dim, act_dim, (256, 256)),
                                          Bounded(-1.0, 1.0, shape=(act_dim,)))
    flags = torch.zeros(batch, 1, dtype=torch.bool)
    data = TensorDict({"observation": torch.randn(batch, obs_dim), "action": torch.rand(batch, act_dim) * 2 - 1,
                       "next": {"observation": torch.randn(batch, obs_dim), "reward": torch.randn(batch, 1),
                                "done": flags, "terminated": flags}}, [batch])

    def step() -> None:
        sac_step(loss, target, optim, data)

    return step


def time_per_call(fn, steps: int) -> float:
    for _ in range(20):
        fn()
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - start) / steps


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--obs-dim", type=int, default=17)
    p.add_argument("--act-dim", type=int, default=6)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = p.parse_args(argv)
    torch.manual_seed(0)
    step = make_step(args.obs_dim, args.act_dim, args.batch)
    x, w = torch.randn(args.batch, 256), torch.randn(256, 256)
    times = {t: {"sac_step_ms": [], "dense256_us": []} for t in args.threads}
    for _ in range(args.repeats):
        for t in args.threads:
            torch.set_num_threads(t)
            times[t]["sac_step_ms"].append(1e3 * time_per_call(step, args.steps))
            times[t]["dense256_us"].append(1e6 * time_per_call(lambda: x @ w, 10 * args.steps))
    result = {"batch": args.batch, "obs_dim": args.obs_dim, "act_dim": args.act_dim, "repeats": args.repeats}
    for t in args.threads:
        step_ms = statistics.median(times[t]["sac_step_ms"])
        result[f"threads{t}"] = {"sac_step_ms": round(step_ms, 2),
                                 "dense256_us": round(statistics.median(times[t]["dense256_us"]), 1),
                                 "max_frames_per_s_at_utd1": round(1e3 / step_ms, 1)}
        print(f"threads={t}: SAC step {step_ms:.2f} ms (<= {1e3 / step_ms:.0f} frames/s at 1 update/frame), "
              f"one {args.batch}x256x256 matmul {result[f'threads{t}']['dense256_us']:.0f} us")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
