"""Cost of one SAC gradient step of ``recipes/tools/train_expert.py`` (what bounds RL-expert training here).

    python benchmarks/sac_update.py                 # Walker2d sizes, 1 and 2 threads, 5 repetitions
    python benchmarks/sac_update.py --threads 1 --repeats 7
    python benchmarks/sac_update.py --threads 1 --compile   # + the torch.compile'd fast path

One step = the recipe's update (``make_expert_sac`` + ``sac_step``) on a batch of ``--batch`` random
transitions, 256×256 ReLU actor and critics, timed on both paths side by side:

* ``plain``: torchrl ``SACLoss`` (2 Q-nets, a loop instead of vmap, learned temperature) forward,
  autograd backward, ``torch.optim.Adam.step()``, ``SoftUpdate.step()`` (``sac_step(..., fast=False)``);
* ``fast``: the hand-fused :class:`torchrl_fmirl.experts.rl.FastSACUpdate` (same losses and update,
  explicit gradients, batched Q-nets, fused Adam; the recipe's default, ``--fast-update``);
* ``compiled`` (with ``--compile``): the same with ``compile=True`` (``--compile-update``).

Also timed: one ``batch × 256 × 256`` matmul (a dense layer's forward at the batch size; a step
needs the equivalent of 16 of them, the floor of its cost). Each repetition times ``--steps``
steps of each path after 20 warm-up steps, interleaved (plain, fast, matmul for each thread count,
then the next repetition) so that load from other processes hits both alike; medians over the
repetitions are reported, with the per-repetition ratio plain / fast, in wall-clock time and in this
thread's CPU time (steadier when other processes share the cores). The last printed line is one JSON
object: ``sac_update_ms`` (fast path, 1 thread, wall clock), ``sac_update_ms_plain``, ``speedup``
(median of the per-repetition ratios), their CPU-time counterparts ``sac_update_cpu_ms`` /
``sac_update_cpu_ms_plain`` (and ``sac_update_ms_compiled``, ``compile_s`` with ``--compile``) and
the per-thread-count details.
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


def make_step(obs_dim: int, act_dim: int, batch: int, fast: bool, compile: bool = False):
    torch.manual_seed(0)
    sac = make_expert_sac(make_sac_actor(obs_dim, act_dim, (256, 256)), make_sac_qvalue(obs_dim, act_dim, (256, 256)),
                          Bounded(-1.0, 1.0, shape=(act_dim,)), fast=fast, compile=compile)
    flags = torch.zeros(batch, 1, dtype=torch.bool)
    data = TensorDict({"observation": torch.randn(batch, obs_dim), "action": torch.rand(batch, act_dim) * 2 - 1,
                       "next": {"observation": torch.randn(batch, obs_dim), "reward": torch.randn(batch, 1),
                                "done": flags, "terminated": flags}}, [batch])

    def step() -> None:
        sac_step(*sac, data, fast=fast)

    return step


def time_per_call(fn, steps: int, warmup: int = 20) -> tuple[float, float]:
    """``(wall, cpu)`` seconds per call after ``warmup`` calls: wall clock and this thread's CPU time
    (``time.thread_time``, which leaves out the time the scheduler gives to other processes, so it is
    steadier on a busy machine)."""
    for _ in range(warmup):
        fn()
    start, cpu = time.perf_counter(), time.thread_time()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - start) / steps, (time.thread_time() - cpu) / steps


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--obs-dim", type=int, default=17)
    p.add_argument("--act-dim", type=int, default=6)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--compile", action="store_true",
                   help="also time the fast path with compile=True (torch.compile; its compile time is reported)")
    args = p.parse_args(argv)
    steps = {"plain": make_step(args.obs_dim, args.act_dim, args.batch, fast=False),
             "fast": make_step(args.obs_dim, args.act_dim, args.batch, fast=True)}
    result = {"batch": args.batch, "obs_dim": args.obs_dim, "act_dim": args.act_dim, "repeats": args.repeats,
              "steps": args.steps}
    if args.compile:
        steps["compiled"] = make_step(args.obs_dim, args.act_dim, args.batch, fast=True, compile=True)
        torch.set_num_threads(args.threads[0])
        start = time.perf_counter()
        steps["compiled"]()  # the first call compiles
        result["compile_s"] = round(time.perf_counter() - start, 1)
        print(f"compile: {result['compile_s']} s")
    x, w = torch.randn(args.batch, 256), torch.randn(256, 256)
    times = {t: {"dense256_us": [], **{f"{n}_{kind}": [] for n in steps for kind in ("ms", "cpu_ms")}}
             for t in args.threads}
    for _ in range(args.repeats):
        for t in args.threads:
            torch.set_num_threads(t)
            for name, step in steps.items():
                wall, cpu = time_per_call(step, args.steps)
                times[t][f"{name}_ms"].append(1e3 * wall)
                times[t][f"{name}_cpu_ms"].append(1e3 * cpu)
            times[t]["dense256_us"].append(1e6 * time_per_call(lambda: x @ w, 10 * args.steps)[0])
    for t in args.threads:
        tt = times[t]
        med = {k: statistics.median(v) for k, v in tt.items()}
        row = {k: round(v, 2) for k, v in med.items()}
        for name in steps:
            if name != "plain":  # per-repetition ratios (both paths timed under the same load), then the median
                for kind, tag in (("ms", "speedup"), ("cpu_ms", "cpu_speedup")):
                    ratios = [a / b for a, b in zip(tt[f"plain_{kind}"], tt[f"{name}_{kind}"])]
                    row[f"{tag}_{name}" if name != "fast" else tag] = round(statistics.median(ratios), 2)
            row[f"{name}_ms_all"] = [round(v, 2) for v in tt[f"{name}_ms"]]
        row["dense256_us"] = round(med["dense256_us"], 1)
        row["max_frames_per_s_at_utd1"] = round(1e3 / med["fast_ms"], 1)
        result[f"threads{t}"] = row
        extra = "".join(f" | compiled {med['compiled_ms']:.2f} ms (x{row['speedup_compiled']:.2f})"
                        for _ in ["compiled"] if "compiled" in steps)
        print(f"threads={t}: SAC step plain {med['plain_ms']:.2f} ms | fast {med['fast_ms']:.2f} ms "
              f"(x{row['speedup']:.2f}; <= {1e3 / med['fast_ms']:.0f} frames/s at 1 update/frame){extra} | CPU time "
              f"plain {med['plain_cpu_ms']:.2f} ms, fast {med['fast_cpu_ms']:.2f} ms (x{row['cpu_speedup']:.2f}) | "
              f"one {args.batch}x256x256 matmul {med['dense256_us']:.0f} us")
    t0 = 1 if 1 in args.threads else args.threads[0]
    row = result[f"threads{t0}"]
    result.update(sac_update_ms=row["fast_ms"], sac_update_ms_plain=row["plain_ms"], speedup=row["speedup"],
                  sac_update_cpu_ms=row["fast_cpu_ms"], sac_update_cpu_ms_plain=row["plain_cpu_ms"],
                  sac_update_threads=t0)
    if "compiled" in steps:
        result.update(sac_update_ms_compiled=row["compiled_ms"], sac_update_cpu_ms_compiled=row["compiled_cpu_ms"])
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
