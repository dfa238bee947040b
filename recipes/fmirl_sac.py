"""FM-IRL with an off-policy SAC student, from demonstrations only: the same discriminator,
reward transform and FM regularizer as recipes/fmirl_ppo.py, in a replay-buffer loop.

    python recipes/fmirl_sac.py task=hopper                         # FM-IRL-SAC on Hopper
    python recipes/fmirl_sac.py collector.total_frames=20000 fm.coeff=0 seed=1
    python recipes/fmirl_sac.py method=gail                          # off-policy GAIL (DAC-like)
    python recipes/fmirl_sac.py --resume runs/fmirl_sac/hopper/<run>
    python recipes/fmirl_sac.py --resume runs/fmirl_sac/hopper/<run> --allow-empty-buffer  # its buffer was lost
    fmirl-sac task=hopper                                            # installed: the same, as a command

Each iteration: collect ``collector.frames_per_batch`` frames with the student → append them
(env reward and all) to the replay buffer → ``discriminator.updates_per_batch`` discriminator
steps on expert minibatches vs replay minibatches → ``sac.utd × frames`` SAC steps on replay
minibatches, each RELABELLED BY THE BUFFER'S TRANSFORM (``FMRewardTransform`` with the current
discriminator) at sampling time, the actor paying β‖μ_π(s_G) − a_G‖² on generated pairs
(``FMRegularizedSACLoss``, pairs from a pool regenerated each iteration) → log, evaluate,
checkpoint (the replay buffer is saved first, beside checkpoint.pt, as a tensordict memmap
``replay_buffer.frames-<F>.<id>/`` that the checkpoint names: ``TrainingRun(replay_buffer=...)``).

``--resume`` refills the buffer from the one saved with the checkpoint it loads (``checkpoint.pt``,
or ``checkpoint.prev.pt`` when the newest is unusable), so a run killed at any moment continues as
the uninterrupted one. If that buffer is missing the resume stops with an error naming the
folder; ``--allow-empty-buffer`` continues with an empty buffer instead (the run then differs).

Config: recipes/config/fmirl_sac.yaml = the PPO recipe's config (task/profile/method groups,
discriminator, reward, fm, eval, logger sections) with the ``sac`` student section instead of ``ppo``.
The run directory has the same layout as fmirl_ppo.py's.
"""
from __future__ import annotations

import functools

import hydra
import torch
from omegaconf import DictConfig
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import SoftUpdate

from torchrl_fmirl import components_from_config
from torchrl_fmirl.experts.rl import TanhMeanNetwork, make_sac_actor, make_sac_qvalue
from torchrl_fmirl.objectives import FMRegularizedSACLoss, GeneratedPairPool
from torchrl_fmirl.training import DeployedPolicy
from torchrl_fmirl.training.cli import recipe_cli
from torchrl_fmirl.training.resume import recipe_job
from torchrl_fmirl.training.run import TrainingRun, start_recipe
from torchrl_fmirl.training.steps import episode_metrics, pretrain_teacher, update_discriminator
from torchrl_fmirl.training.task import (
    DEMO_ANCHOR,
    NORM_KEY,
    env_factory,
    load_task_demonstrations,
    task_demonstration_score,
)

# what the buffer keeps of each transition (the reward is recomputed at sampling time)
KEEP = (NORM_KEY, "observation", "action", "action_log_prob", ("next", NORM_KEY), ("next", "observation"),
        ("next", "reward"), ("next", "done"), ("next", "terminated"))


def train(cfg: DictConfig) -> dict:
    run_dir, device = start_recipe(cfg, "fmirl_sac")  # config checked, seeded, threads, device
    s, d = cfg.sac, cfg.discriminator

    # ---------------------------------------------------------------- data and models
    demos = load_task_demonstrations(cfg).to(device)  # checked against the task's env: dims, action bounds
    obs_dim, act_dim = demos["observation"].shape[-1], demos["action"].shape[-1]
    parts = components_from_config(cfg, obs_dim, act_dim, gamma=s.gamma)  # AIRL discounts with the student's γ
    disc, disc_loss, reward_transform = parts.discriminator.to(device), parts.loss, parts.reward_transform
    disc.fit_normalization(demos["observation"], demos["action"])
    make_train_env = env_factory(cfg, disc.observation_norm(), cfg.env.num_envs, cfg.seed)
    eval_env = env_factory(cfg, disc.observation_norm(), 1, cfg.seed + 10_000)()
    space = eval_env.action_spec.space
    low, high = space.low.reshape(-1)[:act_dim], space.high.reshape(-1)[:act_dim]
    disc.set_action_bounds(low, high)
    norm = disc.observation_norm(in_keys=["observation"], out_keys=[NORM_KEY])  # for AIRL's expert log-probs

    actor = make_sac_actor(obs_dim, act_dim, tuple(s.hidden_sizes), low.tolist(), high.tolist(),
                           observation_key=NORM_KEY)
    qvalue = make_sac_qvalue(obs_dim, act_dim, tuple(s.hidden_sizes), observation_key=NORM_KEY)
    generator = None
    if cfg.fm.coeff > 0:  # pairs from a pool regenerated once per iteration (one batched ODE solve)
        generator = GeneratedPairPool(functools.partial(disc.sample, steps=cfg.fm.steps, solver=cfg.fm.solver),
                                      cfg.fm.pool_size or s.batch_size * 16, refresh_fraction=cfg.fm.pool_refresh)
    sac_loss = FMRegularizedSACLoss(
        actor, qvalue, fm_coeff=cfg.fm.coeff, generator=generator, num_generated=s.batch_size,
        fm_reduction=cfg.fm.reduction, fm_action=cfg.fm.action, num_qvalue_nets=2, loss_function="l2",
        alpha_init=s.alpha_init,
        delay_actor=False, delay_qvalue=True, action_spec=eval_env.action_spec, deactivate_vmap=True,
    ).to(device)
    sac_loss.set_keys(observation=NORM_KEY)
    sac_loss.make_value_estimator(gamma=s.gamma)
    target_updater = SoftUpdate(sac_loss, tau=s.tau)
    sac_opt = torch.optim.Adam(sac_loss.parameters(), lr=s.lr)
    disc_opt = torch.optim.Adam(disc.parameters(), lr=d.lr, betas=tuple(d.adam_betas))
    # the buffer's transform relabels every sampled batch with the CURRENT discriminator
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(s.buffer_size, device=device),
                                    batch_size=s.batch_size, transform=reward_transform)

    # ---------------------------------------------------------------- run directory, resume
    run = TrainingRun(
        cfg, run_dir, script="recipes/fmirl_sac.py", eval_env=eval_env, policy=actor,
        demo_score=task_demonstration_score(cfg), demo_anchor=DEMO_ANCHOR,
        state={"discriminator": disc, "sac_loss": sac_loss, "disc_opt": disc_opt, "sac_opt": sac_opt,
               "reward_stats": parts.reward_transform.logit_stats, "pair_pool": generator},
        replay_buffer=buffer,  # saved with each checkpoint as its pair (pickle-free memmap)
    )
    # the weights, RNGs, eval env and the buffer saved with the loaded checkpoint (a folder holding
    # prefetch.pkl, transform.t or non-tensor leaves is refused); run.make_collector restores the
    # train envs and their pending step
    run.resume()

    if parts.generative and run.frames == 0 and d.pretrain_steps > 0:  # Eq. 27, c = 1, before the first rollout
        fm_loss = pretrain_teacher(disc, disc_opt, demos, d.pretrain_steps, d.pretrain_batch_size)
        run.history.append({"frames": 0, "iteration": 0, "pretrain/fm_loss": fm_loss})

    # ---------------------------------------------------------------- loop
    collector = run.make_collector(make_train_env, actor, device=device,
        init_random_frames=max(0, s.init_random_frames - run.frames))  # the rest of them on resume
    run.start()
    warmup = max(s.batch_size, s.init_random_frames)
    for batch in collector if collector is not None else []:
        batch = batch.to(device)
        row = run.begin_iteration(batch.numel())
        row.update(episode_metrics(batch))  # the env's own reward/success, before relabelling
        buffer.extend(batch.reshape(-1).select(*KEEP, strict=False))

        if len(buffer) >= warmup:
            # 1. discriminator: expert minibatches vs replay minibatches (raw, not relabelled)
            row.update(update_discriminator(
                disc_loss, disc_opt, demos, lambda n: buffer.storage[torch.randint(len(buffer), (n,))],
                steps=d.updates_per_batch, batch_size=d.batch_size, total_loss=run.total_loss,
                policy=actor, observation_transform=norm,
            ))
            if generator is not None:
                generator.refresh()
            # 2. SAC steps on relabelled replay minibatches, actor + FM regularizer
            sums, n = {}, int(round(s.utd * batch.numel()))
            for _ in range(n):
                sample = buffer.sample()  # ("next", "reward") = r(s, a) of the current discriminator
                out = sac_loss(sample)
                loss = run.total_loss(out, "sac")
                sac_opt.zero_grad(set_to_none=True)
                loss.backward()
                sac_opt.step()
                target_updater.step()
                for k in ("loss_actor", "loss_qvalue", "loss_alpha", "loss_fm_regularization", "alpha", "entropy"):
                    sums[k] = sums.get(k, 0.0) + float(out[k].detach())
                reward_mean = float(sample["next", "reward"].mean())
                sums["learned_reward_mean"] = sums.get("learned_reward_mean", 0.0) + reward_mean
            row.update({f"train/{k}": v / max(1, n) for k, v in sums.items()})
        collector.update_policy_weights_()
        run.end_iteration(row)  # the checkpoint when due, with the buffer as its pair

    norm = disc.observation_norm()
    student = DeployedPolicy(TanhMeanNetwork(actor), norm.loc, norm.scale, low, high).cpu()
    return run.finish(f"{cfg.algorithm} (SAC) on {cfg.task.name}", student=student)


main = hydra.main(config_path="config", config_name="fmirl_sac", version_base="1.3")(recipe_job(train))
cli = functools.partial(recipe_cli, main, "fmirl_sac")  # `fmirl-sac`: --resume RUN_DIR rewritten, then Hydra

if __name__ == "__main__":
    cli()
