"""Behaviour-cloning baselines of the paper (Appendix G): FP and DP, from demonstrations only.

    python recipes/bc.py policy=fp                     # flow-matching policy on the default's 200 Hopper pairs
    python recipes/bc.py policy=dp dp.schedule=linear  # diffusion policy (DDPM ε-prediction)
    python recipes/bc.py policy=fp task=fetch_pick train.steps=50000 seed=1 logger.backend=wandb
    fmirl-bc policy=fp                                 # installed: the same, as a command

Loop: sample a minibatch of expert (observation, action) → FlowMatchingBCLoss / DDPMBCLoss
(`loss_bc`) → Adam step (`BCUpdate`: plain or, per the `speed` section, on plain tensors and
compiled); every `eval.interval_steps` (and at the end) evaluate the policy with
`evaluate_policy` on `make_env(task, **env.knobs)`. Observations are normalized inside the policy with the
expert statistics; actions are clipped to the env bounds. No env interaction is used for
training (the paper's curves for DP/FP are horizontal lines).

The run directory gets the resolved config (hydra/config.yaml), CSV/wandb logs, checkpoint.pt
(atomic, pickle-free; rerunning with the same hydra.run.dir resumes), metrics.json and
policy.pt2 (`torch.export.load(path).module()(raw_obs) -> action`, the deterministic policy:
initial noise fixed to zeros).
"""
from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from torchrl_fmirl.baselines import make_bc_loss, make_bc_policy
from torchrl_fmirl.data import load_demonstrations, subset_options
from torchrl_fmirl.envs import make_env
from torchrl_fmirl.training import (
    evaluate_policy,
    export_student,
    make_logger,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from torchrl_fmirl.training.atomic_files import backup_path, write_bytes_atomic
from torchrl_fmirl.training.bc_update import make_bc_update
from torchrl_fmirl.training.checkpoint import load_checkpoint_with_fallback
from torchrl_fmirl.training.cli import recipe_help, reproducing_command
from torchrl_fmirl.training.guard import non_finite_entries
from torchrl_fmirl.training.loggers import (
    RowLogger,
    close_logger,
    log_run_artifacts,
    logger_options,
    truncate_csv_logs,
)
from torchrl_fmirl.training.resume import recipe_job
from torchrl_fmirl.training.run import start_recipe
from torchrl_fmirl.training.run_dir import acquire_run_lock
from torchrl_fmirl.training.task import (
    DEMO_ANCHOR,
    env_change_refusal,
    run_env_settings,
    task_demonstration_record,
    task_demonstration_score,
    task_knobs,
)

log = logging.getLogger("torchrl_fmirl")  # the run log (Hydra: <run_dir>/<recipe>.log) and the console


def build_policy(cfg: DictConfig, obs_dim: int, act_dim: int, low, high):
    net = dict(hidden_dim=cfg.network.hidden_dim, num_layers=cfg.network.num_layers,
               num_time_frequencies=cfg.network.num_time_frequencies, time_embedding=cfg.network.time_embedding)
    if cfg.policy == "fp":
        return make_bc_policy("fp", obs_dim, act_dim, low=low, high=high, steps=cfg.fp.steps, **net)
    return make_bc_policy("dp", obs_dim, act_dim, low=low, high=high, num_steps=cfg.dp.num_steps,
                          schedule=cfg.dp.schedule, clip_sample=cfg.dp.clip_sample, **net)


def train(cfg: DictConfig) -> dict:
    run_dir, _ = start_recipe(cfg, "bc")  # config checked, seeded, threads

    knobs = task_knobs(cfg)
    probe = make_env(cfg.task.name, **knobs)
    # checked against the task's env (dims, dtypes, actions inside the action space) first
    demos = load_demonstrations(cfg.demos.name, env=probe, **subset_options(cfg.demos)).select("observation", "action")
    space = probe.action_spec.space
    probe.close()
    eval_env = make_env(cfg.task.name, num_envs=cfg.eval.num_envs, seed=cfg.seed + 10_000, **knobs)
    obs_dim, act_dim = demos["observation"].shape[-1], demos["action"].shape[-1]
    low, high = space.low.reshape(-1)[:act_dim], space.high.reshape(-1)[:act_dim]

    policy = build_policy(cfg, obs_dim, act_dim, low, high)
    policy.module.fit_normalization(demos["observation"])  # expert statistics
    policy.module.fast_inference = bool(OmegaConf.select(cfg, "speed.inference_kernels", default=False))
    loss_fn = make_bc_loss(policy)
    opt = torch.optim.Adam(loss_fn.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    total = int(cfg.train.steps)

    def lr_at(step: int) -> float:
        if cfg.train.lr_schedule == "constant":
            return cfg.train.lr
        if cfg.train.lr_schedule == "linear":  # the authors' FP and DP: linear decay to 0
            return cfg.train.lr * (1 - min(step, total) / total)
        return cfg.train.lr * 0.5 * (1 + math.cos(math.pi * min(step, total) / total))

    step, history, train_s, eval_s = 0, [], 0.0, 0.0
    ckpt_path = run_dir / "checkpoint.pt"
    env_record = run_env_settings(cfg)  # checkpointed: a resume with an env built differently is refused
    try:  # one process per run directory (rerunning the same hydra.run.dir resumes it)
        acquire_run_lock(run_dir)
    except RuntimeError as err:
        raise SystemExit(str(err)) from None
    if (ckpt_path.exists() or backup_path(ckpt_path).exists()) and cfg.resume == "never":
        raise SystemExit(f"{run_dir} already holds a run (checkpoint.pt); rerun with resume=auto to continue it, "
                         "or choose another hydra.run.dir")
    if ckpt_path.exists() or backup_path(ckpt_path).exists():
        # the newest checkpoint, or its backup if the newest is corrupt (a warning names both)
        ckpt, used = load_checkpoint_with_fallback(
            ckpt_path, required=("policy", "optimizer", "step", "history", "train_s", "eval_s", "rng"),
            set_aside_unusable=True)
        if ckpt.get("policy_kind", cfg.policy) != cfg.policy:
            raise SystemExit(f"{used} is a policy={ckpt['policy_kind']} run; "
                             f"rerun it with policy={ckpt['policy_kind']} "
                             "or choose another hydra.run.dir")
        refusal = env_change_refusal(f"rerunning {run_dir}", ckpt.get("env"), env_record)
        if refusal:
            raise SystemExit(refusal)
        policy.load_state_dict(ckpt["policy"])
        hyper = [{k: v for k, v in g.items() if k != "params"} for g in opt.param_groups]
        opt.load_state_dict(ckpt["optimizer"])
        for group, h in zip(opt.param_groups, hyper):  # the config's lr / weight decay, not the saved ones
            group.update(h)
        step, history, train_s, eval_s = ckpt["step"], ckpt["history"], ckpt["train_s"], ckpt["eval_s"]
        set_rng_state(ckpt["rng"])
        dropped = truncate_csv_logs(run_dir, step)
        log.info(f"resumed {run_dir} at step {step} from {used.name}"
              + (f"; dropped {dropped} CSV row(s) logged after that checkpoint" if dropped else ""))
        if step >= total:
            raise SystemExit(f"{run_dir} is already complete ({step} steps)")

    def checkpoint() -> None:
        state = {"policy": policy.state_dict(), "optimizer": opt.state_dict(), "step": step,
                 "history": history, "train_s": train_s, "eval_s": eval_s, "rng": rng_state(),
                 "policy_kind": cfg.policy, "env": env_record}
        bad = non_finite_entries({"policy": state["policy"], "optimizer": state["optimizer"]})
        if bad:  # never written over the last good checkpoint
            raise FloatingPointError(f"step {step}: the state holds NaN ({', '.join(bad[:5])}); "
                                     f"{ckpt_path} (the last good checkpoint) was not written over")
        save_checkpoint(state, ckpt_path)

    logger = make_logger(cfg.logger.backend, run_dir, cfg.logger.exp_name, cfg.logger.project,
                         OmegaConf.to_container(cfg, resolve=True), **logger_options(cfg))
    rows = RowLogger(logger, cfg.logger.backend, run_dir)  # a resumed run does not resend wandb/tensorboard rows
    metric = cfg.task.metric
    demo_score = task_demonstration_score(cfg)

    def run_eval(episodes: int) -> dict:
        nonlocal eval_s
        t0 = time.time()
        res = evaluate_policy(eval_env, policy, episodes, max_steps=cfg.task.max_episode_steps,
                              deterministic=cfg.eval.deterministic)
        eval_s += time.time() - t0
        return {f"eval/{k}": v for k, v in res.items()}

    # the plain path (loss module on TensorDict minibatches) or, per cfg.speed, the fast one: the same
    # rows, draws and loss on plain tensors (torchrl_fmirl/training/bc_update.py)
    update = make_bc_update(cfg, loss_fn, opt, demos)
    bar = tqdm(total=total, initial=step, unit="steps", dynamic_ncols=True, disable=None)
    log_every = max(1, min(200, cfg.eval.interval_steps))
    loss_sum, loss_count, last_eval = 0.0, 0, float("nan")
    t_start = time.time()
    while step < total:
        for g in opt.param_groups:
            g["lr"] = lr_at(step)
        loss = update.loss()
        if not torch.isfinite(loss):  # the last good checkpoint is kept as it is
            where = ((f"the last good checkpoint {ckpt_path} was not written over; rerun the same hydra.run.dir "
                      "to resume from it after fixing the cause") if ckpt_path.exists()
                     else "no checkpoint was written yet")
            raise FloatingPointError(f"loss_bc = {float(loss.detach())} at step {step}; {where}")
        update.apply(loss)
        step += 1
        loss_sum, loss_count = loss_sum + float(loss.detach()), loss_count + 1
        bar.update(1)
        is_eval = step % cfg.eval.interval_steps == 0 or step == total
        if step % log_every == 0 or is_eval:
            train_s += time.time() - t_start
            row = {"step": step, "train/loss_bc": loss_sum / loss_count, "train/lr": opt.param_groups[0]["lr"]}
            loss_sum, loss_count = 0.0, 0
            if is_eval:
                row.update(run_eval(cfg.eval.episodes if step < total else cfg.eval.final_episodes))
                last_eval = row[f"eval/{metric}_mean"]
            row.update({"time/train_s": train_s, "time/eval_s": eval_s})
            history.append(row)
            rows.log({k: v for k, v in row.items() if k != "step"}, step=step)
            bar.set_postfix({"loss_bc": f"{row['train/loss_bc']:.4f}", f"eval_{metric}": f"{last_eval:.3g}"})
            if step % cfg.checkpoint.interval_steps == 0 or step == total:
                checkpoint()
            t_start = time.time()
    bar.close()

    final = {k: v for k, v in history[-1].items() if k.startswith("eval/")}
    final["episodes"] = cfg.eval.final_episodes
    if cfg.export:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            export_student(policy.module, run_dir / "policy.pt2")
    summary = {
        "policy": cfg.policy, "task": cfg.task.name, "seed": cfg.seed, "steps": step, "metric": metric,
        "deterministic_eval": bool(cfg.eval.deterministic), "final": final, "demo_score": demo_score,
        "demo_anchor": DEMO_ANCHOR, "demos": task_demonstration_record(cfg),
        "train_minutes": train_s / 60, "eval_minutes": eval_s / 60,
        "command": reproducing_command("recipes/bc.py"), "env": env_record,
    }
    write_bytes_atomic(run_dir / "metrics.json",
                       json.dumps({"summary": summary, "history": history}, indent=1).encode())
    log_run_artifacts(logger, f"{cfg.logger.exp_name}-policy", [run_dir / "policy.pt2", run_dir / "metrics.json"])
    close_logger(logger)  # the last rows flushed (tensorboard, wandb) before the process or the next sweep job goes on
    mode = "deterministic, zero initial noise" if cfg.eval.deterministic else "sampled"
    log.info(f"final eval ({cfg.eval.final_episodes} episodes, {cfg.policy.upper()} {mode}): "
          f"{metric} = {final.get(f'eval/{metric}_mean', float('nan')):.3f} ± "
          f"{final.get(f'eval/{metric}_std', float('nan')):.3f}; "
          + (f"return = {final.get('eval/return_mean', float('nan')):.2f}; " if metric != "return" else "")
          + f"demonstrations: {'n/a' if demo_score is None else f'{demo_score:.4g}'}; "
          f"training {train_s / 60:.1f} min, evaluation {eval_s / 60:.1f} min")
    log.info(f"run directory: {run_dir}")
    return summary


main = hydra.main(config_path="config", config_name="bc", version_base="1.3")(recipe_job(train))


def cli() -> None:
    """The ``fmirl-bc`` command (``python recipes/bc.py`` from a checkout)."""
    os.environ.setdefault("WANDB_SILENT", "true")
    if any(a in ("--help", "-h") for a in sys.argv[1:]):  # only this recipe's groups, not every recipe's
        print(recipe_help("bc", Path(__file__).resolve().parent / "config", sys.argv[1:], usage=(
            "fmirl-bc (python recipes/bc.py) [KEY=VALUE ...]\n\n"
            "  rerunning with the same hydra.run.dir resumes that run from its last good checkpoint\n")))
        return
    main()


if __name__ == "__main__":
    cli()
