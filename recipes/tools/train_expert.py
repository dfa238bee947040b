"""Train an RL expert on a task's TRUE reward with SAC (torchrl parts), export its actor.

Example (the shipped Hopper expert; see docs/experts.md for the exact command used)::

    python recipes/tools/train_expert.py --task hopper --algo sac --total-frames 500000 --seed 0 \
        --output runs/hopper_sac --export-dir torchrl_fmirl/experts/checkpoints

Pieces: ``Collector`` (single env, ``frames_per_batch`` steps per iteration, uniform
random actions for the first ``--init-random-frames``), ``TensorDictReplayBuffer`` on a
``LazyTensorStorage``, ``SACLoss`` (two Q-nets, learned temperature, target entropy
``-action_dim``), ``SoftUpdate`` (tau 0.005), one Adam step per collected frame
(``--utd``), a ``TanhNormal`` actor from :func:`torchrl_fmirl.experts.rl.make_sac_actor`.
The update runs hand-fused by default (``--fast-update``: :class:`~torchrl_fmirl.experts.rl.FastSACUpdate`,
the same losses, Adam step and target update as ``SACLoss`` + autograd at about half the cost;
``--no-fast-update`` for the torchrl path; ``--compile-update``, the default, ``torch.compile``s it, eager
where it cannot compile); the
switch changes neither the checkpoints nor the exported actors, so ``--resume`` works across it.

Outputs in ``--output``: ``train.log`` (progress), ``checkpoint.pt`` (full state, atomic,
every ``--ckpt-every`` frames, the previous one kept as ``checkpoint.prev.pt``; ``--resume``
continues from the newest usable one), ``replay_buffer.frames-<F>.<id>/`` (the replay buffer as a
tensordict memmap, saved right before each checkpoint as its pair unless ``--no-save-buffer``; the
buffers of ``checkpoint.pt`` and ``checkpoint.prev.pt`` are kept). ``--resume`` refills the buffer
from the one saved with the checkpoint it loads, never another one's; a checkpoint saved without a
buffer (``--no-save-buffer``, or the shipped state of an older version) resumes with an empty one,
and a checkpoint whose buffer is missing stops the resume with an error naming the folder unless
``--allow-empty-buffer``.
``eval.json`` (frames -> deterministic-policy mean return over ``--eval-episodes``) and its plot
``learning_curve.png``,
``<task>_sac.pt`` + ``<task>_sac.json`` (the actor with the best evaluation; with
``--export-dir`` copied there too), ``snapshots/<task>_sac_<frames>.pt`` + ``.json`` (the actor
at every evaluation, for sub-optimal experts at chosen return levels), ``metrics.json`` (at the end: the summary in
the recipes' layout, ``final`` the last evaluation, with ``best`` and ``stopped_by``, and the evaluations as history
rows ``eval/<metric>_mean``). Training stops at ``--total-frames`` or after ``--max-minutes`` of wall time, whichever
comes first.

``--output`` is a run directory as the recipes' (:mod:`torchrl_fmirl.training.run_dir`): held by one process
(``.lock``; a second one on it stops naming the holder's pid), and one that holds a run (``checkpoint.pt``,
``checkpoint.prev.pt`` or ``metrics.json``) is only continued, with ``--resume``: a fresh run there stops. A state
holding NaN is never checkpointed over the last good pair (the recipes' NaN guard).
"""
from __future__ import annotations

import argparse
import json
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_fmirl.envs import TASKS, env_settings, make_env, parse_knobs
from torchrl_fmirl.experts.rl import make_expert_sac, make_sac_actor, make_sac_qvalue, sac_step
from torchrl_fmirl.training import (
    evaluate_policy,
    find_paired_replay_buffer,
    load_checkpoint_with_fallback,
    load_replay_buffer,
    plot_learning_curve,
    rng_state,
    save_checkpoint,
    save_checkpoint_and_replay_buffer,
    set_rng_state,
)
from torchrl_fmirl.training.checkpoint import REPLAY_BUFFER_KEY
from torchrl_fmirl.training.guard import NonFiniteLossError, non_finite_entries
from torchrl_fmirl.training.run_dir import claim_run_dir, holds_a_checkpoint, release_run_lock
from torchrl_fmirl.training.run_end import write_metrics

_KEEP = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
         ("next", "terminated"))



def eval_metric(history: list[dict]) -> str:
    """``success`` where the task's evaluations have a success rate, ``return`` otherwise."""
    return "success" if history and "success_mean" in history[-1] else "return"


def metrics_row(h: dict) -> dict:
    """An ``eval.json`` row (``frames``, ``return_mean``, ``return_std``[, ``success_mean``], ``minutes``)
    in the recipes' history layout (``frames``, ``eval/<metric>_mean``, ``time/elapsed_s``), as
    ``metrics.json`` and the learning curve read it."""
    return {"frames": h["frames"], **{f"eval/{k}": h[k] for k in ("return_mean", "return_std", "success_mean")
                                      if k in h},
            **({"time/elapsed_s": round(h["minutes"] * 60, 1)} if "minutes" in h else {})}


def plot_eval_history(history: list[dict], path: Path, title: str = "") -> Path | None:
    """``learning_curve.png`` of a training's ``eval.json`` rows (``frames``, ``return_mean`` ±
    ``return_std``, and ``success_mean`` where the task has one: then the success rate is drawn)."""
    metric = eval_metric(history)
    rows = [{k: v for k, v in metrics_row(h).items() if metric == "return" or k != "eval/return_std"}
            for h in history if f"{metric}_mean" in h]
    return plot_learning_curve(rows, path, metric, title=title, label="SAC actor (deterministic)")


def run_summary(args: argparse.Namespace, command: str, env: dict, history: list[dict], best: dict, frames: int,
                updates: int, stopped: str) -> dict:
    """``metrics.json``'s summary of a training, in the layout of the recipes' frame-counted runs
    (:func:`torchrl_fmirl.training.run_end.run_summary`: ``algorithm``, ``task``, ``seed``, ``frames``,
    ``metric``, ``final`` (the last evaluation's ``eval/*`` entries), ``minutes``, ``command``, ``env``),
    plus the expert's own: ``updates``, ``stopped_by`` (``frames`` / ``time``) and ``best`` (the
    exported actor's evaluation)."""
    final = {k: v for k, v in metrics_row(history[-1]).items() if k.startswith("eval/")} if history else {}
    return {"algorithm": args.algo, "task": args.task, "seed": args.seed, "frames": frames,
            "metric": eval_metric(history), "final": final,
            "minutes": history[-1].get("minutes", 0.0) if history else 0.0, "command": command, "env": env,
            "updates": updates, "stopped_by": stopped,
            # no evaluation yet: no best (its -inf start is not JSON)
            "best": {k: best[k] for k in ("frames", "return", "std", "success") if k in best} if history else None}


def better(success: float | None, ret: float, best: dict) -> bool:
    """Whether an evaluation beats the best so far: on tasks with a success flag by success
    rate first (a goal task's return, minus the distance, favours fast failures less than
    success does), then by return."""
    if success is not None:
        prev = best.get("success")
        return (success, ret) > (-1.0 if prev is None else prev, best["return"])
    return ret > best["return"]


def load_networks(loss: torch.nn.Module, checkpoint: str) -> dict:
    """Loads the SAC loss's networks and temperature (actor, Q-nets, their targets, ``log_alpha``)
    from a ``train_expert.py`` checkpoint into ``loss``; returns ``{"checkpoint", "frames"}``.
    Raises ``SystemExit`` naming the file when it does not load or its networks do not fit."""
    state, used = load_checkpoint_with_fallback(checkpoint, required=("loss", "frames"))
    try:
        loss.load_state_dict(state["loss"])
    except RuntimeError as err:  # other sizes or keys: another task or --hidden
        raise SystemExit(f"--init-from {used}: its networks do not fit this run's ({err})") from None
    return {"checkpoint": str(used), "frames": int(state["frames"])}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="hopper", choices=sorted(TASKS))
    p.add_argument("--algo", default="sac", choices=["sac"])
    p.add_argument("--total-frames", type=int, default=500_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--knob", action="append", default=[], metavar="KEY=VALUE",
                   help="env knob for make_env, repeatable (e.g. progress_reward=20 for antgoal); the exported "
                        "expert's JSON records the command")
    p.add_argument("--output", required=True, help="run directory")
    p.add_argument("--export-dir", default=None, help="also copy <task>_sac.pt/.json here")
    p.add_argument("--frames-per-batch", type=int, default=1000)
    p.add_argument("--init-random-frames", type=int, default=5000,
                   help="no update until the buffer holds this many transitions (and --batch-size); from scratch "
                        "they are uniform random actions, on a --resume whose buffer starts empty the loaded "
                        "policy's own, so that the first updates do not overfit a few thousand transitions")
    p.add_argument("--utd", type=float, default=1.0, help="gradient updates per collected frame")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--buffer-size", type=int, default=1_000_000,
                   help="replay capacity, at most --total-frames (on --resume with a saved buffer: its capacity)")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--tau", type=float, default=0.005)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--eval-every", type=int, default=25_000)
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--ckpt-every", type=int, default=50_000)
    p.add_argument("--max-minutes", type=float, default=None, help="wall-time limit")
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    p.add_argument("--fast-update", action=argparse.BooleanOptionalAction, default=True,
                   help="hand-fused SAC update (same losses and update as torchrl's SACLoss path, about half "
                        "the cost; benchmarks/sac_update.py); --no-fast-update: SACLoss forward + autograd")
    p.add_argument("--compile-update", action=argparse.BooleanOptionalAction, default=True,
                   help="torch.compile the fast update's gradient computation (~10%% faster on CPU, 5-30 s "
                        "of compilation at the first update; where it cannot compile, a warning and the eager "
                        "update); needs --fast-update; --no-compile-update: eager")
    p.add_argument("--resume", action="store_true",
                   help="continue from OUTPUT/checkpoint.pt (or checkpoint.prev.pt) "
                        "and the replay buffer saved with it")
    p.add_argument("--save-buffer", action=argparse.BooleanOptionalAction, default=True,
                   help="save the replay buffer with each checkpoint (memmap, ~capacity x transition size; the "
                        "buffers of the newest checkpoint and of its backup are kept)")
    p.add_argument("--init-from", default=None, metavar="CHECKPOINT",
                   help="start a new run from the SAC networks and temperature of another run's checkpoint.pt (for "
                        "example one trained with other env knobs); frames, optimizer, replay buffer and history "
                        "start fresh, and the first --init-random-frames come from the loaded policy instead of "
                        "uniform actions. Ignored when --resume finds a checkpoint in --output, so the same "
                        "command continues an interrupted warm-started run")
    p.add_argument("--allow-empty-buffer", action="store_true",
                   help="with --resume: if the checkpoint's replay buffer is missing, continue with an empty one "
                        "(the run then differs from an uninterrupted one) instead of stopping")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    """Train (see the module docstring); returns ``{"frames", "best_return", "best_frames", "history",
    "stopped_by"}``. ``--output`` is held for the run as the recipes hold their run directory
    (:func:`~torchrl_fmirl.training.run_dir.claim_run_dir`): a second process on it is refused, and so
    is a fresh run (no ``--resume``) in one that already holds a run."""
    args = parse_args(argv)
    cmd_args = sys.argv[1:] if argv is None else list(argv)
    out_dir = Path(args.output)
    try:
        try:
            claim_run_dir(out_dir, resuming=args.resume, resume_with="--resume (the same command)",
                          elsewhere="another --output")
        except RuntimeError as err:
            raise SystemExit(f"--output: {err}") from None
        return train(args, "python recipes/tools/train_expert.py " + shlex.join(cmd_args), out_dir)
    finally:  # the lock goes with the process anyway; here also when main() runs in-process (tests)
        release_run_lock(out_dir)


def train(args: argparse.Namespace, command: str, out_dir: Path) -> dict:
    """The run of :func:`main` in the claimed ``out_dir``."""
    torch.set_num_threads(args.threads)
    log_file = (out_dir / "train.log").open("a")

    def log(msg: str) -> None:
        line = f"[{time.strftime('%H:%M:%S')}] {msg}"
        print(line, flush=True)
        log_file.write(line + "\n")
        log_file.flush()

    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    knobs = parse_knobs(args.knob)
    settings = env_settings(args.task, **knobs)  # what the env is built with, defaults included
    env = make_env(args.task, seed=args.seed, **knobs)
    eval_env = make_env(args.task, seed=args.seed + 10_000, **knobs)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    low = env.action_spec.space.low.tolist()
    high = env.action_spec.space.high.tolist()
    arch = {"obs_dim": int(obs_dim), "action_dim": int(act_dim), "hidden": list(args.hidden),
            "action_low": low, "action_high": high, "activation": "relu",
            "distribution": "TanhNormal", "scale_mapping": "biased_softplus_1.0"}
    actor = make_sac_actor(obs_dim, act_dim, tuple(args.hidden), low, high)
    qvalue = make_sac_qvalue(obs_dim, act_dim, tuple(args.hidden))
    loss, target_updater, optim = make_expert_sac(actor, qvalue, env.action_spec, gamma=args.gamma, tau=args.tau,
                                                  lr=args.lr, fast=args.fast_update,
                                                  compile=args.fast_update and args.compile_update)

    frames_done, updates_done, history, best = 0, 0, [], {"return": -float("inf"), "frames": 0}
    resumed = False
    ckpt_path = out_dir / "checkpoint.pt"
    buffer_dir = out_dir / "replay_buffer"
    saved_buffer = None  # the folder of the buffer saved with the loaded checkpoint
    if args.resume and not holds_a_checkpoint(out_dir):  # killed before its first checkpoint: nothing to load
        log(f"--resume: {out_dir} holds no checkpoint yet (checkpoint.pt or checkpoint.prev.pt); "
            "a new run starts")
    if args.resume and holds_a_checkpoint(out_dir):
        # the newest usable checkpoint: checkpoint.pt, or its backup if a kill or a bad disk spoilt it
        state, used = load_checkpoint_with_fallback(
            ckpt_path, required=("loss", "optim", "frames", "updates", "history", "best", "rng", "args"),
            set_aside_unusable=True)
        trained_with = sorted(parse_knobs(state["args"].get("knob") or []).items())
        if trained_with != sorted(knobs.items()):  # the buffer's rewards and the best score belong to that env
            raise SystemExit(f"--resume: {used} was trained with env knobs {dict(trained_with)}, this command "
                             f"has {knobs}; pass the same --knob values (or train into another --output)")
        changed = {k: (v, settings.get(k)) for k, v in state.get("env", settings).items() if settings.get(k) != v}
        if changed:  # the same knobs, but a default of the task changed since (saved -> now)
            raise SystemExit(f"--resume: {used} was trained on another {args.task} env than this code builds "
                             f"with the same knobs (setting: (then, now)) {changed}; train into another --output, "
                             "or start from its networks with --init-from")
        if REPLAY_BUFFER_KEY not in state and not state["args"].get("save_buffer", False):
            state[REPLAY_BUFFER_KEY] = None  # an older version's checkpoint saved without a buffer
        # before anything is built: its own buffer, or a refusal naming the folder (see --allow-empty-buffer)
        saved_buffer = find_paired_replay_buffer(buffer_dir, state, allow_empty=args.allow_empty_buffer)
        loss.load_state_dict(state["loss"])
        optim.load_state_dict(state["optim"])
        frames_done, updates_done = int(state["frames"]), int(state["updates"])
        history, best = list(state["history"]), dict(state["best"])
        set_rng_state(state["rng"])
        resumed = True
        log(f"resumed from {used} at {frames_done} frames")
    warm_start = None  # {"checkpoint", "frames"} of the run whose networks this one starts from
    if not resumed and args.init_from is not None:
        warm_start = load_networks(loss, args.init_from)
        log(f"networks from {warm_start['checkpoint']} (trained {warm_start['frames']} frames); "
            "frames, optimizer, replay buffer and history start fresh")
    if saved_buffer is not None:  # a saved buffer only loads into a storage of its own capacity
        capacity = int(state["args"].get("buffer_size", state["args"]["total_frames"]))
        if capacity != args.buffer_size:
            log(f"replay capacity {capacity} (the saved buffer's) instead of --buffer-size {args.buffer_size}")
            args.buffer_size = capacity
    elif frames_done == 0:
        args.buffer_size = min(args.buffer_size, args.total_frames)  # LazyTensorStorage allocates it all
    remaining = args.total_frames - frames_done
    if remaining <= 0:
        log("nothing to do: total frames reached")
    collector = Collector(
        env, actor, frames_per_batch=args.frames_per_batch, total_frames=max(remaining, 1),
        init_random_frames=args.init_random_frames if frames_done == 0 and warm_start is None else 0,
        auto_register_policy_transforms=False,
    )
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(args.buffer_size), batch_size=args.batch_size)
    if saved_buffer is not None:
        load_replay_buffer(rb, saved_buffer)  # pickle-free: prefetch.pkl, non-tensor leaves... are refused
        log(f"replay buffer: {len(rb)} transitions restored from {saved_buffer} (saved with the checkpoint)")
    elif resumed:
        log("replay buffer starts empty ("
            + ("the checkpoint was saved without one)" if state.get(REPLAY_BUFFER_KEY, ()) is None
               else "--allow-empty-buffer)"))
    warmup = max(args.batch_size, args.init_random_frames)
    log(f"train_expert: {command}")
    update = ("fast+compiled" if args.compile_update else "fast") if args.fast_update else "torchrl SACLoss"
    log(f"task={args.task} obs={obs_dim} act={act_dim} threads={torch.get_num_threads()} "
        f"params actor={sum(p.numel() for p in actor.parameters())} update={update}")

    def export(tag: str) -> None:
        info = {"task": args.task, "algo": "sac", "architecture": arch, "frames": best["frames"],
                "eval_return_mean": best["return"], "eval_return_std": best.get("std"),
                **({"eval_success_mean": best["success"]} if best.get("success") is not None else {}),
                "eval_episodes": args.eval_episodes, "seed": args.seed, "command": command, "env": settings,
                "total_frames_trained": frames_done, "history": history,
                **({"init_from": warm_start} if warm_start is not None else {})}
        pt = out_dir / f"{args.task}_sac.pt"
        save_checkpoint(best["actor"], pt)
        (out_dir / f"{args.task}_sac.json").write_text(json.dumps(info, indent=2) + "\n")
        log(f"exported best actor ({tag}): frames={best['frames']} return={best['return']:.1f} -> {pt}")

    def save_full() -> None:
        state = {"loss": loss.state_dict(), "optim": optim.state_dict(), "frames": frames_done,
                 "updates": updates_done, "history": history, "best": best, "rng": rng_state(), "args": vars(args),
                 "env": settings}
        bad = non_finite_entries({"loss": state["loss"], "optim": state["optim"]})
        if bad:  # the NaN guard of the recipes' checkpoints: the last good pair is never written over
            kept = holds_a_checkpoint(out_dir)
            raise NonFiniteLossError(
                f"the state at {frames_done} frames holds NaN ({', '.join(bad[:5])}{', ...' if len(bad) > 5 else ''}); "
                + (f"the last good checkpoint ({out_dir / kept}) was not written over; --resume continues from it "
                   "(with its saved optimizer, learning rate included), or train into another --output with a "
                   "lower --lr" if kept else "no checkpoint had been written yet (restart the run after fixing the "
                   "cause, e.g. with a lower --lr)"))
        # the buffer first (a new folder), then the checkpoint naming it; older pairs are deleted
        save_checkpoint_and_replay_buffer(state, ckpt_path, rb if args.save_buffer else None, buffer_dir)
        log(f"checkpoint {ckpt_path} at {frames_done} frames" + (f" (+ {len(rb)} transitions, its replay buffer)"
                                                                  if args.save_buffer else ""))

    start = last_t = time.time()
    last_frames, next_eval = frames_done, (frames_done // args.eval_every + 1) * args.eval_every
    next_ckpt = (frames_done // args.ckpt_every + 1) * args.ckpt_every
    recent_returns: list[float] = []
    stats = {}
    stopped = "frames"
    if remaining > 0:
        for data in collector:
            data = data.reshape(-1)
            frames_done += data.numel()
            done = data["next", "done"].squeeze(-1)
            if done.any():
                recent_returns += data["next", "episode_reward"][done].squeeze(-1).tolist()
                recent_returns = recent_returns[-10:]
            rb.extend(data.select(*_KEEP))
            if len(rb) >= warmup:
                for _ in range(int(round(args.utd * data.numel()))):
                    ltd = sac_step(loss, target_updater, optim, rb.sample())
                    updates_done += 1
                stats = {k: float(ltd[k].detach()) for k in ("loss_actor", "loss_qvalue", "alpha", "entropy")}
            now = time.time()
            if frames_done % (10 * args.frames_per_batch) == 0 or frames_done >= args.total_frames:
                fps = (frames_done - last_frames) / max(now - last_t, 1e-9)
                last_t, last_frames = now, frames_done
                train_ret = float(np.mean(recent_returns)) if recent_returns else float("nan")
                log(f"frames={frames_done} updates={updates_done} fps={fps:.1f} "
                    f"train_return(last10)={train_ret:.1f} "
                    + " ".join(f"{k}={v:.3g}" for k, v in stats.items())
                    + f" elapsed={(now - start) / 60:.1f}min")
            timeout = args.max_minutes is not None and (now - start) / 60 >= args.max_minutes
            final = frames_done >= args.total_frames or timeout
            if frames_done >= next_eval or final:
                next_eval += args.eval_every
                res = evaluate_policy(eval_env, actor, args.eval_episodes, max_steps=100_000)  # the env's own limit
                # success at the episode's last step, as eval_expert.py and select_expert.py count it
                mean, std, success = res["return_mean"], res["return_std"], res.get("final_success_mean")
                history.append({"frames": frames_done, "return_mean": mean, "return_std": std,
                                **({"success_mean": success} if success is not None else {}),
                                "minutes": round((time.time() - start) / 60, 2)})
                (out_dir / "eval.json").write_text(json.dumps(history, indent=2) + "\n")
                plot_eval_history(history, out_dir / "learning_curve.png", f"SAC expert, {args.task}")
                log(f"EVAL frames={frames_done} return={mean:.1f} +- {std:.1f}"
                    + (f" success={success:.2f}" if success is not None else "") + f" ({args.eval_episodes} ep)")
                snap = out_dir / "snapshots" / f"{args.task}_sac_{frames_done}"
                snap.parent.mkdir(exist_ok=True)
                save_checkpoint({k: v.detach().clone() for k, v in actor.state_dict().items()}, snap.with_suffix(".pt"))
                snap.with_suffix(".json").write_text(json.dumps(
                    {"task": args.task, "algo": "sac", "architecture": arch, "frames": frames_done,
                     "eval_return_mean": mean, "eval_return_std": std, "eval_episodes": args.eval_episodes,
                     **({"eval_success_mean": success} if success is not None else {}),
                     "seed": args.seed, "command": command}, indent=2) + "\n")
                if better(success, mean, best):
                    best = {"return": mean, "std": std, "success": success, "frames": frames_done,
                            "actor": {k: v.detach().clone() for k, v in actor.state_dict().items()}}
                    export("new best")
            if frames_done >= next_ckpt or final:
                next_ckpt += args.ckpt_every
                save_full()
            if timeout:
                stopped = "time"
                log(f"stopping: wall-time limit {args.max_minutes} min reached at {frames_done} frames")
                break
        collector.shutdown()
    if "actor" in best:
        export("final")
        if args.export_dir:
            dst = Path(args.export_dir)
            dst.mkdir(parents=True, exist_ok=True)
            for suffix in (".pt", ".json"):
                shutil.copy2(out_dir / f"{args.task}_sac{suffix}", dst / f"{args.task}_sac{suffix}")
            log(f"copied {args.task}_sac.pt/.json to {dst}")
    elapsed = time.time() - start
    write_metrics(out_dir, run_summary(args, command, settings, history, best, frames_done, updates_done, stopped),
                  [metrics_row(h) for h in history])
    log(f"done: frames={frames_done} updates={updates_done} stopped_by={stopped} "
        f"minutes={elapsed / 60:.1f} best={best['return']:.1f}@{best['frames']}")
    log_file.close()
    return {"frames": frames_done, "best_return": best["return"], "best_frames": best["frames"],
            "history": history, "stopped_by": stopped}


def cli() -> None:
    """The ``fmirl-train-expert`` command (``python recipes/tools/train_expert.py`` from a checkout)."""
    main()


if __name__ == "__main__":
    cli()
