"""Time FM-IRL's own passes through the discriminator's vector field, plain vs each ``speed.fm_*``
switch (torchrl_fmirl/modules/discriminator.py, ``FastPath``), interleaved round by round so
that load from other processes hits every variant alike; prints medians and ratios to plain.

    python benchmarks/fm_passes.py                 # the authors' PPO settings: 2,048-frame batches
    python benchmarks/fm_passes.py --frames 4096   # imitation's settings

Passes per iteration, at the fast profile's sizes (Hopper: 11 + 3 inputs, 128 x 4 field):
``update``: 16 discriminator updates (256 expert + 256 agent rows, S = 1, antithetic t, the
expert FM term) with Adam; ``pool``: ``sample(frames)`` with 40 Euler steps (``fm.pool_size:
epoch``: one pair per frame); ``reward``: ``FMRewardTransform.reward`` of ``frames`` transitions
with S = 10 and common random numbers.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from tensordict import TensorDict

from torchrl_fmirl.modules.discriminator import FlowMatchingDiscriminator
from torchrl_fmirl.objectives.discriminator_loss import FlowMatchingDiscriminatorLoss
from torchrl_fmirl.transforms.fm_reward import FMRewardTransform

ALL_ON = {"fm_time_grid": True, "fm_shared_first_linear": True, "fm_inference_kernels": True,
          "fm_chunk_rows": 4096, "fused_adam_discriminator": True}
VARIANTS = {
    "plain": {},
    "time_grid": {"fm_time_grid": True},
    "shared_first_linear": {"fm_shared_first_linear": True},
    "inference_kernels": {"fm_inference_kernels": True},
    "chunk_rows": {"fm_chunk_rows": 4096},
    "fused_adam": {"fused_adam_discriminator": True},
    "all": ALL_ON,
    **{f"all_rows{r}": {**ALL_ON, "fm_chunk_rows": r} for r in (1024, 2048, 8192)},
    **{f"all_but_{k[3:] if k.startswith('fm_') else k}": {**ALL_ON, k: 0 if k == "fm_chunk_rows" else False}
       for k in ALL_ON},
}


def make(speed: dict, obs_dim=11, act_dim=3):
    """The fast profile's discriminator, loss, Adam and reward transform, the same weights for
    every variant."""
    torch.manual_seed(0)
    disc = FlowMatchingDiscriminator(obs_dim, act_dim, hidden_dim=128, num_layers=4, num_samples=1,
                                     time_sampling="antithetic", noise_scale=0.5, temperature=1.0,
                                     dim_reduction="mean", fm_num_steps=100)
    disc.fit_normalization(torch.randn(1000, obs_dim), torch.rand(1000, act_dim) * 2 - 1)
    disc.expert_fit_steps += 1  # no "unfitted generator" warning
    opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
    disc.configure_speed(speed, opt)
    loss = FlowMatchingDiscriminatorLoss(disc, num_samples=1, fm_bc_coeff=1.0)
    reward = FMRewardTransform(disc, reward_type="airl_positive", num_samples=10, logit_normalization="rms", offset=5.0)
    return disc, loss, opt, reward


def passes(frames: int, speed: dict):
    disc, loss, opt, reward = make(speed)
    g = torch.Generator().manual_seed(1)
    obs, act = torch.randn(frames, 11, generator=g), torch.rand(frames, 3, generator=g) * 2 - 1

    def update():
        for _ in range(16):
            rows = torch.randint(frames, (512,))
            td = loss.make_input(TensorDict({"observation": obs[rows[:256]], "action": act[rows[:256]]}, [256]),
                                 TensorDict({"observation": obs[rows[256:]], "action": act[rows[256:]]}, [256]))
            out = loss(td)
            total = out["loss_discriminator"] + out["loss_fm_bc"]
            opt.zero_grad()
            total.backward()
            opt.step()

    def pool():
        disc.sample(frames, steps=40)

    def relabel():
        reward.reward(obs, act)

    return {"update": update, "pool": pool, "reward": relabel}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=2048)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--passes", default="update,pool,reward")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as the recipe (speed.flush_denormal)
    names = args.variants.split(",")
    fns = {n: passes(args.frames, VARIANTS[n]) for n in names}
    times = {n: {k: [] for k in args.passes.split(",")} for n in names}
    for n in names:  # warm-up
        for k in times[n]:
            fns[n][k]()
    for _ in range(args.repeats):
        for k in args.passes.split(","):
            for n in names:  # interleaved: each round runs every variant once
                torch.manual_seed(2)
                t0 = time.perf_counter()
                fns[n][k]()
                times[n][k].append(time.perf_counter() - t0)
    med = {n: {k: statistics.median(v) for k, v in times[n].items()} for n in names}
    for n in names:
        cells = "  ".join(f"{k} {med[n][k]:.4f} s ({med['plain'][k] / med[n][k]:.2f}x)" if "plain" in med
                          else f"{k} {med[n][k]:.4f} s" for k in med[n])
        print(f"{n:>20}: {cells}", flush=True)
    res = {"frames": args.frames, "repeats": args.repeats, "median_s": med}
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
