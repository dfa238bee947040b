"""FM-IRL with a PPO student (Algorithm 1 of the paper), from demonstrations only; the
adversarial baselines run through the same loop (`method=gail|drail|airl|wail|vail`).

    python recipes/fmirl_ppo.py                                  # embedded default: Hopper, 200 expert pairs
    python recipes/fmirl_ppo.py task=fetch_pick profile=reference_code seed=1
    python recipes/fmirl_ppo.py collector.total_frames=20000 logger.backend=wandb fm.coeff=0
    python recipes/fmirl_ppo.py method=gail                      # baseline: same envs, PPO, budget
    python recipes/fmirl_ppo.py --resume runs/fmirl_ppo/hopper/<run>   # continue a run
    python recipes/fmirl_ppo.py --config-dir ~/my_tasks task=my_task      # a task preset of your own
    fmirl-ppo task=fetch_pick seed=1                             # installed: the same, as a command

Each iteration: collect a batch with the student → update the FM discriminator on expert vs
agent minibatches → relabel the batch with the FM reward → GAE → PPO epochs with the FM
regularizer (fresh generated pairs per minibatch) → log, evaluate, checkpoint.

The run directory gets the resolved config (hydra/config.yaml), CSV/wandb logs,
checkpoint.pt (atomic, pickle-free), student.pt2 (`torch.export.load(path).module()` maps raw
observations to actions), metrics.json and learning_curve.png.
"""
from __future__ import annotations

import functools
import logging
import math

import hydra
import torch
from omegaconf import DictConfig
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.objectives.value import GAE

from torchrl_fmirl import DiscountedReturnNormalization, FMRegularizedPPOLoss, components_from_config, make_student
from torchrl_fmirl.data import subset_options
from torchrl_fmirl.modules.student import student_mean_network
from torchrl_fmirl.objectives import GeneratedPairPool
from torchrl_fmirl.training import DeployedPolicy
from torchrl_fmirl.training.cli import recipe_cli
from torchrl_fmirl.training.collection import collector_policy
from torchrl_fmirl.training.ppo_update import apply_speed_settings, make_ppo_update, ppo_epochs
from torchrl_fmirl.training.resume import recipe_job
from torchrl_fmirl.training.run import (
    NonFiniteLossError,  # noqa: F401  (re-exported: tests and users catch it from here)
    TrainingRun,
    start_recipe,
)
from torchrl_fmirl.training.steps import (
    episode_metrics,
    generator_diagnostics,
    pretrain_teacher,
    reward_diagnostics,
    sample_rows,
    update_discriminator,
)
from torchrl_fmirl.training.task import (
    DEMO_ANCHOR,
    NORM_KEY,
    env_factory,
    load_task_demonstrations,
    task_demonstration_score,
)

log = logging.getLogger("torchrl_fmirl")  # the run log (Hydra: <run_dir>/<recipe>.log) and the console


def fm_sizes(cfg: DictConfig, minibatch: int) -> tuple[int, int]:
    """``(num_generated, pool_size)`` of the FM regularizer: ``fm.num_generated: minibatch`` is
    the PPO minibatch size, ``fm.pool_size: epoch`` is ``num_generated × ppo.num_minibatches``
    (one epoch's draws: each generated pair is used about once per epoch, like each rollout
    transition); numbers are taken as they are."""
    num = minibatch if cfg.fm.num_generated == "minibatch" else int(cfg.fm.num_generated)
    pool = num * cfg.ppo.num_minibatches if cfg.fm.pool_size == "epoch" else int(cfg.fm.pool_size)
    return num, pool


def train(cfg: DictConfig) -> dict:
    run_dir, device = start_recipe(cfg, "fmirl_ppo")  # config checked, seeded, threads, device

    # ---------------------------------------------------------------- data and models
    demos = load_task_demonstrations(cfg).to(device)  # checked against the task's env
    log.info(f"demonstrations {cfg.demos.name}: {demos.shape[0]} transitions, "
          f"{torch.unique(demos['episode']).numel()} episodes ({subset_options(cfg.demos) or 'all'})")
    obs_dim, act_dim = demos["observation"].shape[-1], demos["action"].shape[-1]
    d = cfg.discriminator
    # the discriminator of discriminator.kind, its loss and its reward transform, sharing one network
    parts = components_from_config(cfg, obs_dim, act_dim)
    disc, disc_loss, reward_transform = parts.discriminator.to(device), parts.loss, parts.reward_transform
    disc.fit_normalization(demos["observation"], demos["action"])
    make_train_env = env_factory(cfg, disc.observation_norm(), cfg.env.num_envs, cfg.seed)
    eval_env = env_factory(cfg, disc.observation_norm(), 1, cfg.seed + 10_000)()
    space = eval_env.action_spec.space
    disc.set_action_bounds(space.low.reshape(-1)[:act_dim], space.high.reshape(-1)[:act_dim])
    norm = disc.observation_norm(in_keys=["observation"], out_keys=[NORM_KEY])  # AIRL: expert log π(a|s)
    if cfg.compile:  # the vector field dominates the discriminator's cost
        disc.vector_field = torch.compile(disc.vector_field)

    actor, critic = make_student(
        obs_dim, act_dim, hidden_sizes=tuple(cfg.ppo.hidden_sizes), log_std_init=cfg.ppo.log_std_init,
        observation_key=NORM_KEY,
    )
    reward_norm = (
        DiscountedReturnNormalization(cfg.ppo.gamma, clip=cfg.reward.clip) if cfg.reward.normalize else None
    )
    frames_per_batch = cfg.collector.frames_per_batch
    minibatch = max(1, frames_per_batch // cfg.ppo.num_minibatches)
    num_generated, pool_size = fm_sizes(cfg, minibatch)
    generator = functools.partial(disc.sample, steps=cfg.fm.steps, solver=cfg.fm.solver) if cfg.fm.coeff > 0 else None
    if generator is not None and pool_size:  # one batched ODE solve per iteration instead of one per minibatch
        generator = GeneratedPairPool(generator, pool_size, refresh_fraction=cfg.fm.pool_refresh)
    ppo_loss = FMRegularizedPPOLoss(
        actor, critic, fm_coeff=cfg.fm.coeff, generator=generator, num_generated=num_generated,
        fm_reduction=cfg.fm.reduction, fm_action=cfg.fm.action, clip_epsilon=cfg.ppo.clip_epsilon,
        entropy_coeff=cfg.ppo.entropy_coeff,
        critic_coeff=cfg.ppo.critic_coeff, normalize_advantage=True, loss_critic_type="l2",
    ).to(device)
    ppo_loss.set_keys(observation=NORM_KEY)
    gae = GAE(gamma=cfg.ppo.gamma, lmbda=cfg.ppo.lmbda, value_network=critic, average_gae=False)

    disc_opt = torch.optim.Adam(disc.parameters(), lr=d.lr, betas=tuple(d.adam_betas))
    ppo_opt = torch.optim.Adam(ppo_loss.parameters(), lr=cfg.ppo.lr, eps=cfg.ppo.adam_eps)
    total_frames = cfg.collector.total_frames
    num_batches = math.ceil(total_frames / frames_per_batch)
    buffer = None if cfg.ppo.minibatch_sampler == "slice" else ReplayBuffer(
        storage=LazyTensorStorage(frames_per_batch, device=device), sampler=SamplerWithoutReplacement(),
        batch_size=minibatch,
    )

    # ---------------------------------------------------------------- run directory, resume
    run = TrainingRun(
        cfg, run_dir, script="recipes/fmirl_ppo.py", eval_env=eval_env, policy=actor,
        demo_score=task_demonstration_score(cfg), demo_anchor=DEMO_ANCHOR,
        state={"discriminator": disc, "ppo_loss": ppo_loss, "disc_opt": disc_opt, "ppo_opt": ppo_opt,
               "reward_norm": reward_norm, "reward_stats": reward_transform.logit_stats,
               "pair_pool": generator if isinstance(generator, GeneratedPairPool) else None},
    )
    run.resume()  # weights, RNGs, eval env; run.make_collector restores the train envs and their pending step

    if parts.generative and run.frames == 0 and d.pretrain_steps > 0:  # Eq. 27, c = 1, before the first rollout
        fm_loss = pretrain_teacher(disc, disc_opt, demos, d.pretrain_steps, d.pretrain_batch_size)
        run.history.append({"frames": 0, "iteration": 0, "pretrain/fm_loss": fm_loss})

    def teacher_update(flat: TensorDict) -> dict:
        """Discriminator updates: expert minibatches vs agent minibatches of this batch (AIRL also
        reads log π: the batch's log-probs are the current policy's only before PPO)."""
        return update_discriminator(
            disc_loss, disc_opt, demos, functools.partial(sample_rows, flat), steps=d.updates_per_batch,
            batch_size=d.batch_size, total_loss=run.total_loss, policy=actor, observation_transform=norm,
        )

    def relabel(batch: TensorDict, row: dict) -> TensorDict:
        """The learned reward (+ its diagnostics in ``row``), reward normalization, GAE."""
        with torch.no_grad():
            batch = reward_transform(batch)
            row.update(reward_diagnostics(batch["next", "reward"]))
            if reward_norm is not None:
                batch = reward_norm(batch)
            gae(batch)
        return batch

    # ---------------------------------------------------------------- loop (Algorithm 1)
    # a run killed after its last checkpoint but before its final artefacts resumes straight
    # to writing them (no collector)
    collector = run.make_collector(make_train_env, collector_policy(cfg, actor), device=device)
    apply_speed_settings(cfg)  # cfg.speed's process-wide switches (flush_denormal)
    if hasattr(disc, "configure_speed"):
        disc.configure_speed(cfg.get("speed"), disc_opt)  # cfg.speed's fm_* switches
    fused_ppo = make_ppo_update(cfg, ppo_loss, ppo_opt, run.total_loss)  # cfg.speed's PPO switches (after resume)
    run.start()
    for batch in collector if collector is not None else []:
        batch = batch.to(device)
        row = run.begin_iteration(batch.numel())

        row.update(episode_metrics(batch))  # the env's own reward/success, before relabelling

        # the teacher's update and the relabelling, in the order of cfg.update_order:
        # "authors" (their code): discriminator -> relabel -> PPO; "paper" (Algorithm 1's
        # listing): relabel with the discriminator of the last iteration -> PPO -> discriminator
        flat = batch.reshape(-1)
        if cfg.update_order == "authors":
            row.update(teacher_update(flat))
        batch = relabel(batch, row)

        # 4. PPO epochs with the FM regularizer (fresh generated pairs per minibatch)
        if isinstance(generator, GeneratedPairPool) and float(ppo_loss.fm_coeff) > 0:
            row.update(generator_diagnostics(generator.refresh(), demos))
        if cfg.ppo.anneal_lr:
            for g in ppo_opt.param_groups:
                g["lr"] = cfg.ppo.lr * max(0.0, 1.0 - (run.iteration - 1) / num_batches)
        flat = batch.reshape(-1)
        # the plain path (loss module on tensordict minibatches) or, per cfg.speed, the fused one: the
        # same losses on plain tensors (torchrl_fmirl/training/ppo_update.py)
        row.update(ppo_epochs(ppo_loss, ppo_opt, flat, epochs=cfg.ppo.epochs, minibatch=minibatch,
                              max_grad_norm=cfg.ppo.max_grad_norm, total_loss=run.total_loss, buffer=buffer,
                              fused=fused_ppo))
        row["train/lr"] = ppo_opt.param_groups[0]["lr"]
        if cfg.update_order == "paper":  # Algorithm 1: the teacher learns after the student
            row.update(teacher_update(flat))
        collector.update_policy_weights_()  # workers (process/Ray backends) get the new student

        run.end_iteration(row, show={"D_exp": "disc/d_expert", "D_agent": "disc/d_agent"})

    # ---------------------------------------------------------------- final artefacts
    norm = disc.observation_norm()  # the expert statistics the student was trained behind
    student = DeployedPolicy(
        student_mean_network(actor), norm.loc, norm.scale,
        space.low.reshape(-1)[:act_dim], space.high.reshape(-1)[:act_dim],
    ).cpu()
    return run.finish(f"{cfg.algorithm} (PPO) on {cfg.task.name}", student=student)


main = hydra.main(config_path="config", config_name="fmirl_ppo", version_base="1.3")(recipe_job(train))
cli = functools.partial(recipe_cli, main, "fmirl_ppo")  # `fmirl-ppo`: --resume RUN_DIR rewritten, then Hydra

if __name__ == "__main__":
    cli()
