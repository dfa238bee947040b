"""Online-updated flow-matching policies, the paper's case study (Section 4.4, Figure 6, Table 5):
FM-PPO, FM-A2C and FPO, with the env's reward or the FM-IRL discriminator's learned reward.

    python recipes/fm_policy_rl.py                                   # FM-PPO, true reward, pointmaze
    python recipes/fm_policy_rl.py algo=fpo                          # FPO (McAllister et al. 2025)
    python recipes/fm_policy_rl.py algo=fm_a2c reward=learned        # Table 5: the learned FM-IRL reward
    python recipes/fm_policy_rl.py algo=fm_ppo policy.steps=20 collector.total_frames=100000 seed=1
    python recipes/fm_policy_rl.py --resume runs/fm_policy_rl/fm_ppo_true/pointmaze/<run>
    fmirl-fm-policy algo=fpo                                         # installed: the same, as a command

Each iteration: collect a batch with the FM policy (K Euler steps per action from ξ ~ N(0, I))
→ [reward=learned: update the FM discriminator on expert vs agent minibatches, relabel the
batch with its reward] → GAE → ``loss.prepare_rollout`` (the old-policy quantities: FM-PPO's
log π_old and Hutchinson probes, FPO's (ε, t) draws and old CFM losses) → epochs of minibatch
updates of the loss (FMPPOLoss | FMA2CLoss | FPOLoss) → log, evaluate (deterministic: the ODE
from zero noise), checkpoint.

The run directory gets the resolved config (hydra/config.yaml), CSV/wandb logs, checkpoint.pt
(atomic, pickle-free), metrics.json (history + summary, with the seconds per minibatch update)
and learning_curve.png.
"""
from __future__ import annotations

import functools
import statistics
import time

import hydra
import torch
from omegaconf import DictConfig
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.envs import ObservationNorm
from torchrl.objectives.value import GAE

from torchrl_fmirl import components_from_config, make_student
from torchrl_fmirl.baselines import FlowMatchingRLPolicy, make_action_value_network, make_fm_policy_loss
from torchrl_fmirl.envs import make_env
from torchrl_fmirl.training.cli import recipe_cli
from torchrl_fmirl.training.resume import recipe_job
from torchrl_fmirl.training.run import TrainingRun, start_recipe
from torchrl_fmirl.training.steps import episode_metrics, pretrain_teacher, sample_rows, update_discriminator
from torchrl_fmirl.training.task import (
    DEMO_ANCHOR,
    NORM_KEY,
    env_factory,
    load_task_demonstrations,
    task_demonstration_score,
    task_knobs,
)

ALGOS = ("fm_ppo", "fm_a2c", "fpo")


def reward_mode(cfg: DictConfig) -> str:
    """``reward`` is ``true`` (a YAML/CLI boolean) or ``learned``."""
    mode = str(cfg.reward).lower()
    if mode not in ("true", "learned"):
        raise ValueError(f"config: reward must be 'true' (env reward) or 'learned' (FM-IRL reward), got {cfg.reward!r}")
    return mode


def expert_normalization(observation: torch.Tensor | None, obs_dim: int, eps: float = 1e-6) -> ObservationNorm:
    """``(obs − mean) / std`` of the demonstrations (dimensions with std < ``eps`` keep scale 1;
    the discriminator's rule), or the identity when ``observation`` is ``None``."""
    if observation is None:
        loc, scale = torch.zeros(obs_dim), torch.ones(obs_dim)
    else:
        observation = observation.reshape(-1, obs_dim).float()
        std = observation.std(0, unbiased=False)
        loc, scale = observation.mean(0), torch.where(std < eps, torch.ones_like(std), std)
    return ObservationNorm(loc=loc, scale=scale, in_keys=["observation"], out_keys=[NORM_KEY], standard_normal=True)


def loss_kwargs(cfg: DictConfig) -> dict:
    common = {"critic_coeff": cfg.optim.critic_coeff}
    if cfg.algorithm == "fm_ppo":
        c = cfg.fm_ppo
        return {**common, "clip_epsilon": c.clip_epsilon, "entropy_coeff": c.entropy_coeff,
                "trace_estimator": c.trace_estimator, "num_probes": c.num_probes}
    if cfg.algorithm == "fpo":
        c = cfg.fpo
        return {**common, "clip_epsilon": c.clip_epsilon, "num_samples": c.num_samples,
                "cfm_reduction": c.cfm_reduction}
    return common


def train(cfg: DictConfig) -> dict:
    run_dir, device = start_recipe(cfg, "fm_policy_rl")  # config checked, seeded, threads, device
    mode, algo = reward_mode(cfg), cfg.algorithm
    learned = mode == "learned"

    # ---------------------------------------------------------------- data, envs, models
    demos, demo_score = None, None
    if learned or cfg.normalization == "demos":
        # checked against the task's env (dims, action bounds) before any model is built from them
        demos = load_task_demonstrations(cfg).select("observation", "action").to(device)
        demo_score = task_demonstration_score(cfg)
        obs_dim, act_dim = demos["observation"].shape[-1], demos["action"].shape[-1]
    else:
        probe = make_env(cfg.task.name, **task_knobs(cfg))
        obs_dim, act_dim = probe.observation_spec["observation"].shape[-1], probe.action_spec.shape[-1]
        probe.close()
    disc = disc_loss = reward_transform = disc_opt = None
    if learned:
        d = cfg.discriminator
        # the FM-IRL teacher, its loss and reward through the same factory as fmirl_ppo.py (no
        # generator here: fm.steps only sets the t grid of antithetic sampling, default 100)
        parts = components_from_config(cfg, obs_dim, act_dim, reward=cfg.learned_reward)
        disc, disc_loss, reward_transform = parts.discriminator.to(device), parts.loss, parts.reward_transform
        disc.fit_normalization(demos["observation"], demos["action"])
        disc_opt = torch.optim.Adam(disc.parameters(), lr=d.lr)
    if cfg.normalization == "none":
        norm = expert_normalization(None, obs_dim)
    elif learned and cfg.discriminator.normalize_observations:
        norm = disc.observation_norm()  # the policy sees the discriminator's state space
    else:
        norm = expert_normalization(demos["observation"].cpu(), obs_dim)
    make_train_env = env_factory(cfg, norm, cfg.env.num_envs, cfg.seed)
    eval_env = env_factory(cfg, norm, 1, cfg.seed + 10_000)()
    space = eval_env.action_spec.space
    low, high = space.low.reshape(-1)[:act_dim], space.high.reshape(-1)[:act_dim]
    if disc is not None:
        disc.set_action_bounds(low, high)

    p = cfg.policy
    actor = FlowMatchingRLPolicy(obs_dim, act_dim, steps=p.steps, low=low, high=high, hidden_dim=p.hidden_dim,
                                 num_layers=p.num_layers, num_time_frequencies=p.num_time_frequencies,
                                 in_keys=[NORM_KEY]).to(device)
    _, critic = make_student(obs_dim, act_dim, hidden_sizes=tuple(cfg.critic.hidden_sizes), observation_key=NORM_KEY)
    qvalue = None
    if algo == "fm_a2c":
        qvalue = make_action_value_network(obs_dim, act_dim, hidden_sizes=tuple(cfg.critic.hidden_sizes),
                                           observation_key=NORM_KEY, action_key="fm_action")
    loss = make_fm_policy_loss(algo, actor, critic, qvalue, **loss_kwargs(cfg)).to(device)
    loss.set_keys(observation=NORM_KEY)
    o = cfg.optim
    gae = GAE(gamma=o.gamma, lmbda=o.lmbda, value_network=critic, average_gae=False)
    opt = torch.optim.Adam(loss.parameters(), lr=o.lr, eps=o.adam_eps)
    frames_per_batch = cfg.collector.frames_per_batch
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch, device=device),
                          sampler=SamplerWithoutReplacement(),
                          batch_size=max(1, frames_per_batch // o.num_minibatches))

    # ---------------------------------------------------------------- run directory, resume
    run = TrainingRun(cfg, run_dir, script="recipes/fm_policy_rl.py", eval_env=eval_env, policy=actor,
                      demo_score=demo_score, demo_anchor=DEMO_ANCHOR if demo_score is not None else None,
                      state={"policy_loss": loss, "optimizer": opt, "discriminator": disc, "disc_opt": disc_opt})
    # weights, RNGs, eval env; run.make_collector restores the train envs and their pending step (direct
    # backend: exact resume) or, without a saved env state, reseeds them itself (cfg.seed + iteration)
    run.resume()
    # Eq. 27, c = 1, as fmirl_ppo's fast profile
    if learned and run.frames == 0 and cfg.discriminator.pretrain_steps > 0:
        d = cfg.discriminator
        fm_loss = pretrain_teacher(disc, disc_opt, demos, d.pretrain_steps, d.pretrain_batch_size)
        run.history.append({"frames": 0, "iteration": 0, "pretrain/fm_loss": fm_loss})

    # ---------------------------------------------------------------- loop
    collector = run.make_collector(make_train_env, actor, device=device)
    run.start()
    for batch in collector if collector is not None else []:
        batch = batch.to(device)
        row = run.begin_iteration(batch.numel())
        row.update(episode_metrics(batch))  # the env's own reward/success, before relabelling

        if learned:  # the discriminator on expert vs this batch's agent pairs, then the relabel
            d = cfg.discriminator
            row.update(update_discriminator(
                disc_loss, disc_opt, demos, functools.partial(sample_rows, batch.reshape(-1)),
                steps=d.updates_per_batch, batch_size=d.batch_size, total_loss=run.total_loss,
            ))
        with torch.no_grad():
            if learned:
                batch = reward_transform(batch)
                row["train/learned_reward_mean"] = float(batch["next", "reward"].mean())
            gae(batch)

        # old-policy quantities with the parameters that collected the batch, then the updates
        flat = batch.reshape(-1)
        t0 = time.perf_counter()
        loss.prepare_rollout(flat)
        row["time/prepare_rollout_s"] = time.perf_counter() - t0
        buffer.empty()
        buffer.extend(flat)
        sums: dict = {}
        step_times = []
        for _ in range(o.epochs):
            for mb in buffer:
                t0 = time.perf_counter()
                out = loss(mb)
                total = run.total_loss(out, algo)
                opt.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), o.max_grad_norm)
                opt.step()
                step_times.append(time.perf_counter() - t0)
                for k, v in out.items():
                    sums[k] = sums.get(k, 0.0) + float(v.detach())
        row.update({f"train/{k}": v / max(1, len(step_times)) for k, v in sums.items()})
        row["time/update_step_s"] = statistics.median(step_times) if step_times else float("nan")
        row["time/updates_s"] = sum(step_times)
        collector.update_policy_weights_()

        run.end_iteration(row, show={"loss_obj": "train/loss_objective"})

    steps = [r["time/update_step_s"] for r in run.history if "time/update_step_s" in r]
    summary = run.finish(f"{algo} (reward={mode}, K={p.steps}) on {cfg.task.name}", extra_summary={
        "reward": mode, "policy_steps": int(p.steps),
        "update_step_s_median": statistics.median(steps) if steps else None})
    return summary


main = hydra.main(config_path="config", config_name="fm_policy_rl", version_base="1.3")(recipe_job(train))
cli = functools.partial(recipe_cli, main, "fm_policy_rl")  # `fmirl-fm-policy`: --resume RUN_DIR rewritten, then Hydra

if __name__ == "__main__":
    cli()
