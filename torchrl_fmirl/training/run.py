"""The run of a recipe: :func:`start_recipe` (config check, seeds, threads, device) and
:class:`TrainingRun`, the bookkeeping of one run directory (history, logger, evaluation, atomic
checkpoints, resume, final artefacts). The recipes keep only their training loop; the task's env
and demonstrations are in :mod:`~torchrl_fmirl.training.task`, the collectors in
:mod:`~torchrl_fmirl.training.collectors`, the non-finite-loss guard in
:mod:`~torchrl_fmirl.training.guard`, what resuming may change in
:mod:`~torchrl_fmirl.training.resume`, the command line in :mod:`~torchrl_fmirl.training.cli`,
the console in :mod:`~torchrl_fmirl.training.console`, frames or steps in
:mod:`~torchrl_fmirl.training.counting`, the final artefacts in :mod:`~torchrl_fmirl.training.run_end`.
"""
from __future__ import annotations

import functools
import json
import os
import random
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tqdm import tqdm

from torchrl_fmirl.training.atomic_files import CheckpointWriteError
from torchrl_fmirl.training.checkpoint import (
    load_checkpoint_with_fallback,
    rng_state,
    run_identity,
    save_checkpoint,
    set_rng_state,
)
from torchrl_fmirl.training.cli import from_cli
from torchrl_fmirl.training.collectors import make_collector
from torchrl_fmirl.training.config_schema import check_config
from torchrl_fmirl.training.console import (
    console_logging,
    log,
    log_beside_bar,
    progress_line,
    resume_env_line,
)
from torchrl_fmirl.training.counting import FRAMES, RunCount
from torchrl_fmirl.training.env_state import collector_state, env_state, set_collector_state, set_env_state
from torchrl_fmirl.training.evaluation import evaluate_policy
from torchrl_fmirl.training.guard import NonFiniteLossError, guarded_total_loss, non_finite_entries
from torchrl_fmirl.training.loggers import (
    RowLogger,
    logger_options,
    make_logger,
    truncate_csv_logs,
)
from torchrl_fmirl.training.recipe_configs import resume_mutable_keys
from torchrl_fmirl.training.replay_checkpoint import load_paired_replay_buffer, save_checkpoint_and_replay_buffer
from torchrl_fmirl.training.resume import run_settings_record, settings_changes
from torchrl_fmirl.training.run_dir import claim_run_dir, empty_buffer_allowed, holds_a_checkpoint, resume_requested
from torchrl_fmirl.training.run_end import finish_run
from torchrl_fmirl.training.task import env_change_refusal, run_env_settings


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def select_device(name: str) -> torch.device:
    """``"auto"`` → CUDA when available, else CPU; ``"cuda"`` without a GPU is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"config: device={name!r} but torch sees no CUDA device; use device=cpu or auto")
    return device


def start_recipe(cfg: DictConfig, recipe: str) -> tuple[Path, torch.device]:
    """What every recipe does first, in this order: check the whole config (every key typed
    and in range, and the cross-key rules: :func:`~torchrl_fmirl.training.config_schema.check_config`),
    seed Python, NumPy and torch with ``cfg.seed``, set torch's intra-op threads to
    ``cfg.threads`` (when set) and pick ``cfg.device`` (CPU when the config has none); the
    ``torchrl_fmirl`` logger reaches the console (:func:`console_logging`). Returns the Hydra run
    directory and the device."""
    console_logging()
    try:
        check_config(cfg, recipe)
    except ValueError as err:
        if from_cli():  # one line on the console (SystemExit passes Hydra's traceback printer); a caller gets the error
            raise SystemExit(f"{recipe}: {err}") from None
        raise
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    seed_everything(cfg.seed)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    return run_dir, select_device(cfg.get("device", "cpu"))


class TrainingRun:
    """Bookkeeping of one run directory, shared by the recipes.

    Args:
        cfg: the resolved Hydra config (``logger``, ``task.metric``, ``eval``, ``algorithm``).
        run_dir: the run directory (Hydra's output dir).
        script: the recipe's path, for the reproducing command in ``metrics.json``.
        state: name → object with ``state_dict``/``load_state_dict`` (modules, optimizers,
            transforms) saved in every checkpoint.
        eval_env, policy: unbatched env and policy of :meth:`evaluate`.
        demo_score: the demonstrations' level of the task metric (logged next to eval scores; the
            recipes pass :func:`~torchrl_fmirl.training.task.task_demonstration_score`).
        demo_anchor: what ``demo_score`` covers, recorded in the summary: ``"subset"``
            (:data:`~torchrl_fmirl.training.task.DEMO_ANCHOR`, the episodes the run trained on) or
            ``None`` (another value, e.g. a whole set's mean).
        replay_buffer: an off-policy recipe's replay buffer, saved with every checkpoint as its
            pair (:func:`~torchrl_fmirl.training.replay_checkpoint.save_checkpoint_and_replay_buffer`:
            ``replay_buffer_dir.frames-<F>.<id>`` beside ``checkpoint.pt``) and refilled by
            :meth:`resume` from the buffer of the checkpoint it loads, never another one's.
        replay_buffer_dir: where the buffer goes (default ``run_dir / "replay_buffer"``).
        allow_empty_buffer: on :meth:`resume`, when the loaded checkpoint's buffer is missing,
            continue with an empty buffer (a warning) instead of raising
            :class:`~torchrl_fmirl.training.checkpoint.ReplayBufferMismatchError`; ``None``: as
            the command line asked (``--resume RUN_DIR --allow-empty-buffer``).
        count: what the run counts (:mod:`~torchrl_fmirl.training.counting`): ``FRAMES`` (the RL
            recipes) or ``STEPS`` (recipes/bc.py: gradient steps, ``train.steps``), and with it the
            layout of its history rows, checkpoints and summary.

    Attributes ``counter`` (frames or steps; ``frames`` reads it too), ``iteration``,
    ``history`` (list of logged rows) are restored by :meth:`resume`.

    Exact resume (direct collector backend): each checkpoint also holds the state of the
    collector's envs and its pending step (:func:`~torchrl_fmirl.training.env_state.collector_state`)
    and the eval env's state; :meth:`resume` restores the eval env, :meth:`make_collector` puts
    the saved envs and pending step into the new collector and :meth:`start` the global RNGs, so
    a resumed run continues bit for bit as the uninterrupted one would have.
    """

    def __init__(self, cfg: DictConfig, run_dir: Path, *, script: str, state: dict[str, Any], eval_env,
                 policy, demo_score: float | None = None, demo_anchor: str | None = None,
                 allow_resume: bool | None = None, replay_buffer=None,
                 replay_buffer_dir: str | os.PathLike | None = None, allow_empty_buffer: bool | None = None,
                 count: RunCount = FRAMES):
        console_logging()
        self.count = count
        reserved = {count.key, "iteration", "history", "rng", "collector", "eval_env", "config",
                    "replay_buffer", "env"} & set(state)
        if reserved:
            raise ValueError(f"TrainingRun: state names {sorted(reserved)} are reserved for the run's counters")
        self.cfg, self.run_dir, self.script, self.state = cfg, Path(run_dir), script, state
        # None: as the command line asked (--resume RUN_DIR, see rewrite_resume_flag) or the config (resume=auto)
        self.allow_resume = ((resume_requested(run_dir) or OmegaConf.select(cfg, "resume") == "auto")
                             if allow_resume is None else allow_resume)
        self.replay_buffer = replay_buffer
        self.replay_buffer_dir = (Path(replay_buffer_dir) if replay_buffer_dir is not None
                                  else self.run_dir / "replay_buffer")
        self.allow_empty_buffer = (empty_buffer_allowed(run_dir) if allow_empty_buffer is None
                                   else allow_empty_buffer)
        claim_run_dir(self.run_dir, resuming=self.allow_resume, resume_with=f"--resume {self.run_dir}",
                      elsewhere="another hydra.run.dir")
        self.eval_env, self.policy = eval_env, policy
        self.metric = cfg.task.metric
        # summary.env, checked on --resume (None: a config without a task, as in unit tests)
        self.env_record = run_env_settings(cfg) if OmegaConf.select(cfg, "task.name") else None
        # recorded in every checkpoint, checked on --resume: a checkpoint of another recipe / method / student
        # (a SAC run's into a PPO run) is refused instead of its state being skipped
        self.identity = run_identity(script, cfg)
        # the settings a checkpoint was trained with, as JSON text: resume=auto (a sweep's rerun, whose job
        # overrides are not checked as --resume checks them) refuses a checkpoint trained with others
        self._config_record = json.dumps(run_settings_record(cfg), sort_keys=True)
        self.demo_score = demo_score
        self.demo_anchor = demo_anchor
        self.counter, self.iteration = 0, 0
        self.history: list[dict] = []
        self.train_s, self.eval_s = 0.0, 0.0  # time training and evaluating (STEPS rows record them)
        self.ckpt_path = self.run_dir / "checkpoint.pt"
        self.logger = make_logger(cfg.logger.backend, self.run_dir, cfg.logger.exp_name, cfg.logger.project,
                                  cast(dict, OmegaConf.to_container(cfg, resolve=True)), **logger_options(cfg))
        self._rows = RowLogger(self.logger, cfg.logger.backend, self.run_dir)  # one call per row; no resends
        self._collector = None  # the direct backend's collector, whose state goes into checkpoints
        self._collectors: list = []  # every collector made here, shut down by finish()
        self._bar = None  # the progress bar of the loop (start() to finish())
        self._resumed_rng = None  # the checkpoint's RNG states, put back again right before the loop
        self._resumed_collector = None  # the checkpoint's collector state, for make_collector
        self.resumed = False
        self.next_eval = count.interval(cfg)
        self._t_start, self._start_count, self._elapsed_before = time.time(), 0, 0.0

    @property
    def frames(self) -> int:
        """The counter of a frame-counted run (the RL recipes' name for it)."""
        return self.counter

    # ------------------------------------------------------------------ checkpoints
    def resume(self) -> bool:
        """Load the run's checkpoint (``checkpoint.pt``, or its backup ``checkpoint.prev.pt`` when
        the newest is corrupt: a warning names both) if the run directory has one; returns
        whether it did. Optimizer hyperparameters (``lr``, ``eps``, ``betas``, ...) are those of
        the current config, not of the saved optimizer state: ``--resume DIR ppo.lr=3e-4`` is
        applied. CSV rows logged after the checkpoint are dropped (they are logged again).

        A run directory named by ``--resume`` that holds no checkpoint yet (its run was killed
        before the first one) restarts from scratch: its CSV rows are dropped and ``False`` is
        returned (the recipe then runs as a fresh run with the same config and seed)."""
        if not holds_a_checkpoint(self.run_dir):
            if self.allow_resume:
                dropped = truncate_csv_logs(self.run_dir, -1)
                if dropped or resume_requested(self.run_dir):  # resume=auto starting a job that never ran: silent
                    log.info(f"resume: {self.run_dir} holds no checkpoint yet (killed before the first one); "
                             "restarting the run from scratch" + (f", dropped {dropped} CSV row(s)" if dropped else ""))
            return False
        if not self.allow_resume:
            raise RuntimeError(f"run directory {self.run_dir} holds a checkpoint; continue it with "
                               f"--resume {self.run_dir}")
        key = self.count.key
        ckpt, used = load_checkpoint_with_fallback(self.ckpt_path, required=(key, "iteration", "history", "rng"),
                                                   set_aside_unusable=True, **self.identity)
        refusal = env_change_refusal(f"--resume {self.run_dir}", ckpt.get("env"), self.env_record)
        if refusal:
            raise RuntimeError(refusal)
        if not resume_requested(self.run_dir) and isinstance(ckpt.get("config"), str):
            differs = settings_changes(json.loads(ckpt["config"]), json.loads(self._config_record))
            if differs:
                raise RuntimeError(
                    f"resume=auto: {self.run_dir} holds a checkpoint trained with other settings ("
                    + "; ".join(differs[:6]) + (", ..." if len(differs) > 6 else "")
                    + "); continuing it would mix the two. Rerun with the run's own settings, continue it with "
                    f"--resume {self.run_dir}, or choose another hydra.run.dir / sweep folder")
        buffer_from = None
        # the loaded checkpoint's own buffer (or a refusal), before any state changes
        if self.replay_buffer is not None:
            buffer_from = load_paired_replay_buffer(self.replay_buffer, self.replay_buffer_dir, ckpt,
                                                    allow_empty=self.allow_empty_buffer)
        for name, obj in self.state.items():
            if obj is None or not ckpt.get(name):
                continue
            if isinstance(obj, torch.optim.Optimizer):
                wanted = [{k: v for k, v in g.items() if k != "params"} for g in obj.param_groups]
                obj.load_state_dict(ckpt[name])
                for group, hyper in zip(obj.param_groups, wanted):
                    changed = {k: (group.get(k), v) for k, v in hyper.items() if group.get(k) != v}
                    group.update(hyper)
                    if "lr" in changed:
                        log.info(f"resume: {name} lr {changed['lr'][0]:g} -> {changed['lr'][1]:g} (from the config)")
            else:
                obj.load_state_dict(ckpt[name])
        self.counter, self.iteration, self.history = ckpt[key], ckpt["iteration"], ckpt["history"]
        set_rng_state(ckpt["rng"])
        if ckpt.get("eval_env") and self.eval_env is not None:
            set_env_state(self.eval_env, ckpt["eval_env"])
        self._resumed_rng, self._resumed_collector = ckpt["rng"], ckpt.get("collector") or None
        self.resumed = True
        dropped = truncate_csv_logs(self.run_dir, self.counter)
        log.info(f"resumed {self.run_dir} at {self._at()} from {used.name}"
              + (f"; replay buffer: {len(self.replay_buffer)} transitions from {buffer_from.name}"
                 if buffer_from else "")
              + (f"; dropped {dropped} CSV row(s) logged after that checkpoint" if dropped else ""))
        return True

    def _at(self, counter: int | None = None, iteration: int | None = None, between: str = " (iteration ",
            after: str = ")") -> str:
        """Where the run is, for messages: ``frame 512 (iteration 4)`` / ``step 40``."""
        at = f"{self.count.label} {self.counter if counter is None else counter}"
        if self.count.checkpoint_per_iteration:
            at += f"{between}{self.iteration if iteration is None else iteration}{after}"
        return at

    def _state(self, frames: int | None = None, iteration: int | None = None) -> dict:
        state = {
            **{name: obj.state_dict() if obj is not None else {} for name, obj in self.state.items()},
            self.count.key: self.counter if frames is None else frames,
            "iteration": self.iteration if iteration is None else iteration,
            "history": self.history, "rng": rng_state(), "env": self.env_record,
            "config": self._config_record,
        }
        # what the next batch depends on besides the weights and RNGs (exact resume): the
        # simulators and pending step of the direct backend's collector, the eval env
        if self._collector is not None and not self.done:
            state["collector"] = collector_state(self._collector)
        if self.eval_env is not None:
            try:
                state["eval_env"] = env_state(self.eval_env)
            except NotImplementedError:
                pass
        return state

    def checkpoint(self, frames: int | None = None, iteration: int | None = None) -> None:
        """Write ``checkpoint.pt`` (the previous one kept as ``checkpoint.prev.pt``), with the
        ``replay_buffer`` (if any) saved first as its pair. A state holding NaN/inf is never
        written over them: :class:`NonFiniteLossError` instead. ``frames``: the counter to record
        (frames or steps), by default the run's."""
        state = self._state(frames, iteration)
        bad = [n for name in self.state for n in non_finite_entries(state[name], name)]
        if bad:
            where = (f"iteration {self.iteration}" if self.count.checkpoint_per_iteration
                     else f"{self.count.label} {self.counter}")
            raise NonFiniteLossError(
                f"the state at {where} holds NaN ({', '.join(bad[:5])}"
                f"{', ...' if len(bad) > 5 else ''}); {self._keep_last_good(state)}")
        try:
            if self.replay_buffer is not None:
                save_checkpoint_and_replay_buffer(state, self.ckpt_path, self.replay_buffer, self.replay_buffer_dir,
                                                  **self.identity)
            else:
                save_checkpoint(state, self.ckpt_path, **self.identity)
        except CheckpointWriteError as err:  # disk full, read-only: one line on the console, the last state kept
            if from_cli():
                raise SystemExit(str(err)) from None
            raise

    def _lr_key(self, what: str | None) -> str:
        """The learning-rate key of the optimizer behind ``what`` (``discriminator``, ``sac``,
        ``ppo``, ...) in this run's config, for the NaN guard's advice; the student's otherwise."""
        present = [k for k in ("discriminator.lr", "sac.lr", "ppo.lr", "optim.lr", "train.lr")
                   if OmegaConf.select(self.cfg, k, default=None) is not None]
        own = f"{what}.lr" if what else None
        student = next((k for k in present if k != "discriminator.lr"), None)
        return own if own in present else (student or (present[0] if present else "the learning rate"))

    def _keep_last_good(self, state: dict | None = None, what: str | None = None) -> str:
        """On a non-finite loss: the live state goes to ``checkpoint.nonfinite.pt`` (for
        inspection; never loaded by --resume), the good checkpoints stay untouched. Returns the
        sentence saying where the last good state is; ``what`` names the loss that failed, so the
        advice names its learning rate."""
        bad_path = self.run_dir / "checkpoint.nonfinite.pt"
        try:
            save_checkpoint(state if state is not None else self._state(), bad_path, keep_backup=False,
                            **self.identity)
            dumped = f"the non-finite state was written to {bad_path.name} for inspection"
        except Exception as err:  # noqa: BLE001 - the message matters more than the dump
            dumped = f"the non-finite state could not be dumped ({err})"
        if self.ckpt_path.exists():
            try:
                key = self.count.key
                ckpt, used = load_checkpoint_with_fallback(self.ckpt_path, required=(key,), **self.identity)
                lr = self._lr_key(what)
                # a key --resume does not change (BC's train.lr) takes a new run
                fix = (f"e.g. a lower learning rate: --resume {self.run_dir} {lr}=..." if lr in resume_mutable_keys()
                       else f"a lower {lr} takes a new run: --resume keeps the run's {lr}")
                at = self._at(ckpt[key], ckpt.get("iteration"), between=", iteration ", after="")
                good = (f"the last good checkpoint {used} ({at}) was not written over; resume from it with "
                        f"--resume {self.run_dir} after fixing the cause ({fix})")
            except Exception as err:  # noqa: BLE001
                good = f"no usable checkpoint to fall back on ({err})"
        else:
            good = "no checkpoint had been written yet (restart the run after fixing the cause)"
        return f"{good}; {dumped}"

    # ------------------------------------------------------------------ the loop
    def make_collector(self, create_env_fn: Callable, policy, *, device="cpu", **kwargs):
        """The collector for the frames still to collect (``cfg.collector``: ``frames_per_batch``,
        ``total_frames``, ``backend``, ``num_workers``), or ``None`` when a resumed run has
        collected them all (it only writes its final artefacts). :meth:`finish` shuts it down."""
        c = self.cfg.collector
        if self.done:
            return None
        exact = c.backend == "direct" and self._resumed_collector is not None
        if self.resumed and not exact and hasattr(create_env_fn, "seed"):
            # no saved env state (process/ray workers, or a checkpoint from an older version):
            # fresh envs, seeded apart from the ones of the run's start; the resume is not exact
            create_env_fn.seed = int(self.cfg.seed) + self.iteration
            log.info(resume_env_line(c.backend, create_env_fn.seed))
        collector = make_collector(create_env_fn, policy, frames_per_batch=c.frames_per_batch,
                                   total_frames=c.total_frames - self.frames, backend=c.backend,
                                   num_workers=c.num_workers, device=device, **kwargs)
        self._collectors.append(collector)
        if c.backend == "direct":
            self._collector = collector
            if exact and self._resumed_collector is not None:
                set_collector_state(collector, self._resumed_collector)
            self._resumed_collector = None
        if self._resumed_rng is not None:  # building the collector drew from the RNGs
            set_rng_state(self._resumed_rng)
        return collector

    def start(self) -> None:
        """Call once before the loop: logs the untrained policy's score on a fresh run (a count
        with an ``untrained_row``) and starts the clocks."""
        key = self.count.key
        if self.counter == 0 and self.count.untrained_row:
            if not self.history:
                self.history.append({key: 0, "iteration": 0})
            self.history[0].update({"time/elapsed_s": 0.0, **self.evaluate(self.cfg.eval.episodes)})
            self._log(self.history[0], 0)
        interval = self.count.interval(self.cfg)
        self.next_eval = (self.counter // interval + 1) * interval
        if self._resumed_rng is not None:  # the RNGs as the checkpoint left them, right before the loop
            set_rng_state(self._resumed_rng)
            self._resumed_rng = None
        self._t_start, self._start_count = time.time(), self.counter
        last = self.history[-1] if self.history else {}
        self._elapsed_before = last.get("time/elapsed_s", 0.0)
        self.train_s, self.eval_s = last.get("time/train_s", 0.0), last.get("time/eval_s", 0.0)
        # on a terminal only (disable=None); elsewhere each evaluation logs a progress line
        self._bar = tqdm(total=self.count.total(self.cfg), initial=self.counter, unit=self.count.unit,
                         dynamic_ncols=True, disable=None)

    @property
    def done(self) -> bool:
        return self.counter >= self.count.total(self.cfg)

    def _keep_threads(self) -> None:
        # torchrl's SerialEnv.close() (the collector calls it around its last batch) resets torch
        # to the default thread count, which oversubscribes small machines: restore cfg.threads
        if self.cfg.get("threads") and torch.get_num_threads() != int(self.cfg.threads):
            torch.set_num_threads(int(self.cfg.threads))

    def begin_iteration(self, num: int) -> dict:
        """Count a new batch of ``num`` frames (or ``num`` gradient steps); returns the iteration's
        row to fill. A non-finite loss in this iteration leaves the last good checkpoint as it is."""
        self._keep_threads()
        self.iteration += 1
        self.counter += num
        self._t_iter = time.time()
        if self.count.checkpoint_per_iteration:
            return {self.count.key: self.counter, "iteration": self.iteration}
        return {self.count.key: self.counter}

    def total_loss(self, losses: TensorDictBase, what: str):
        return guarded_total_loss(losses, what, self.iteration, functools.partial(self._keep_last_good, what=what))

    def check_finite(self, loss: torch.Tensor, what: str, at: int | None = None) -> None:
        """The NaN guard for a recipe's own scalar loss (``what``: ``loss_bc``) at counter ``at``
        (by default the run's): a NaN/inf stops the run as :meth:`total_loss` does, the live state
        dumped to ``checkpoint.nonfinite.pt`` and the last good checkpoint named, not written over."""
        if not torch.isfinite(loss).all():
            where = self._keep_last_good(self._state(at), what=what.removeprefix("loss_"))
            raise NonFiniteLossError(f"{what} = {float(loss.detach())} at {self._at(at)}; {where}")

    def end_iteration(self, row: dict, show: Mapping[str, str] | None = None) -> dict:
        """Add timing, evaluate when due, log, checkpoint when due, advance the progress bar;
        returns ``row``. The bar shows fps and the last evaluation, plus ``show``'s entries
        (label → key of ``row``, e.g. ``{"D_exp": "disc/d_expert"}``)."""
        now = time.time()
        split = self.count.time_keys == "split"
        if split:
            self.train_s += now - self._t_iter
        else:
            row["time/iteration_s"] = now - self._t_iter
            row["time/fps"] = (self.counter - self._start_count) / max(1e-9, now - self._t_start)
            row["time/elapsed_s"] = self._elapsed_before + now - self._t_start
        evaluated = self.counter >= self.next_eval or self.done
        if evaluated:
            row.update(self.evaluate(self.cfg.eval.episodes if not self.done else self.cfg.eval.final_episodes))
            interval = self.count.interval(self.cfg)
            self.next_eval = (self.counter // interval + 1) * interval
        if split:
            row.update({"time/train_s": self.train_s, "time/eval_s": self.eval_s})
        self.history.append(row)
        if evaluated:  # a progress bar needs a terminal; this line reaches logs and batch jobs too
            log_beside_bar(self._bar, progress_line(row, self.count.total(self.cfg), self.metric, key=self.count.key,
                                                    unit=self.count.unit))
        self._log(row, self.counter)
        if self.count.checkpoint_due(self.cfg, self.counter, self.iteration) or self.done:
            self.checkpoint()
        if self._bar is not None and not self._bar.disable:  # no terminal: nothing to show
            self._bar.update(self.counter - self._bar.n)
            extra = {label: f"{row.get(key, float('nan')):.3g}" for label, key in (show or {}).items()}
            fps = {"fps": f"{row['time/fps']:.0f}"} if "time/fps" in row else {}
            self._bar.set_postfix({**fps, f"eval_{self.metric}": f"{self.last_eval:.3g}", **extra})
        return row

    @property
    def last_eval(self) -> float:
        key = f"eval/{self.metric}_mean"
        return next((r[key] for r in reversed(self.history) if key in r), float("nan"))

    def evaluate(self, episodes: int) -> dict:
        """``eval/*`` of ``episodes`` episodes (``eval.deterministic``: false samples the actions)."""
        t0 = time.time()
        deterministic = OmegaConf.select(self.cfg, "eval.deterministic", default=None)
        res = evaluate_policy(self.eval_env, self.policy, episodes, max_steps=self.cfg.task.max_episode_steps,
                              **({} if deterministic is None else {"deterministic": bool(deterministic)}))
        self.eval_s += time.time() - t0
        out = {f"eval/{k}": v for k, v in res.items()}
        if self.demo_score is not None and self.count.demo_column:
            out[f"eval/demo_{self.metric}"] = self.demo_score
        return out

    def _log(self, values: dict, step: int) -> None:
        """Log a row (:class:`~torchrl_fmirl.training.loggers.RowLogger`: what an earlier process of a
        resumed run sent to wandb or tensorboard is not sent again)."""
        if not self.count.logs_counter:
            values = {k: v for k, v in values.items() if k != self.count.key}
        self._rows.log(values, step)

    # ------------------------------------------------------------------ the end
    def finish(self, title: str, student=None, extra_summary: dict | None = None, *, student_name: str = "student",
               formats: tuple[str, ...] = (".pt2", ".safetensors")) -> dict:
        """The run's final artefacts and line (:func:`~torchrl_fmirl.training.run_end.finish_run`):
        ``<student_name><format>`` of ``student``, ``learning_curve.png``, ``metrics.json`` (its
        ``summary`` updated with ``extra_summary``); returns the summary."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        for collector in self._collectors:
            collector.shutdown()
        self._collectors.clear()
        self._keep_threads()
        return finish_run(self, title, student, extra_summary, student_name=student_name, formats=formats)
