"""Speed benchmarks of torchrl_fmirl, each a ratio measured side by side in one run
(median of --repeats repetitions). The last printed line is one JSON object.

    python benchmarks/speed.py            # full (several minutes)
    python benchmarks/speed.py --quick    # under ~2 minutes, noisier

1. overhead_ratio: FM-IRL recipe frames/s ÷ plain torchrl PPO frames/s on Hopper-v5, same
   Collector, envs and PPO settings (the recipe run has no evaluation inside the window).
2. collection_efficiency: the recipe's collector frames/s (8 envs, the real student policy) ÷
   raw gymnasium Hopper-v5 steps/s (one env, random actions, no torch).
3. reward_speedup_at_equal_std: S = 100 on a 4096 batch of 14-dim transitions, a trained field
   with agent ≈ expert (the regime of adversarial training once the student imitates):
   throughput and logit std of the common-random-numbers estimator vs the naive independent
   estimator; the speed-up is reported at the naive estimator's std (the naive S needed to
   match the CRN std, by std ∝ 1/√S).
4. student_vs_fp_latency_ratio: batch-1 CPU latency of the deployed student (2×256 MLP) ÷ the
   FP baseline actor (torchrl_fmirl.baselines.FlowMatchingBCPolicy, 100 Euler steps).
5. minutes_per_million_frames: 1e6 ÷ the recipe's frames/s on Hopper-v5, in minutes.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def raw_gym_steps_per_s(steps: int) -> float:
    env = gym.make("Hopper-v5")
    env.reset(seed=0)
    space = env.action_space
    actions = np.random.default_rng(0).uniform(space.low, space.high, size=(steps, space.shape[0])).astype(np.float32)
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


def plain_ppo_fps(frames: int, frames_per_batch: int, num_envs: int, epochs: int, minibatches: int) -> dict:
    """Plain torchrl PPO (true reward) with the recipe's collector, envs and PPO settings."""
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.data.replay_buffers import SamplerWithoutReplacement
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    from torchrl_fmirl import make_student
    from torchrl_fmirl.envs import make_env

    env = make_env("hopper", num_envs=num_envs, seed=0)
    actor, critic = make_student(11, 3)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=1e-3, critic_coeff=0.5,
                       normalize_advantage=True, loss_critic_type="l2")
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-4)
    rb = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(),
                      batch_size=frames_per_batch // minibatches)
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=frames,
                          auto_register_policy_transforms=False)
    t0, collect_s, n = time.perf_counter(), 0.0, 0
    t_c = time.perf_counter()
    for batch in collector:
        collect_s += time.perf_counter() - t_c
        n += batch.numel()
        with torch.no_grad():
            gae(batch)
        rb.empty()
        rb.extend(batch.reshape(-1))
        for _ in range(epochs):
            for mb in rb:
                out = loss(mb)
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                opt.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                opt.step()
        t_c = time.perf_counter()
    collector.shutdown()
    return {"fps": n / (time.perf_counter() - t0), "collect_fps": n / collect_s}


def hopper_demos(tmp: Path) -> str:
    """The shipped hopper set if there is one, else a small random-policy set (speed only)."""
    from torchrl_fmirl.data import available_demonstrations, save_demonstrations
    from torchrl_fmirl.data.collect import collect_episodes
    from torchrl_fmirl.envs import make_env

    if "hopper" in available_demonstrations():
        return "hopper"
    path = tmp / "hopper_random"
    save_demonstrations(collect_episodes(make_env("hopper", seed=0), None, 20, max_steps=200), path,
                        {"task": "hopper", "expert": "random", "command": "benchmarks/speed.py"})
    return str(path)


def recipe_fps(frames: int, frames_per_batch: int, num_envs: int, epochs: int, minibatches: int, demos: str,
               tmp: Path, tag: str) -> dict:
    run_dir = tmp / f"recipe_{tag}"
    cmd = [sys.executable, str(ROOT / "recipes" / "fmirl_ppo.py"), "task=hopper", f"demos.name={demos}",
           f"collector.total_frames={frames}", f"collector.frames_per_batch={frames_per_batch}",
           f"env.num_envs={num_envs}", f"ppo.epochs={epochs}", f"ppo.num_minibatches={minibatches}",
           f"eval.interval_frames={10 * frames}", "eval.episodes=1", "eval.final_episodes=1",
           "task.max_episode_steps=50", "discriminator.pretrain_steps=0", "logger.backend=",
           "checkpoint.interval_batches=1000", f"hydra.run.dir={run_dir}"]
    subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT, env={**__import__("os").environ, "WANDB_MODE": "offline"})
    history = json.loads((run_dir / "metrics.json").read_text())["history"]
    rows = [r for r in history if "time/iteration_s" in r]
    train_s = sum(r["time/iteration_s"] for r in rows)
    total_s = rows[-1]["time/elapsed_s"] - (history[0].get("time/elapsed_s", 0.0))
    n = rows[-1]["frames"]
    # elapsed_s includes the untrained-student evaluation at frame 0 (one short episode) and the
    # final eval is outside the loop; collection time = elapsed − training time
    return {"fps": n / total_s, "collect_fps": n / max(1e-9, total_s - train_s)}


def trained_close_regime_discriminator(steps: int):
    from torchrl_fmirl import FlowMatchingDiscriminator

    torch.manual_seed(0)
    disc = FlowMatchingDiscriminator(11, 3, hidden_dim=128, num_layers=4, normalize_observations=False,
                                     time_sampling="stratified", noise_scale=1.0)
    mix = torch.randn(14, 14) / 14 ** 0.5
    expert = lambda n: torch.randn(n, 14) @ mix + 0.5  # noqa: E731
    agent = lambda n: torch.randn(n, 14) @ mix + 0.52  # noqa: E731  (close to the expert)
    opt = torch.optim.Adam(disc.parameters(), 1e-3)
    for _ in range(steps):
        e, a = expert(256), agent(256)
        loss = disc.fm_loss(e[:, :11], e[:, 11:], 1) + disc.fm_loss(a[:, :11], a[:, 11:], 0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return disc.eval(), expert


@torch.no_grad()
def reward_estimator(disc, data, S: int, crn: bool, repeats: int) -> dict:
    obs, act = data[:, :11], data[:, 11:]
    times, estimates = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        estimates.append(disc.logit(obs, act, num_samples=S, common_random_numbers=crn))
        times.append(time.perf_counter() - t)
    est = torch.stack(estimates)
    return {"transitions_per_s": data.shape[0] / statistics.median(times), "logit_std": float(est.std(0).mean())}


def latency(fn, x, calls: int) -> float:
    times = []
    with torch.no_grad():
        for _ in range(10):
            fn(x)
        for _ in range(calls):
            t = time.perf_counter()
            fn(x)
            times.append(time.perf_counter() - t)
    return statistics.median(times)


def student_vs_fp(calls: int) -> dict:
    """The exported-student module vs the FP baseline actor (torchrl_fmirl.baselines,
    100 Euler steps, deterministic), both on one raw observation."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from torchrl.modules import MLP

    from torchrl_fmirl.baselines import FlowMatchingBCPolicy
    from torchrl_fmirl.training import DeployedPolicy

    obs_dim, act_dim = 11, 3
    student = DeployedPolicy(MLP(in_features=obs_dim, out_features=act_dim, num_cells=[256, 256]),
                             torch.zeros(obs_dim), torch.ones(obs_dim), -torch.ones(act_dim), torch.ones(act_dim))
    fp = FlowMatchingBCPolicy(obs_dim, act_dim, steps=100)
    td = TensorDict({"observation": torch.zeros(1, obs_dim)}, [1])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        s = latency(student, td["observation"], calls)
        f = latency(lambda t: fp(t.clone()), td, calls)
    return {"student_s": s, "fp_s": f, "ratio": s / f}


def median_dict(runs: list[dict]) -> dict:
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true")
    p.add_argument("--repeats", type=int, default=None)
    args = p.parse_args()
    quick = args.quick
    reps = args.repeats or (1 if quick else 3)
    torch.manual_seed(0)
    torch.set_num_threads(1)
    res: dict = {"quick": quick, "repeats": reps}

    frames = 8192 if quick else 32768
    fpb, envs, epochs, mbs = 2048, 8, (2 if quick else 10), (8 if quick else 32)
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        demos = hopper_demos(tmp)
        plain, fm = [], []
        for i in range(reps):  # interleaved so that machine noise hits both alike
            plain.append(plain_ppo_fps(frames, fpb, envs, epochs, mbs))
            fm.append(recipe_fps(frames, fpb, envs, epochs, mbs, demos, tmp, str(i)))
    plain, fm = median_dict(plain), median_dict(fm)
    raw = statistics.median(raw_gym_steps_per_s(5000 if quick else 20000) for _ in range(reps))
    res.update(plain_ppo_fps=plain["fps"], fmirl_fps=fm["fps"], overhead_ratio=fm["fps"] / plain["fps"],
               raw_gym_steps_per_s=raw, recipe_collect_fps=fm["collect_fps"],
               collection_efficiency=fm["collect_fps"] / raw,
               minutes_per_million_frames=1e6 / fm["fps"] / 60)
    print(f"PPO: plain {plain['fps']:.0f} fps, FM-IRL recipe {fm['fps']:.0f} fps -> overhead ratio "
          f"{res['overhead_ratio']:.2f}; collection {fm['collect_fps']:.0f} fps vs raw gym {raw:.0f} steps/s "
          f"-> {res['collection_efficiency']:.2f}; {res['minutes_per_million_frames']:.1f} min per 1M frames", flush=True)

    disc, expert = trained_close_regime_discriminator(200 if quick else 1000)
    data = expert(4096)
    crn = reward_estimator(disc, data, 100, True, 3 if quick else 6)
    naive = reward_estimator(disc, data, 100, False, 3 if quick else 6)
    # naive std at S samples scales as 1/sqrt(S): samples it needs to match the CRN std at S = 100
    s_needed = 100 * (naive["logit_std"] / crn["logit_std"]) ** 2
    naive_throughput_at_equal_std = naive["transitions_per_s"] * 100 / s_needed
    res.update(reward_crn=crn, reward_naive=naive, naive_samples_for_equal_std=s_needed,
               reward_speedup_at_equal_std=crn["transitions_per_s"] / naive_throughput_at_equal_std,
               reward_speedup_at_equal_S=crn["transitions_per_s"] / naive["transitions_per_s"])
    print(f"reward S=100 on 4096: CRN {crn['transitions_per_s']:.0f}/s std {crn['logit_std']:.3g}; naive "
          f"{naive['transitions_per_s']:.0f}/s std {naive['logit_std']:.3g}; speed-up at equal std "
          f"{res['reward_speedup_at_equal_std']:.1f}x", flush=True)

    lat = student_vs_fp(50 if quick else 200)
    res.update(student_latency_s=lat["student_s"], fp_latency_s=lat["fp_s"], student_vs_fp_latency_ratio=lat["ratio"])
    print(f"latency batch 1: student {lat['student_s'] * 1e6:.0f} us, FP (100 Euler) {lat['fp_s'] * 1e6:.0f} us "
          f"-> ratio {lat['ratio']:.4f}", flush=True)
    keys = ("overhead_ratio", "collection_efficiency", "reward_speedup_at_equal_std", "student_vs_fp_latency_ratio",
            "minutes_per_million_frames")
    print(json.dumps({**{k: res[k] for k in keys}, "details": {k: v for k, v in res.items() if k not in keys}}))


if __name__ == "__main__":
    main()
