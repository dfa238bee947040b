"""Collection throughput of the recipe's collector backends, side by side in one run.

    python benchmarks/scale_out.py                       # Hopper-v5, 3 repetitions
    python benchmarks/scale_out.py --task pointmaze --frames 4096 --repeats 5

For each backend (``direct`` = one process; ``process`` and ``ray`` with 1 and 2 workers) it
builds the recipe's collector (``torchrl_fmirl.training.collectors.make_collector``) around the task env
with the FM-IRL student (``make_student``), collects ``--frames`` frames in batches of
``--frames-per-batch`` calling ``update_policy_weights_()`` after each batch as the recipe does,
and reports the median frames/s over ``--repeats`` (collector start-up excluded: the first batch
is a warm-up). The last line is one JSON object: backend → frames/s, and the 2-worker ÷ 1-worker
ratios.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from torchrl_fmirl import make_student
from torchrl_fmirl.envs import make_env
from torchrl_fmirl.training.collectors import make_collector
from torchrl_fmirl.training.task import (
    NORM_KEY,
    TaskEnvFactory,
)


def measure(factory, backend: str, workers: int, frames: int, frames_per_batch: int) -> float:
    env = factory()
    obs_dim, act_dim = env.observation_spec[NORM_KEY].shape[-1], env.action_spec.shape[-1]
    env.close()
    torch.set_num_threads(1)  # SerialEnv.close() resets torch's thread count
    actor, _ = make_student(obs_dim, act_dim, observation_key=NORM_KEY)
    collector = make_collector(factory, actor, frames_per_batch=frames_per_batch,
                               total_frames=frames + frames_per_batch, backend=backend, num_workers=workers)
    try:
        it = iter(collector)
        next(it)  # warm-up: worker start, first reset
        collector.update_policy_weights_()
        t0, n = time.perf_counter(), 0
        for batch in it:
            n += batch.numel()
            collector.update_policy_weights_()
        return n / (time.perf_counter() - t0)
    finally:
        collector.shutdown()
        torch.set_num_threads(1)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="hopper")
    p.add_argument("--frames", type=int, default=8192)
    p.add_argument("--frames-per-batch", type=int, default=1024)
    p.add_argument("--num-envs", type=int, default=4, help="envs per worker (SerialEnv)")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    env = make_env(args.task)
    obs_dim = env.observation_spec["observation"].shape[-1]
    env.close()
    factory = TaskEnvFactory(args.task, {}, args.num_envs, 0, torch.zeros(obs_dim), torch.ones(obs_dim))
    cells = [("direct", 1), ("process", 1), ("process", 2), ("ray", 1), ("ray", 2)]
    results: dict[str, list[float]] = {f"{b}x{w}": [] for b, w in cells}
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        for rep in range(args.repeats):  # interleaved, so machine noise hits every backend alike
            for backend, workers in cells:
                fps = measure(factory, backend, workers, args.frames, args.frames_per_batch)
                results[f"{backend}x{workers}"].append(fps)
                print(f"rep {rep} {backend:8s} workers={workers}: {fps:8.0f} frames/s", flush=True)
    finally:
        ray.shutdown()
    med = {k: statistics.median(v) for k, v in results.items()}
    out = {"task": args.task, "frames": args.frames, "frames_per_batch": args.frames_per_batch,
           "envs_per_worker": args.num_envs, "repeats": args.repeats,
           "frames_per_s": {k: round(v, 1) for k, v in med.items()},
           "process_2_vs_1": round(med["processx2"] / med["processx1"], 3),
           "ray_2_vs_1": round(med["rayx2"] / med["rayx1"], 3),
           "process_2_vs_direct": round(med["processx2"] / med["directx1"], 3)}
    print("| backend | workers | frames/s (median) |\n|---|---|---|")
    for backend, workers in cells:
        print(f"| {backend} | {workers} | {med[f'{backend}x{workers}']:.0f} |")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
