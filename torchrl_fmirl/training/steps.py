"""Training steps every FM-IRL recipe takes the same way (PPO, SAC and FM-policy students):
teacher pre-training, discriminator updates, and the env's own episode metrics of a batch."""
from __future__ import annotations

import logging
import time
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tqdm import tqdm

from torchrl_fmirl.training.components import discriminator_input

log = logging.getLogger("torchrl_fmirl")  # the run log and the console


def sample_rows(data: TensorDictBase, n: int) -> TensorDictBase:
    """``n`` rows of a flat tensordict drawn uniformly with replacement."""
    if data.shape[0] == 0:
        raise ValueError("cannot sample from an empty batch")
    return data[torch.randint(data.shape[0], (n,), device=data.device)]


def pretrain_teacher(disc, optimizer: torch.optim.Optimizer, demos: TensorDictBase, steps: int,
                     batch_size: int) -> float:
    """Fit the teacher to the demonstrations before the first rollout (Eq. 27 with c = 1), so the
    generator of the regularizer produces expert-like pairs from the start; returns the last
    FM loss."""
    loss = torch.zeros(())
    bar = tqdm(range(steps), desc="teacher pre-training", disable=None)  # on a terminal only
    # elsewhere (logs, batch jobs) a line at the start and at each fifth of the steps
    every = None if not bar.disable else max(1, steps // 5)
    if every is not None:
        log.info(f"teacher pre-training: {steps} steps of batch {batch_size} on the demonstrations")
    start = time.time()
    for step in bar:
        expert = sample_rows(demos, batch_size)
        loss = disc.fm_loss(expert["observation"], expert["action"], 1)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if every is not None and ((step + 1) % every == 0 or step + 1 == steps):
            log.info(f"teacher pre-training: step {step + 1}/{steps}, FM loss {float(loss.detach()):.4g} "
                     f"({time.time() - start:.0f} s)")
    return float(loss.detach())


def update_discriminator(
    disc_loss,
    optimizer: torch.optim.Optimizer,
    demos: TensorDictBase,
    agent_sampler: Callable[[int], TensorDictBase],
    *,
    steps: int,
    batch_size: int,
    total_loss: Callable[[TensorDictBase, str], torch.Tensor],
    policy=None,
    observation_transform=None,
) -> dict:
    """``steps`` discriminator updates on expert minibatches (``demos``) vs agent minibatches
    (``agent_sampler(batch_size)``: a collected batch, replay samples); returns the last
    update's outputs as ``disc/<key>`` floats (empty for ``steps = 0``). ``total_loss`` sums the
    ``loss_*`` entries and guards against NaN/inf (:meth:`TrainingRun.total_loss`). AIRL's
    input also needs ``policy`` (log π of the expert actions) and ``observation_transform``
    (raw observation → what the policy reads); the agent side's log-probs must be the current
    policy's, so update before the policy does."""
    out = None
    for _ in range(steps):
        agent = agent_sampler(batch_size)
        td = discriminator_input(disc_loss, sample_rows(demos, batch_size), agent, policy=policy,
                                 observation_transform=observation_transform)
        out = disc_loss(td)
        loss = total_loss(out, "discriminator")
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return {} if out is None else {f"disc/{k}": float(v.detach()) for k, v in out.items()}


@torch.no_grad()
def generator_diagnostics(generated: TensorDictBase, demos: TensorDictBase) -> dict:
    """How expert-like the generator's pairs are, per input dimension of the joint ``(s, a)`` in
    the data space: ``fm/generator_mean_error`` = max |E_G[x] − E_demo[x]| / std_demo[x] and
    ``fm/generator_std_ratio`` = mean of std_G[x] / std_demo[x]. ``generated`` is the output
    of ``FlowMatchingDiscriminator.sample`` (its ``("denormalized", ...)`` keys)."""
    g = torch.cat([generated["denormalized", "observation"], generated["denormalized", "action"]], -1).float()
    e = torch.cat([demos["observation"], demos["action"]], -1).float()
    std = e.std(0).clamp_min(1e-6)
    return {"fm/generator_mean_error": float(((g.mean(0) - e.mean(0)).abs() / std).max()),
            "fm/generator_std_ratio": float((g.std(0) / std).mean())}


def reward_diagnostics(reward: torch.Tensor) -> dict:
    """The learned reward of a relabelled batch: ``train/learned_reward_mean``, ``train/learned_reward_std``
    and ``train/reward_negative_fraction`` (on tasks that end when the robot falls, a negative
    per-step reward pays the student to end the episode early: this fraction should be 0)."""
    reward = reward.detach().float()
    return {"train/learned_reward_mean": float(reward.mean()),
            "train/learned_reward_std": float(reward.std(correction=0)),
            "train/reward_negative_fraction": float((reward < 0).float().mean())}


def episode_metrics(batch: TensorDictBase) -> dict:
    """The env's own scores in a collected batch, before any relabelling:
    ``train/episode_return`` and ``train/success`` over the episodes that ended in it (absent
    if none did), ``train/env_reward_mean`` over all its frames."""
    row = {}
    done = batch["next", "done"].squeeze(-1)
    if done.any():
        row["train/episode_return"] = float(batch["next", "episode_reward"].squeeze(-1)[done].mean())
        if ("next", "success") in batch.keys(True):
            row["train/success"] = float(batch["next", "success"].squeeze(-1)[done].float().mean())
    row["train/env_reward_mean"] = float(batch["next", "reward"].mean())
    return row
