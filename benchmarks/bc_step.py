"""Cost of one behaviour-cloning gradient step of ``recipes/bc.py`` (FP and DP) against its matmul floor.

    python benchmarks/bc_step.py                   # FP and DP, Hopper sizes, 5 repetitions
    python benchmarks/bc_step.py --kinds fp --repeats 3

One step = ``BCUpdate.loss`` + ``BCUpdate.apply`` (torchrl_fmirl/training/bc_update.py) at the
recipe's sizes: batch 256, the 4 × 256 residual field with 32 time frequencies, gradient-norm clip
1, on 1,000 random demonstrations, one torch thread. Paths, timed side by side:

* ``plain``: the loss module on TensorDict minibatches, torch's per-tensor Adam
  (``speed.fused_bc=false speed.fused_adam=false speed.compile_bc=false``);
* ``fast``: plain tensors and fused Adam, eager (``speed.compile_bc=false``);
* ``compiled``: the same with the loss and its backward ``torch.compile``'d (the recipe's default
  from 10,000 ``train.steps`` on; its compile time is reported).

The floor: the field's dense layers at the step's shapes, timed in the same repetition: each
``Linear``'s forward ``x Wᵀ``, its weight gradient ``gᵀ x`` and, where its input needs a gradient
(all but the input projection and the time embedding's first layer, whose inputs are data), its
input gradient ``g W``. Everything else a step does (layer norms, activations, the optimizer,
the clip) is overhead over it. Each repetition times ``--steps`` steps of each path after warm-up,
interleaved, medians over repetitions; the wall-clock ratio is the headline and this thread's CPU
time is reported beside it (steadier when other processes share the cores). The last printed line
is one JSON object: ``fp_step_ms`` (compiled), ``fp_floor_ms``, ``fp_step_vs_floor`` and the same
for ``dp`` and each path; ``fp_action_ms_fast`` / ``_plain`` and ``fp_action_speedup``: one
deterministic action for 10 states (the evaluation's batch, 100 steps) with and without
``speed.inference_kernels`` (and DP's).
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from sac_update import time_per_call  # benchmarks/ (the script's folder) is on the path
from tensordict import TensorDict

from torchrl_fmirl.baselines import make_bc_loss, make_bc_policy
from torchrl_fmirl.training.bc_update import BCUpdate

PATHS = {"plain": dict(fast=False, fused_adam=False, compile=False), "fast": dict(fast=True, fused_adam=True,
                                                                                   compile=False),
         "compiled": dict(fast=True, fused_adam=True, compile=True)}


def make_step(kind: str, obs_dim: int, act_dim: int, batch: int, hidden: int, layers: int, freqs: int, *, fast: bool,
              fused_adam: bool, compile: bool):
    torch.manual_seed(0)
    demos = TensorDict({"observation": torch.randn(1000, obs_dim), "action": torch.rand(1000, act_dim) * 2 - 1},
                       [1000])
    policy = make_bc_policy(kind, obs_dim, act_dim, hidden_dim=hidden, num_layers=layers, num_time_frequencies=freqs)
    policy.module.fit_normalization(demos["observation"])
    loss = make_bc_loss(policy)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3, fused=fused_adam or None)
    update = BCUpdate(loss, opt, demos, batch, 1.0, fast=fast, compile=compile)

    def step() -> None:
        value = update.loss()
        update.apply(value)
        float(value.detach())  # the recipe reads the loss every step

    return step


def floor_fn(obs_dim: int, act_dim: int, batch: int, hidden: int, layers: int, freqs: int):
    """The matmuls of the field's forward and backward (see the module docstring)."""
    # (in, out, input needs a gradient): input projection, time embedding (2 layers), blocks, head
    shapes = [(act_dim + obs_dim, hidden, False), (2 * freqs, hidden, False), (hidden, hidden, True),
              *[(hidden, hidden, True)] * layers, (hidden, act_dim, True)]
    mats = [(torch.randn(batch, i), torch.randn(o, i), torch.randn(batch, o), grad_in) for i, o, grad_in in shapes]

    def floor() -> None:
        for x, w, g, grad_in in mats:
            x @ w.t()
            g.t() @ x
            if grad_in:
                g @ w

    return floor


def make_act(kind: str, obs_dim: int, act_dim: int, hidden: int, layers: int, freqs: int, *, fast: bool,
             num_envs: int = 10):
    """One deterministic action for ``num_envs`` states (the recipe's evaluation batch; 100 ODE /
    reverse steps), with or without the inference kernels (``speed.inference_kernels``)."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    torch.manual_seed(0)
    policy = make_bc_policy(kind, obs_dim, act_dim, hidden_dim=hidden, num_layers=layers, num_time_frequencies=freqs)
    policy.module.fast_inference = fast
    td = TensorDict({"observation": torch.randn(num_envs, obs_dim)}, [num_envs])

    def act() -> None:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            policy(td.clone())

    return act


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", nargs="+", default=["fp", "dp"], choices=["fp", "dp"])
    p.add_argument("--obs-dim", type=int, default=11)
    p.add_argument("--act-dim", type=int, default=3)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--layers", type=int, default=4)
    p.add_argument("--freqs", type=int, default=32)
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    dims = (args.obs_dim, args.act_dim, args.batch, args.hidden, args.layers, args.freqs)
    result: dict = {"batch": args.batch, "obs_dim": args.obs_dim, "act_dim": args.act_dim, "hidden": args.hidden,
                    "layers": args.layers, "repeats": args.repeats, "steps": args.steps, "threads": 1}
    fns = {}
    for kind in args.kinds:
        for name, opts in PATHS.items():
            fns[f"{kind}_{name}"] = make_step(kind, *dims, **opts)
        start = time.perf_counter()
        fns[f"{kind}_compiled"]()  # the first call compiles
        result[f"{kind}_compile_s"] = round(time.perf_counter() - start, 1)
    fns["floor"] = floor_fn(*dims)
    for kind in args.kinds:
        for fast in (True, False):
            fns[f"{kind}_act_{'fast' if fast else 'plain'}"] = make_act(
                kind, args.obs_dim, args.act_dim, args.hidden, args.layers, args.freqs, fast=fast)
    times = {n: {"ms": [], "cpu_ms": []} for n in fns}
    for _ in range(args.repeats):
        for name, fn in fns.items():  # interleaved: each repetition runs every path once
            calls = max(3, args.steps // 10) if "_act_" in name else args.steps
            wall, cpu = time_per_call(fn, calls, warmup=2 if "_act_" in name else 10)
            times[name]["ms"].append(1e3 * wall)
            times[name]["cpu_ms"].append(1e3 * cpu)
    floor = times["floor"]
    result["floor_ms"] = round(statistics.median(floor["ms"]), 3)
    result["floor_cpu_ms"] = round(statistics.median(floor["cpu_ms"]), 3)
    for kind in args.kinds:
        for name in PATHS:
            t = times[f"{kind}_{name}"]
            tag = f"{kind}_step" if name == "compiled" else f"{kind}_step_{name}"
            result[f"{tag}_ms"] = round(statistics.median(t["ms"]), 3)
            # per-repetition ratios (path and floor timed under the same load), then the median
            result[f"{tag}_vs_floor"] = round(statistics.median(a / b for a, b in zip(t["ms"], floor["ms"])), 3)
            result[f"{tag}_vs_floor_cpu"] = round(statistics.median(
                a / b for a, b in zip(t["cpu_ms"], floor["cpu_ms"])), 3)
        result[f"{kind}_floor_ms"] = result["floor_ms"]
        for name in ("fast", "plain"):
            result[f"{kind}_action_ms_{name}"] = round(statistics.median(times[f"{kind}_act_{name}"]["ms"]), 3)
        result[f"{kind}_action_speedup"] = round(statistics.median(
            a / b for a, b in zip(times[f"{kind}_act_plain"]["ms"], times[f"{kind}_act_fast"]["ms"])), 3)
        print(f"{kind.upper()} step (batch {args.batch}, {args.layers} x {args.hidden}, 1 thread): plain "
              f"{result[f'{kind}_step_plain_ms']:.2f} ms ({result[f'{kind}_step_plain_vs_floor']:.2f}x floor), fast "
              f"{result[f'{kind}_step_fast_ms']:.2f} ms ({result[f'{kind}_step_fast_vs_floor']:.2f}x), compiled "
              f"{result[f'{kind}_step_ms']:.2f} ms ({result[f'{kind}_step_vs_floor']:.2f}x; CPU time "
              f"{result[f'{kind}_step_vs_floor_cpu']:.2f}x); floor {result['floor_ms']:.2f} ms; one action for 10 "
              f"states: {result[f'{kind}_action_ms_fast']:.1f} ms with the inference kernels, "
              f"{result[f'{kind}_action_ms_plain']:.1f} ms without ({result[f'{kind}_action_speedup']:.2f}x)",
              flush=True)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
