"""Behaviour-cloning baselines of the paper (Appendix G): FP and DP, from demonstrations only.

    python recipes/bc.py policy=fp                     # flow-matching policy on the default's 200 Hopper pairs
    python recipes/bc.py policy=dp dp.schedule=linear  # diffusion policy (DDPM ε-prediction)
    python recipes/bc.py policy=fp task=fetch_pick train.steps=50000 seed=1 logger.backend=wandb
    python recipes/bc.py --resume runs/bc/fp/<task>/<run>   # continue a killed run from its last good checkpoint
    fmirl-bc policy=fp                                 # installed: the same, as a command

Loop: sample a minibatch of expert (observation, action) → FlowMatchingBCLoss / DDPMBCLoss
(`loss_bc`) → Adam step (`BCUpdate`: plain or, per the `speed` section, on plain tensors and
compiled); every `eval.interval_steps` (and at the end) evaluate the policy with
`evaluate_policy` on `make_env(task, **env.knobs)`. Observations are normalized inside the policy with the
expert statistics; actions are clipped to the env bounds. No env interaction is used for
training (the paper's curves for DP/FP are horizontal lines).

The run directory is the RL recipes' (`TrainingRun`, counted in gradient steps: `count=STEPS`): the
resolved config (hydra/config.yaml), CSV/wandb logs, checkpoint.pt (atomic, pickle-free, the previous
one kept as checkpoint.prev.pt; a NaN loss never writes over them), metrics.json and policy.pt2
(`torch.export.load(path).module()(raw_obs) -> action`, the deterministic policy: initial noise fixed to
zeros). A directory holding a run is refused unless it is continued: `--resume RUN_DIR`, or `resume=auto`
(a sweep's rerun, which also skips the finished jobs).
"""
from __future__ import annotations

import functools
import math

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_fmirl.baselines import make_bc_loss, make_bc_policy
from torchrl_fmirl.data import load_demonstrations, subset_options
from torchrl_fmirl.envs import make_env
from torchrl_fmirl.training.bc_update import make_bc_update
from torchrl_fmirl.training.cli import recipe_cli
from torchrl_fmirl.training.counting import STEPS
from torchrl_fmirl.training.resume import recipe_job
from torchrl_fmirl.training.run import TrainingRun, start_recipe
from torchrl_fmirl.training.task import DEMO_ANCHOR, task_demonstration_score, task_knobs


def make_policy(cfg: DictConfig, obs_dim: int, act_dim: int, low, high):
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

    policy = make_policy(cfg, obs_dim, act_dim, low, high)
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

    run = TrainingRun(cfg, run_dir, script="recipes/bc.py", state={"policy": policy, "optimizer": opt},
                      eval_env=eval_env, policy=policy, demo_score=task_demonstration_score(cfg),
                      demo_anchor=DEMO_ANCHOR, count=STEPS)
    run.resume()  # the weights, optimizer state and RNGs of the last good checkpoint (--resume / resume=auto)

    # the plain path (loss module on TensorDict minibatches) or, per cfg.speed, the fast one: the same
    # rows, draws and loss on plain tensors (torchrl_fmirl/training/bc_update.py)
    update = make_bc_update(cfg, loss_fn, opt, demos)
    run.start()
    log_every, interval = max(1, min(200, cfg.eval.interval_steps)), cfg.eval.interval_steps
    while not run.done:
        first = run.counter
        # one row every log_every steps, at every evaluation and at the end
        last = min((first // log_every + 1) * log_every, (first // interval + 1) * interval, total)
        row = run.begin_iteration(last - first)
        loss_sum = 0.0
        for step in range(first, last):
            for g in opt.param_groups:
                g["lr"] = lr_at(step)
            loss = update.loss()
            run.check_finite(loss, "loss_bc", at=step)  # the last good checkpoint is kept as it is
            update.apply(loss)
            loss_sum += float(loss.detach())
        row.update({"train/loss_bc": loss_sum / (last - first), "train/lr": opt.param_groups[0]["lr"]})
        run.end_iteration(row, show={"loss_bc": "train/loss_bc"})  # evaluated and checkpointed when due

    with set_exploration_type(ExplorationType.DETERMINISTIC):  # policy.pt2: the zero-noise policy
        return run.finish(f"{cfg.policy.upper()} on {cfg.task.name}", student=policy.module if cfg.export else None,
                          extra_summary={"policy": cfg.policy, "deterministic_eval": bool(cfg.eval.deterministic)},
                          student_name="policy", formats=(".pt2",))


main = hydra.main(config_path="config", config_name="bc", version_base="1.3")(recipe_job(train))
cli = functools.partial(recipe_cli, main, "bc")  # `fmirl-bc`: --resume RUN_DIR rewritten, then Hydra

if __name__ == "__main__":
    cli()
