"""Training and inference cost of online-updated FM policies vs FM-IRL's Gaussian student, the
comparison of the paper's Figure 6b (Section 4.4), on CPU with one torch thread.

    python benchmarks/fm_policy_timing.py            # K = 10 and 100 Euler steps, 5 repetitions
    python benchmarks/fm_policy_timing.py --quick    # K = 10, 3 repetitions, under a minute

Measured, each the median over >= 3 repetitions (interleaved, so machine noise hits all alike)
of the mean over a repetition's calls:

- ``train_step``: ONE minibatch gradient step of the update: loss forward, backward, grad-norm
  clipping and an Adam step, on a minibatch of ``--minibatch`` transitions (the recipes'
  default 4096 / 32 = 128):
  * student: torchrl's ``ClipPPOLoss`` on ``make_student``'s Gaussian MLP (2×256 tanh) + critic;
  * FM-IRL student: ``FMRegularizedPPOLoss`` (β = 2, 1024 generated pairs per step drawn from a
    pre-generated pool, as the recipe's ``fm.pool_size``; the pool's ODE solve, once per
    iteration, is not in the step);
  * FM-PPO / FM-A2C / FPO: ``FMPPOLoss`` (Eq. 21, Hutchinson, 1 probe) / ``FMA2CLoss``
    (pathwise through the Euler steps) / ``FPOLoss`` (N = 8 draws) on the FM policy
    (``FlowMatchingRLPolicy``, the recipe's 128-wide field with 2 residual blocks, K steps),
    same critic.
- ``prepare``: ``loss.prepare_rollout`` on a minibatch-sized batch (the old-policy quantities:
  FM-PPO's log π_old by Eq. 21, FPO's old CFM losses; none for the others), i.e. the per-
  minibatch share of the once-per-batch cost.
- ``inference``: one action for ONE observation (batch 1) by the torchrl actor, sampling
  (``ExplorationType.RANDOM``, as during collection), under ``torch.no_grad``.

The last printed line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss

from torchrl_fmirl import FMRegularizedPPOLoss, make_student
from torchrl_fmirl.baselines import FlowMatchingRLPolicy, make_action_value_network, make_fm_policy_loss


def mean_call_time(fn, calls: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    t = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t) / calls


def gradient_step(loss_module, optimizer, batch):
    def step():
        out = loss_module(batch)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        optimizer.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(loss_module.parameters(), 0.5)
        optimizer.step()
    return step


def synthetic_batch(actor, n: int, obs_dim: int) -> TensorDict:
    """Observations ~ N(0, I) (normalized), actions from ``actor``, random GAE targets."""
    td = TensorDict({"observation": torch.randn(n, obs_dim)}, [n])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
    td["advantage"] = torch.randn(n, 1)
    td["value_target"] = torch.randn(n, 1)
    td["state_value"] = torch.randn(n, 1)
    return td


def build(method: str, obs_dim: int, act_dim: int, steps: int, minibatch: int):
    """``(actor, loss, batch)`` of one method."""
    if method in ("student", "fmirl_student"):
        actor, critic = make_student(obs_dim, act_dim)
        if method == "student":
            loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=1e-3, normalize_advantage=True)
        else:
            pool = TensorDict({"observation": torch.randn(16384, obs_dim),
                               "action": torch.rand(16384, act_dim) * 2 - 1}, [16384])

            def generator(num: int) -> TensorDict:
                return pool[torch.randint(pool.shape[0], (num,))]

            loss = FMRegularizedPPOLoss(actor, critic, fm_coeff=2.0, generator=generator, num_generated=1024,
                                        clip_epsilon=0.2, entropy_coeff=1e-3, normalize_advantage=True)
        return actor, loss, synthetic_batch(actor, minibatch, obs_dim)
    actor = FlowMatchingRLPolicy(obs_dim, act_dim, steps=steps)
    _, critic = make_student(obs_dim, act_dim)
    qvalue = make_action_value_network(obs_dim, act_dim) if method == "fm_a2c" else None
    loss = make_fm_policy_loss(method, actor, critic, qvalue)
    batch = synthetic_batch(actor, minibatch, obs_dim)
    loss.prepare_rollout(batch)
    return actor, loss, batch


def measure(method: str, obs_dim: int, act_dim: int, steps: int, minibatch: int, train_calls: int,
            inference_calls: int) -> dict:
    actor, loss, batch = build(method, obs_dim, act_dim, steps, minibatch)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-4)
    train = mean_call_time(gradient_step(loss, opt, batch), train_calls, warmup=2)
    prepare = 0.0
    if hasattr(loss, "prepare_rollout"):
        prepare = mean_call_time(lambda: loss.prepare_rollout(batch), train_calls, warmup=1)
    one = TensorDict({"observation": torch.randn(1, obs_dim)}, [1])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        inference = mean_call_time(lambda: actor(one.clone()), inference_calls, warmup=10)
    return {"train_step_s": train, "prepare_s": prepare, "inference_s": inference}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="K = 10 only, 3 repetitions, fewer calls (< 1 min)")
    p.add_argument("--repeats", type=int, default=None, help="repetitions (>= 3; default 3 quick, 5 full)")
    p.add_argument("--steps", type=int, nargs="+", default=None, help="Euler steps K (default 10 quick, 10 100 full)")
    p.add_argument("--obs-dim", type=int, default=6, help="pointmaze: 6")
    p.add_argument("--act-dim", type=int, default=2, help="pointmaze: 2")
    p.add_argument("--minibatch", type=int, default=128, help="transitions per gradient step (4096 / 32)")
    args = p.parse_args()
    reps = args.repeats or (3 if args.quick else 5)
    if reps < 3:
        raise SystemExit("--repeats must be >= 3 (medians of at least three repetitions)")
    steps_list = args.steps or ([10] if args.quick else [10, 100])
    if min(steps_list) < 1 or args.minibatch < 2 or min(args.obs_dim, args.act_dim) < 1:
        raise SystemExit("--steps, --obs-dim, --act-dim must be >= 1 and --minibatch >= 2")
    train_calls, inference_calls = (5, 100) if args.quick else (10, 200)
    torch.manual_seed(0)
    torch.set_num_threads(1)

    configs = [("student", None), ("fmirl_student", None)]
    configs += [(m, k) for k in steps_list for m in ("fm_ppo", "fm_a2c", "fpo")]
    runs: dict = {c: [] for c in configs}
    t0 = time.time()
    for _ in range(reps):
        for method, k in configs:
            runs[(method, k)].append(measure(method, args.obs_dim, args.act_dim, k or 1, args.minibatch,
                                             train_calls, inference_calls))
    rows = []
    for (method, k), rs in runs.items():
        rows.append({"method": method, "steps": k,
                     **{key: statistics.median(r[key] for r in rs) for key in rs[0]}})
    base = rows[0]
    for r in rows:
        r["train_step_vs_student"] = r["train_step_s"] / base["train_step_s"]
        r["inference_vs_student"] = r["inference_s"] / base["inference_s"]

    print(f"CPU, 1 torch thread, obs_dim={args.obs_dim}, act_dim={args.act_dim}, minibatch={args.minibatch}, "
          f"median of {reps} repetitions ({time.time() - t0:.0f} s)")
    print(f"{'method':<14}{'K':>5}{'train step ms':>15}{'× student':>11}{'prepare ms':>12}{'inference ms':>14}"
          f"{'× student':>11}")
    for r in rows:
        print(f"{r['method']:<14}{r['steps'] or '-':>5}{r['train_step_s'] * 1e3:>15.2f}"
              f"{r['train_step_vs_student']:>11.1f}"
              f"{r['prepare_s'] * 1e3:>12.2f}{r['inference_s'] * 1e3:>14.3f}{r['inference_vs_student']:>11.1f}")
    print(json.dumps({"quick": args.quick, "repeats": reps, "obs_dim": args.obs_dim, "act_dim": args.act_dim,
                      "minibatch": args.minibatch, "threads": torch.get_num_threads(), "rows": rows}))


if __name__ == "__main__":
    main()
