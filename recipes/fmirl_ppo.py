"""FM-IRL with a PPO student (Algorithm 1 of the paper), from demonstrations only; the
adversarial baselines GAIL and DRAIL run through the same loop (`method=gail|drail`).

    python recipes/fmirl_ppo.py                                  # embedded default: pointmaze
    python recipes/fmirl_ppo.py task=fetch_pick profile=reference_code seed=1
    python recipes/fmirl_ppo.py collector.total_frames=20000 logger.backend=wandb fm.coeff=0
    python recipes/fmirl_ppo.py method=gail                      # baseline: same envs, PPO, budget
    python recipes/fmirl_ppo.py --resume runs/fmirl_ppo/pointmaze/<run>   # continue a run

Each iteration: collect a batch with the student → update the FM discriminator on expert vs
agent minibatches → relabel the batch with the FM reward → GAE → PPO epochs with the FM
regularizer (fresh generated pairs per minibatch) → log, evaluate, checkpoint.

The run directory gets the resolved config (hydra/config.yaml), CSV/wandb logs,
checkpoint.pt (atomic, pickle-free), student.pt2 (`torch.export.load(path).module()` maps raw
observations to actions), metrics.json and learning_curve.png.
"""
from __future__ import annotations

import functools
import json
import math
import os
import random
import sys
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.envs import ClipTransform
from torchrl.objectives.value import GAE
from tqdm import tqdm

from torchrl_fmirl import (
    AdversarialDiscriminatorLoss,
    DiscountedReturnNormalization,
    DRAILDiscriminator,
    FlowMatchingDiscriminator,
    FlowMatchingDiscriminatorLoss,
    FMRegularizedPPOLoss,
    FMRewardTransform,
    GAILDiscriminator,
    make_student,
)
from torchrl_fmirl.modules.student import student_mean_network
from torchrl_fmirl.objectives import GeneratedPairPool
from torchrl_fmirl.data import load_demonstrations, load_metadata
from torchrl_fmirl.envs import make_env
from torchrl_fmirl.training import (
    DeployedPolicy,
    evaluate_policy,
    export_student,
    load_checkpoint,
    make_logger,
    plot_learning_curve,
    rng_state,
    save_checkpoint,
    set_rng_state,
)

NORM_KEY = "observation_norm"  # what the student sees: (obs - loc) / scale, expert statistics


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def build_env(cfg: DictConfig, disc: FlowMatchingDiscriminator, num_envs: int, seed: int):
    """Task env + the discriminator's observation normalization (a torchrl ObservationNorm
    writing NORM_KEY) + clipping of the executed action to the env's bounds."""
    env = make_env(cfg.task.name, num_envs=num_envs, seed=seed, **OmegaConf.to_container(cfg.env.knobs))
    env.append_transform(disc.observation_norm(in_keys=["observation"], out_keys=[NORM_KEY]))
    low, high = env.action_spec.space.low, env.action_spec.space.high
    if (low == low.min()).all() and (high == high.max()).all():  # ClipTransform takes scalars
        env.append_transform(ClipTransform(in_keys_inv=["action"], low=float(low.min()), high=float(high.max())))
    return env


def sample_expert(demos: TensorDict, n: int) -> TensorDict:
    return demos[torch.randint(demos.shape[0], (n,))]


class NonFiniteLossError(FloatingPointError):
    """A loss became NaN/inf; raised before the optimizer step, so the models are still good."""


def total_loss(losses: TensorDict, what: str, iteration: int, on_error) -> torch.Tensor:
    """Sum of the ``loss_*`` entries; if any is NaN/inf, call ``on_error()`` (which saves the
    last good state) and stop the run naming the quantity and the iteration."""
    terms = {k: v for k, v in losses.items() if k.startswith("loss_")}
    for key, value in terms.items():
        if not torch.isfinite(value).all():
            on_error()
            raise NonFiniteLossError(
                f"{what}: {key} = {float(value.detach())} at iteration {iteration}; the last good state "
                "was saved to checkpoint.pt (resume with --resume after fixing the cause)"
            )
    return sum(terms.values())


def build_discriminator(cfg: DictConfig, obs_dim: int, act_dim: int):
    """The discriminator of ``discriminator.kind``: FM-IRL's flow model, DRAIL's diffusion model
    (same estimator settings) or GAIL's MLP. All share one interface (logit, normalization)."""
    d = cfg.discriminator
    common = dict(normalize_observations=d.normalize_observations, normalize_actions=d.normalize_actions)
    if d.kind == "gail":
        return GAILDiscriminator(obs_dim, act_dim, hidden_sizes=tuple(d.mlp_hidden_sizes), **common)
    cls = {"fm": FlowMatchingDiscriminator, "drail": DRAILDiscriminator}[d.kind]
    return cls(
        obs_dim, act_dim, hidden_dim=d.hidden_dim, num_layers=d.num_layers, num_samples=cfg.reward.num_samples,
        time_sampling=d.time_sampling, noise_scale=d.noise_scale, temperature=d.temperature,
        common_random_numbers=d.common_random_numbers, fm_num_steps=cfg.fm.steps, **common,
    )


def validate_config(cfg: DictConfig) -> None:
    """Fail early, with the key's name, on values that make no sense (Hydra itself rejects
    unknown keys and unknown task/profile names)."""
    positive = {
        "collector.total_frames": cfg.collector.total_frames, "collector.frames_per_batch": cfg.collector.frames_per_batch,
        "env.num_envs": cfg.env.num_envs, "discriminator.lr": cfg.discriminator.lr,
        "discriminator.batch_size": cfg.discriminator.batch_size, "discriminator.num_samples": cfg.discriminator.num_samples,
        "discriminator.hidden_dim": cfg.discriminator.hidden_dim, "discriminator.num_layers": cfg.discriminator.num_layers,
        "discriminator.noise_scale": cfg.discriminator.noise_scale, "discriminator.temperature": cfg.discriminator.temperature,
        "reward.num_samples": cfg.reward.num_samples, "fm.num_generated": cfg.fm.num_generated, "fm.steps": cfg.fm.steps,
        "ppo.lr": cfg.ppo.lr, "ppo.epochs": cfg.ppo.epochs, "ppo.num_minibatches": cfg.ppo.num_minibatches,
        "ppo.clip_epsilon": cfg.ppo.clip_epsilon, "ppo.max_grad_norm": cfg.ppo.max_grad_norm,
        "eval.interval_frames": cfg.eval.interval_frames, "eval.episodes": cfg.eval.episodes,
        "eval.final_episodes": cfg.eval.final_episodes, "checkpoint.interval_batches": cfg.checkpoint.interval_batches,
        "task.max_episode_steps": cfg.task.max_episode_steps,
    }
    non_negative = {
        "discriminator.updates_per_batch": cfg.discriminator.updates_per_batch,
        "discriminator.fm_bc_coeff": cfg.discriminator.fm_bc_coeff,
        "discriminator.fm_agent_coeff": cfg.discriminator.fm_agent_coeff, "discriminator.gp_coeff": cfg.discriminator.gp_coeff,
        "discriminator.pretrain_steps": cfg.discriminator.pretrain_steps, "fm.coeff": cfg.fm.coeff,
        "fm.pool_size": cfg.fm.pool_size, "ppo.entropy_coeff": cfg.ppo.entropy_coeff, "ppo.critic_coeff": cfg.ppo.critic_coeff,
    }
    for key, value in positive.items():
        if not value > 0:
            raise ValueError(f"config: {key} must be > 0, got {value}")
    for key, value in non_negative.items():
        if not value >= 0:
            raise ValueError(f"config: {key} must be >= 0, got {value}")
    for key in ("ppo.gamma", "ppo.lmbda"):
        value = OmegaConf.select(cfg, key)
        if not 0 <= value <= 1:
            raise ValueError(f"config: {key} must lie in [0, 1], got {value}")
    if cfg.ppo.num_minibatches > cfg.collector.frames_per_batch:
        raise ValueError("config: ppo.num_minibatches must not exceed collector.frames_per_batch "
                         f"({cfg.ppo.num_minibatches} > {cfg.collector.frames_per_batch})")
    if cfg.collector.frames_per_batch % cfg.env.num_envs:
        raise ValueError(f"config: collector.frames_per_batch ({cfg.collector.frames_per_batch}) must be a "
                         f"multiple of env.num_envs ({cfg.env.num_envs})")
    if cfg.discriminator.kind not in ("fm", "gail", "drail"):
        raise ValueError(f"config: discriminator.kind must be fm, gail or drail, got {cfg.discriminator.kind!r}")
    if cfg.discriminator.kind != "fm" and cfg.fm.coeff > 0:
        raise ValueError(f"config: fm.coeff > 0 needs the FM generator, but discriminator.kind is "
                         f"{cfg.discriminator.kind!r}; use method={cfg.discriminator.kind} or set fm.coeff=0")
    if cfg.task.metric not in ("success", "return"):
        raise ValueError(f"config: task.metric must be 'success' or 'return', got {cfg.task.metric!r}")


def train(cfg: DictConfig) -> dict:
    validate_config(cfg)
    run_dir = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    seed_everything(cfg.seed)
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))

    # ---------------------------------------------------------------- data and models
    demos = load_demonstrations(
        cfg.demos.name, num_transitions=cfg.demos.num_transitions, num_episodes=cfg.demos.num_episodes
    )
    demo_meta = load_metadata(cfg.demos.name)
    obs_dim, act_dim = demos["observation"].shape[-1], demos["action"].shape[-1]
    d = cfg.discriminator
    disc = build_discriminator(cfg, obs_dim, act_dim)
    disc.fit_normalization(demos["observation"], demos["action"])
    env = build_env(cfg, disc, cfg.env.num_envs, cfg.seed)
    eval_env = build_env(cfg, disc, 1, cfg.seed + 10_000)
    space = env.action_spec.space
    disc.set_action_bounds(space.low.reshape(-1)[:act_dim], space.high.reshape(-1)[:act_dim])

    actor, critic = make_student(
        obs_dim, act_dim, hidden_sizes=tuple(cfg.ppo.hidden_sizes), log_std_init=cfg.ppo.log_std_init,
        observation_key=NORM_KEY,
    )
    generative = d.kind in ("fm", "drail")  # Monte Carlo Dist estimates and an FM/diffusion loss
    if generative:
        disc_loss = FlowMatchingDiscriminatorLoss(
            disc, num_samples=d.num_samples, fm_bc_coeff=d.fm_bc_coeff, fm_agent_coeff=d.fm_agent_coeff,
            gp_coeff=d.gp_coeff,
        )
    else:
        disc_loss = AdversarialDiscriminatorLoss(disc, gp_coeff=d.gp_coeff)
    reward_transform = FMRewardTransform(
        disc, reward_type=cfg.reward.type, num_samples=cfg.reward.num_samples if generative else None,
        offset=cfg.reward.offset,
    )
    reward_norm = (
        DiscountedReturnNormalization(cfg.ppo.gamma, clip=cfg.reward.clip) if cfg.reward.normalize else None
    )
    generator = functools.partial(disc.sample, steps=cfg.fm.steps, solver=cfg.fm.solver) if cfg.fm.coeff > 0 else None
    if generator is not None and cfg.fm.pool_size:  # one batched ODE solve per iteration instead of one per minibatch
        generator = GeneratedPairPool(generator, cfg.fm.pool_size)
    ppo_loss = FMRegularizedPPOLoss(
        actor, critic, fm_coeff=cfg.fm.coeff, generator=generator, num_generated=cfg.fm.num_generated,
        fm_reduction=cfg.fm.reduction, clip_epsilon=cfg.ppo.clip_epsilon, entropy_coeff=cfg.ppo.entropy_coeff,
        critic_coeff=cfg.ppo.critic_coeff, normalize_advantage=True, loss_critic_type="l2",
    )
    ppo_loss.set_keys(observation=NORM_KEY)
    gae = GAE(gamma=cfg.ppo.gamma, lmbda=cfg.ppo.lmbda, value_network=critic, average_gae=False)

    disc_opt = torch.optim.Adam(disc.parameters(), lr=d.lr)
    ppo_opt = torch.optim.Adam(ppo_loss.parameters(), lr=cfg.ppo.lr, eps=cfg.ppo.adam_eps)
    frames_per_batch = cfg.collector.frames_per_batch
    total_frames = cfg.collector.total_frames
    num_batches = math.ceil(total_frames / frames_per_batch)
    minibatch = max(1, frames_per_batch // cfg.ppo.num_minibatches)
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(), batch_size=minibatch
    )

    # ---------------------------------------------------------------- resume
    frames, iteration, history = 0, 0, []
    ckpt_path = run_dir / "checkpoint.pt"
    if ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path)
        disc.load_state_dict(ckpt["discriminator"])
        ppo_loss.load_state_dict(ckpt["ppo_loss"])
        disc_opt.load_state_dict(ckpt["disc_opt"])
        ppo_opt.load_state_dict(ckpt["ppo_opt"])
        if reward_norm is not None:
            reward_norm.load_state_dict(ckpt["reward_norm"])
        frames, iteration, history = ckpt["frames"], ckpt["iteration"], ckpt["history"]
        set_rng_state(ckpt["rng"])
        env.set_seed(cfg.seed + iteration)
        print(f"resumed {run_dir} at frame {frames} (iteration {iteration})")

    if frames == 0 and d.pretrain_steps > 0 and generative:
        # fit the teacher to the demonstrations (Eq. 27, c = 1) before the first rollout, so the
        # generator of the regularizer produces expert-like pairs from the start
        for step in tqdm(range(d.pretrain_steps), desc="teacher pre-training", disable=None):
            expert = sample_expert(demos, d.pretrain_batch_size)
            loss = disc.fm_loss(expert["observation"], expert["action"], 1)
            disc_opt.zero_grad()
            loss.backward()
            disc_opt.step()
        history.append({"frames": 0, "iteration": 0, "pretrain/fm_loss": float(loss.detach())})

    def checkpoint(at_frames: int | None = None, at_iteration: int | None = None) -> None:
        save_checkpoint({
            "discriminator": disc.state_dict(), "ppo_loss": ppo_loss.state_dict(),
            "disc_opt": disc_opt.state_dict(), "ppo_opt": ppo_opt.state_dict(),
            "reward_norm": reward_norm.state_dict() if reward_norm is not None else {},
            "frames": frames if at_frames is None else at_frames,
            "iteration": iteration if at_iteration is None else at_iteration,
            "history": history, "rng": rng_state(),
        }, ckpt_path)

    logger = make_logger(cfg.logger.backend, run_dir, cfg.logger.exp_name, cfg.logger.project,
                         OmegaConf.to_container(cfg, resolve=True))
    metric = cfg.task.metric
    demo_score = demo_meta.get(f"{metric}_mean")

    def log(values: dict, step: int) -> None:
        if logger is not None:
            for k, v in values.items():
                logger.log_scalar(k, float(v), step=step)

    def run_eval(episodes: int) -> dict:
        res = evaluate_policy(eval_env, actor, episodes, max_steps=cfg.task.max_episode_steps)
        out = {f"eval/{k}": v for k, v in res.items()}
        if demo_score is not None:
            out[f"eval/demo_{metric}"] = demo_score
        return out

    # ---------------------------------------------------------------- loop (Algorithm 1)
    # a run killed after its last checkpoint but before its final artefacts resumes straight
    # to writing them (no collector)
    done_already = frames >= total_frames
    collector = None if done_already else Collector(
        env, actor, frames_per_batch=frames_per_batch, total_frames=total_frames - frames,
        device=cfg.device, auto_register_policy_transforms=False,
    )
    if frames == 0:  # the untrained student's score, the reference "learning" is measured against
        if not history:
            history.append({"frames": 0, "iteration": 0})
        history[0].update({"time/elapsed_s": 0.0, **run_eval(cfg.eval.episodes)})
        log(history[0], 0)
    last_eval = next(r[f"eval/{metric}_mean"] for r in reversed(history) if f"eval/{metric}_mean" in r)
    next_eval = (frames // cfg.eval.interval_frames + 1) * cfg.eval.interval_frames
    bar = tqdm(total=total_frames, initial=frames, unit="frames", dynamic_ncols=True, disable=None)
    t_start, start_frames = time.time(), frames
    elapsed_before = history[-1]["time/elapsed_s"] if history else 0.0
    for batch in collector if collector is not None else []:
        t_iter = time.time()
        iteration += 1
        frames += batch.numel()
        # on a non-finite loss the bad step is not taken; resuming re-collects this batch
        save_last_good = functools.partial(checkpoint, frames - batch.numel(), iteration - 1)
        row: dict = {"frames": frames, "iteration": iteration}

        # train metrics from the env's own reward/success (before relabelling)
        done = batch["next", "done"].squeeze(-1)
        if done.any():
            row["train/episode_return"] = float(batch["next", "episode_reward"].squeeze(-1)[done].mean())
            if ("next", "success") in batch.keys(True):
                row["train/success"] = float(batch["next", "success"].squeeze(-1)[done].float().mean())
        row["train/env_reward_mean"] = float(batch["next", "reward"].mean())

        # 1. discriminator updates: expert minibatches vs agent minibatches of this batch
        flat = batch.reshape(-1)
        for _ in range(d.updates_per_batch):
            agent = flat[torch.randint(flat.shape[0], (d.batch_size,))]
            expert = sample_expert(demos, d.batch_size)
            out = disc_loss(disc_loss.make_input(expert.select("observation", "action"),
                                                 agent.select("observation", "action")))
            loss = total_loss(out, "discriminator", iteration, save_last_good)
            disc_opt.zero_grad()
            loss.backward()
            disc_opt.step()
        row.update({f"disc/{k}": float(v.detach()) for k, v in out.items()})

        # 2. relabel with the updated discriminator, 3. GAE
        with torch.no_grad():
            batch = reward_transform(batch)
            row["train/fm_reward_mean"] = float(batch["next", "reward"].mean())
            if reward_norm is not None:
                batch = reward_norm(batch)
            gae(batch)

        # 4. PPO epochs with the FM regularizer (fresh generated pairs per minibatch)
        if isinstance(generator, GeneratedPairPool) and float(ppo_loss.fm_coeff) > 0:
            generator.refresh()
        if cfg.ppo.anneal_lr:
            for g in ppo_opt.param_groups:
                g["lr"] = cfg.ppo.lr * max(0.0, 1.0 - (iteration - 1) / num_batches)
        buffer.empty()
        buffer.extend(batch.reshape(-1))
        sums: dict = {}
        n_updates = 0
        for _ in range(cfg.ppo.epochs):
            for mb in buffer:
                out = ppo_loss(mb)
                loss = total_loss(out, "ppo", iteration, save_last_good)
                ppo_opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(ppo_loss.parameters(), cfg.ppo.max_grad_norm)
                ppo_opt.step()
                n_updates += 1
                for k in ("loss_objective", "loss_critic", "loss_entropy", "loss_fm_regularization", "entropy",
                          "kl_approx", "clip_fraction"):
                    sums[k] = sums.get(k, 0.0) + float(out[k].detach())
        row.update({f"train/{k}": v / max(1, n_updates) for k, v in sums.items()})
        row["train/lr"] = ppo_opt.param_groups[0]["lr"]
        collector.update_policy_weights_()

        # timing, eval, logging, checkpoint
        row["time/iteration_s"] = time.time() - t_iter
        row["time/fps"] = (frames - start_frames) / max(1e-9, time.time() - t_start)
        row["time/elapsed_s"] = elapsed_before + time.time() - t_start
        if frames >= next_eval or frames >= total_frames:
            row.update(run_eval(cfg.eval.episodes if frames < total_frames else cfg.eval.final_episodes))
            last_eval = row[f"eval/{metric}_mean"]
            next_eval = (frames // cfg.eval.interval_frames + 1) * cfg.eval.interval_frames
        history.append(row)
        log(row, frames)
        bar.update(batch.numel())
        bar.set_postfix({"fps": f"{row['time/fps']:.0f}", f"eval_{metric}": f"{last_eval:.3g}",
                         "D_exp": f"{row['disc/d_expert']:.2f}", "D_agent": f"{row['disc/d_agent']:.2f}"})
        if iteration % cfg.checkpoint.interval_batches == 0 or frames >= total_frames:
            checkpoint()
    bar.close()
    if collector is not None:
        collector.shutdown()

    # ---------------------------------------------------------------- final artefacts
    final = {k: v for k, v in history[-1].items() if k.startswith("eval/")} if history else {}
    if not final:
        final = run_eval(cfg.eval.final_episodes)
    norm = disc.observation_norm()
    student = DeployedPolicy(
        student_mean_network(actor), norm.loc, norm.scale,
        space.low.reshape(-1)[:act_dim], space.high.reshape(-1)[:act_dim],
    )
    export_student(student, run_dir / "student.pt2")
    plot_learning_curve(history, run_dir / "learning_curve.png", metric, title=f"{cfg.algorithm} (PPO) on {cfg.task.name}")
    untrained = history[0].get(f"eval/{metric}_mean")
    summary = {
        "task": cfg.task.name, "seed": cfg.seed, "frames": frames, "metric": metric,
        "final": final, "demo_score": demo_score, "untrained_score": untrained, "minutes": history[-1]["time/elapsed_s"] / 60 if history else 0.0,
        "command": " ".join(["python", "recipes/fmirl_ppo.py", *sys.argv[1:]]),
    }
    (run_dir / "metrics.json").write_text(json.dumps({"summary": summary, "history": history}, indent=1))
    print(f"final eval ({cfg.eval.final_episodes} episodes, deterministic student): "
          f"{metric} = {final.get(f'eval/{metric}_mean', float('nan')):.3f} ± "
          f"{final.get(f'eval/{metric}_std', float('nan')):.3f}; "
          f"return = {final.get('eval/return_mean', float('nan')):.2f}; untrained student: {untrained}; "
          f"demonstrations: {demo_score}")
    print(f"run directory: {run_dir}")
    return summary


@hydra.main(config_path="config", config_name="fmirl_ppo", version_base="1.3")
def main(cfg: DictConfig) -> None:
    train(cfg)


def _rewrite_resume_flag(argv: list[str]) -> list[str]:
    """``--resume RUN_DIR`` → Hydra overrides that reuse the run's directory and config."""
    if "--resume" not in argv:
        return argv
    i = argv.index("--resume")
    if i + 1 >= len(argv):
        raise SystemExit("--resume needs a run directory")
    run_dir = Path(argv[i + 1])
    if not (run_dir / "checkpoint.pt").exists():
        raise SystemExit(f"--resume: no checkpoint.pt in {run_dir}")
    rest = argv[:i] + argv[i + 2:]
    saved = run_dir / "hydra" / "overrides.yaml"
    previous = [o for o in OmegaConf.load(saved) if not o.startswith("hydra.run.dir=")] if saved.exists() else []
    return [argv[0], *previous, *rest[1:], f"hydra.run.dir={run_dir}"]


if __name__ == "__main__":
    os.environ.setdefault("WANDB_SILENT", "true")
    sys.argv = _rewrite_resume_flag(sys.argv)
    main()
