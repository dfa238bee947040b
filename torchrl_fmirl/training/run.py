"""Plumbing shared by the recipes (fmirl_ppo.py, fmirl_sac.py, fm_policy_rl.py): seeding, the
task env with the discriminator's normalization, collector backends, the run directory's
bookkeeping (history, logger, evaluation, atomic checkpoints, resume, final artefacts) and
the non-finite-loss guard. The recipes keep only their training loop.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import logging
import os
import random
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import ClipTransform, ObservationNorm
from tqdm import tqdm

from torchrl_fmirl._validation import require_optional
from torchrl_fmirl.envs import env_settings, make_env, task_spec
from torchrl_fmirl.training.checkpoint import (
    CheckpointWriteError,
    backup_path,
    load_checkpoint_with_fallback,
    load_paired_replay_buffer,
    nan_entries,
    rng_state,
    run_identity,
    save_checkpoint,
    save_checkpoint_and_replay_buffer,
    set_rng_state,
    write_bytes_atomic,
)
from torchrl_fmirl.training.config_schema import check_config
from torchrl_fmirl.training.env_state import collector_state, env_state, set_collector_state, set_env_state
from torchrl_fmirl.training.evaluation import evaluate_policy
from torchrl_fmirl.training.loggers import (
    SentLedger,
    close_logger,
    log_run_artifacts,
    logger_options,
    make_logger,
    plot_learning_curve,
    truncate_csv_logs,
)

NORM_KEY = "observation_norm"  # what the student sees: (obs - loc) / scale, expert statistics
COLLECTOR_BACKENDS = ("direct", "process", "ray")


# Under Hydra (the recipes) the root logger writes to the console and to <run_dir>/<recipe>.log;
# elsewhere TrainingRun adds a console handler (see console_logging)
log = logging.getLogger("torchrl_fmirl")


def console_logging() -> None:
    """Route :data:`log` to stdout when nothing else is configured (outside Hydra), so that the
    run's messages are seen; under Hydra its own handlers (console and run-directory log file)
    already receive them."""
    if logging.getLogger().handlers or log.handlers:
        return
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter("%(message)s"))
    log.addHandler(handler)
    log.setLevel(logging.INFO)


def format_value(value: float | None, metric: str = "") -> str:
    """A score for people, no float32 noise: 3 decimals for a success rate, 1 for a return (its
    std too: ``3,097.6 ± 3.3``); without a metric, 3 decimals below 10 and 1 above."""
    if value is None:
        return "—"
    value = float(value)
    if value != value:
        return "nan"
    if metric == "return":
        return f"{value:,.1f}"
    return f"{value:.3f}" if metric == "success" or abs(value) < 10 else f"{value:,.1f}"


def log_beside_bar(bar, message: str, logger: logging.Logger = log) -> None:
    """``logger.info(message)``; while ``bar`` (a tqdm bar) shows on a terminal, through tqdm's
    logging redirect, so the line prints above the bar instead of onto it."""
    if bar is None or bar.disable:
        logger.info(message)
        return
    from tqdm.contrib.logging import logging_redirect_tqdm

    with logging_redirect_tqdm(loggers=[logging.getLogger(), logger]):
        logger.info(message)


def progress_line(row: dict, total_frames: int, metric: str) -> str:
    """One line per evaluation: frames, speed, the eval score and the discriminator's D on expert
    and agent data (where the run has one), elapsed time."""
    parts = [f"frames {row['frames']:,}/{total_frames:,}"]
    if "time/fps" in row:
        parts.append(f"{row['time/fps']:,.0f} fps")
    key = f"eval/{metric}_mean"
    if key in row:
        parts.append(f"eval {metric} {format_value(row[key], metric)} "
                     f"± {format_value(row.get(f'eval/{metric}_std'), metric)}")
    if "disc/d_expert" in row:
        parts.append(f"D_expert {row['disc/d_expert']:.2f} D_agent {row.get('disc/d_agent', float('nan')):.2f}")
    if "time/elapsed_s" in row:
        parts.append(f"{row['time/elapsed_s'] / 60:.1f} min")
    return " | ".join(parts)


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


def reproducing_command(script: str) -> str:
    """The command that reruns this process with its arguments: ``python <script> ...`` (the
    recipe's path in a checkout) when it was started as a script, the console command
    (``fmirl-ppo ...``) when it was started as one."""
    launcher = Path(sys.argv[0]).name
    head = [launcher] if launcher.startswith("fmirl-") and not launcher.endswith(".py") else ["python", script]
    return " ".join([*head, *sys.argv[1:]])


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
        if _FROM_CLI:  # one line on the console (SystemExit passes Hydra's traceback printer); a caller gets the error
            raise SystemExit(f"{recipe}: {err}") from None
        raise
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    seed_everything(cfg.seed)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    return run_dir, select_device(cfg.get("device", "cpu"))


def recipe_cli(main: Callable[[], Any], recipe: str) -> None:
    """A recipe's console command (``fmirl-ppo`` ...): ``--resume RUN_DIR`` rewritten into the
    run's saved overrides (and its ``--config-dir``), then the recipe's Hydra ``main``."""
    global _FROM_CLI
    os.environ.setdefault("WANDB_SILENT", "true")
    if any(a in ("--help", "-h") for a in sys.argv[1:]):  # Hydra's help, which follows, knows no --resume
        print(resume_help(recipe))
    sys.argv = rewrite_resume_flag(sys.argv, recipe=recipe)
    _FROM_CLI = True
    main()


def resume_env_line(backend: str, seed: int) -> str:
    """What a resume without saved env state says: process/Ray workers never save it; a direct-backend
    run lacks it only in a checkpoint written before env state was saved."""
    why = ("the checkpoint holds no env state (written by an older version)" if backend == "direct"
           else f"the {backend} backend's workers do not save their env state; only collector.backend=direct "
                "resumes exactly")
    return f"resume: the training envs restart from new episodes (seed {seed}): {why}"


def resume_help(recipe: str) -> str:
    """The lines ``--help`` prints before Hydra's own: the flags the command adds to Hydra's."""
    command = f"fmirl-{recipe.replace('fmirl_', '').replace('_rl', '').replace('_', '-')}"
    return (f"{command} (python recipes/{recipe}.py) [--resume RUN_DIR] [--config-dir DIR] [KEY=VALUE ...]\n\n"
            "  --resume RUN_DIR   continue a killed run from its last good checkpoint, with the overrides it\n"
            "                     was started with (further KEY=VALUE overrides may change e.g. the logger)\n"
            "  --config-dir DIR   a folder of task presets of your own (task=<name>); a run started with one\n"
            "                     names it again on --resume\n")


_FROM_CLI = False  # set by recipe_cli: a config error ends the command with one line, not a traceback


@dataclasses.dataclass
class TaskEnvFactory:
    """A picklable env constructor (for process and Ray collector workers): the task's env,
    then a torchrl ``ObservationNorm`` writing :data:`NORM_KEY` with the expert statistics
    ``loc``/``scale``, then clipping of the executed action to the env's bounds. ``backend``:
    how ``num_envs > 1`` copies are batched (:func:`~torchrl_fmirl.envs.make_env`: ``"serial"``
    or ``"vector"``, the same transitions)."""

    task: str
    knobs: Mapping[str, Any]
    num_envs: int
    seed: int
    loc: torch.Tensor
    scale: torch.Tensor
    backend: str = "serial"

    def __call__(self):
        if self.backend == "lean" and self.num_envs > 1:  # ObservationNorm and the clip inline too
            from torchrl_fmirl.envs.lean import LeanVectorEnv

            env = LeanVectorEnv(self.task, self.num_envs, dict(self.knobs),
                                observation_norm=(self.loc, self.scale, NORM_KEY))
            low, high = env.action_spec.space.low, env.action_spec.space.high
            if (low == low.min()).all() and (high == high.max()).all():
                env.action_clip = (float(low.min()), float(high.max()))
            env.set_seed(self.seed)
            return env
        env = make_env(self.task, num_envs=self.num_envs, seed=self.seed, backend=self.backend, **dict(self.knobs))
        env.append_transform(ObservationNorm(loc=self.loc.clone(), scale=self.scale.clone(),
                                             in_keys=["observation"], out_keys=[NORM_KEY], standard_normal=True))
        low, high = env.action_spec.space.low, env.action_spec.space.high
        if (low == low.min()).all() and (high == high.max()).all():  # ClipTransform takes scalars
            env.append_transform(ClipTransform(in_keys_inv=["action"], low=float(low.min()), high=float(high.max())))
        return env


def env_factory(cfg: DictConfig, normalization: ObservationNorm, num_envs: int, seed: int) -> TaskEnvFactory:
    """:class:`TaskEnvFactory` of ``cfg.task.name`` with ``cfg.env.knobs`` and the statistics of
    ``normalization`` (e.g. ``discriminator.observation_norm()``); ``speed.env_backend`` (where the
    config has it) picks how the copies are batched (serial | vector | lean, the same transitions)."""
    backend = OmegaConf.select(cfg, "speed.env_backend", default="serial")
    if backend not in ("serial", "vector", "lean"):
        raise ValueError(f"config: speed.env_backend must be serial, vector or lean, got {backend!r}")
    return TaskEnvFactory(cfg.task.name, task_knobs(cfg), num_envs, seed,
                          normalization.loc.detach().cpu(), normalization.scale.detach().cpu(), backend)


def task_knobs(cfg: DictConfig) -> dict:
    """``cfg.env.knobs`` as a plain dict (interpolations resolved; ``{}`` where the config has none):
    the knobs every env of the run is built with."""
    knobs = OmegaConf.select(cfg, "env.knobs", default=None)
    return cast(dict, OmegaConf.to_container(knobs, resolve=True)) if knobs is not None else {}


def run_env_settings(cfg: DictConfig) -> dict:
    """What a run's ``metrics.json`` records as ``summary.env``, as JSON values: the task's
    registered gymnasium id (versioned when its dynamics change), the knobs given, and
    :func:`~torchrl_fmirl.envs.env_settings`, the builder's arguments with its defaults. The config
    holds only the knobs given, so this is what tells a later reader that a default changed under
    an unchanged config (``benchmarks/learning.py`` keeps such runs apart)."""
    knobs = task_knobs(cfg)
    record = {"gym_id": task_spec(cfg.task.name).gym_id, "knobs": knobs,
              "settings": env_settings(cfg.task.name, **knobs)}
    return json.loads(json.dumps(record, default=str))


def env_record_changes(recorded: Mapping | None, now: Mapping | None) -> dict[str, list]:
    """``{name: [then, now]}`` for the gym id and each builder setting two :func:`run_env_settings`
    records both have and disagree on; empty where either is missing (a run from before the
    record) or a setting is on one side only (a knob added or removed since)."""
    if not recorded or not now:
        return {}
    then_, now_ = ({"gym_id": e.get("gym_id"), **(e.get("settings") or {})} for e in (recorded, now))
    return {k: [then_[k], now_[k]] for k in sorted(then_.keys() & now_.keys()) if then_[k] != now_[k]}


def env_change_refusal(what: str, recorded: Mapping | None, now: Mapping | None) -> str | None:
    """Why resuming ``what`` (a run whose checkpoint recorded the env ``recorded``) with code that
    builds ``now`` is refused, or ``None`` where :func:`env_record_changes` finds no difference: the
    resumed part would otherwise train on another task than the part before it."""
    changed = env_record_changes(recorded, now)
    if not changed:
        return None
    return (f"{what}: this code builds the run's env differently ("
            + ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in changed.items())
            + "), so the resumed part would train on another task; resume it with the code it ran at "
            "(its cell.json or hydra/ files name the command) or start a new run")


def load_task_demonstrations(cfg: DictConfig, **kwargs) -> TensorDictBase:
    """``load_demonstrations(cfg.demos.name, env=<the task's env>, **subset_options(cfg.demos))``:
    the demonstrations checked against the env of ``cfg.task.name`` (with ``cfg.env.knobs``)
    before any model is built from them: observation/action shapes and dtypes, and actions
    inside the action space, each failing with a message naming the set (instead of a shape
    error deep inside torch). ``kwargs`` override the subset options."""
    from torchrl_fmirl.data import load_demonstrations, subset_options

    knobs = task_knobs(cfg)
    probe = make_env(cfg.task.name, **knobs)
    try:
        try:
            return load_demonstrations(cfg.demos.name, env=probe, **{**subset_options(cfg.demos), **kwargs})
        except ValueError as err:
            if str(cfg.demos.name) in str(err):
                raise
            raise ValueError(f"demos.name={cfg.demos.name} does not fit task={cfg.task.name}: {err}") from None
    finally:
        probe.close()


# the summary's ``demo_anchor``: its ``demo_score`` covers the episodes the run trained on
# (task_demonstration_score); summaries without it hold the whole set's metadata mean
DEMO_ANCHOR = "subset"


def task_demonstration_score(cfg: DictConfig) -> float | None:
    """The level of the demonstrations this run learns from (``cfg.task.metric`` over the episodes
    of ``cfg.demos``' subset, :func:`torchrl_fmirl.data.demonstration_score`): the run's
    ``demo_score``, the "1" of its normalized score; ``None`` for a set that does not record the
    metric (no rewards or no success flags)."""
    from torchrl_fmirl.data import demonstration_score, subset_options

    try:
        return demonstration_score(cfg.demos.name, cfg.task.metric, **subset_options(cfg.demos))
    except ValueError as err:
        if "is unknown" in str(err):
            return None
        raise


def make_collector(
    create_env_fn: Callable,
    policy,
    *,
    frames_per_batch: int,
    total_frames: int,
    backend: str = "direct",
    num_workers: int = 1,
    device: torch.device | str = "cpu",
    **kwargs,
):
    """A torchrl collector yielding batches of ``frames_per_batch`` frames.

    - ``"direct"``: ``Collector`` in this process (the default; one batched env).
    - ``"process"``: ``Collector(num_collectors=num_workers)`` — torchrl's ``MultiSyncCollector``,
      each worker process with its own env copy, batches of ``frames_per_batch`` in total.
    - ``"ray"``: ``Collector(backend="ray")`` — torchrl's ``RayCollector``; workers are Ray actors
      (a local instance on loopback is started if none runs; set ``RAY_ADDRESS`` to use a cluster).

    In every backend the learned reward is computed in the trainer process, where the
    discriminator lives (the recipes relabel each batch after it arrives), so workers only run
    the student; ``collector.update_policy_weights_()`` after each update sends them its weights.
    """
    if backend not in COLLECTOR_BACKENDS:
        raise ValueError(f"config: collector.backend must be one of {COLLECTOR_BACKENDS}, got {backend!r}")
    if num_workers < 1:
        raise ValueError(f"config: collector.num_workers must be >= 1, got {num_workers}")
    common = dict(frames_per_batch=frames_per_batch, total_frames=total_frames, **kwargs)
    if backend == "direct":
        return Collector(create_env_fn, policy, device=device, auto_register_policy_transforms=False, **common)
    if backend == "process":
        # atomic: workers keep a private copy and see new weights only at update_policy_weights_(),
        # never a half-applied optimizer step
        from torchrl.weight_update import SharedMemWeightSyncScheme

        return Collector([create_env_fn] * num_workers, policy, num_collectors=num_workers, sync=True,
                         device=device, auto_register_policy_transforms=False,
                         weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)}, **common)
    ray = require_optional("ray", "ray", "collector.backend=ray")

    collector = Collector(
        [create_env_fn] * num_workers, policy, backend="ray", weight_updater=_object_store_weight_updater(),
        num_collectors=num_workers, sync=True,
        backend_options={
            # joins RAY_ADDRESS's cluster if set, else starts a local instance
            "ray_init_config": None if ray.is_initialized() else {
                "num_cpus": num_workers, "include_dashboard": False, "log_to_driver": False},
            "remote_configs": {"num_cpus": 1, "num_gpus": 0, "memory": 2 * 1024 ** 3},
            "collector_kwargs": {"auto_register_policy_transforms": False},
        },
        **common,
    )
    # the workers start from a copy of the trainer's student
    return collector


def _object_store_weight_updater():
    """torchrl's Ray object-store weight updater (``ray.put`` of the weights, one remote call per
    worker), built lazily from the collector it is registered with. RayCollector's default
    ``RayWeightSyncScheme`` rendezvouses over a gloo process group with a fixed 60 s timeout,
    which workers miss on a loaded machine (``DistStoreError: wait timeout``); the object store
    has no such rendezvous."""
    from torchrl.collectors.weight_update import RayWeightUpdater

    class ObjectStoreWeightUpdater(RayWeightUpdater):
        def __init__(self):
            self.max_interval = 0

        def register_collector(self, collector):
            super().register_collector(collector)
            self.policy_weights = collector.policy_weights
            self.remote_collectors = collector.remote_collectors
            self._batches_since_weight_update = [0] * len(self.remote_collectors)

    return ObjectStoreWeightUpdater


class NonFiniteLossError(FloatingPointError):
    """A loss (or a state about to be checkpointed) became NaN/inf. The last good checkpoint is
    never written over: it stays as it was, and the message says where it is."""


def guarded_total_loss(losses: TensorDictBase, what: str, iteration: int, on_error: Callable[[], Any]):
    """Sum of the ``loss_*`` entries; if any is NaN/inf, call ``on_error()`` (which must not write
    over the last good checkpoint; it may return a sentence saying where the last good state
    is) and stop the run naming the quantity and the iteration."""
    terms = {k: cast(torch.Tensor, v) for k, v in losses.items() if k.startswith("loss_")}
    if not terms:
        raise ValueError(f"{what}: the loss module returned no loss_* entries (keys: {list(losses.keys())})")
    for key, value in terms.items():
        if not torch.isfinite(value).all():
            where = on_error()
            raise NonFiniteLossError(
                f"{what}: {key} = {float(value.detach())} at iteration {iteration}; "
                + (where if isinstance(where, str) else "no checkpoint was written over")
            )
    return sum(terms.values())


# names of the tensors of a nested state holding NaN (+-inf is legit: unbounded action spaces); the
# checkpoint loader's own check, used by the NaN guard before a checkpoint is written
non_finite_entries = nan_entries


# ---------------------------------------------------------------- run-directory ownership
_RESUME_REQUESTED: set[str] = set()  # run directories named by --resume in this process
_EMPTY_BUFFER_ALLOWED: set[str] = set()  # ... and by --allow-empty-buffer
_LOCKS: dict[str, int] = {}  # run directory -> fd holding its lock (kept for the process' life)
RUN_MARKERS = ("checkpoint.pt", "checkpoint.prev.pt", "metrics.json")


def _key(run_dir) -> str:
    return str(Path(run_dir).resolve())


def acquire_run_lock(run_dir) -> Path:
    """Hold ``run_dir/.lock`` (``fcntl.flock``, released when the process exits, even by
    ``kill -9``) for this process; a second process on the same run directory fails naming it
    and the holder's pid."""
    import fcntl

    run_dir = Path(run_dir)
    key = _key(run_dir)
    lock = run_dir / ".lock"
    if key in _LOCKS:
        return lock
    run_dir.mkdir(parents=True, exist_ok=True)
    check_no_links(run_dir)
    try:  # O_NOFOLLOW: a .lock that is a link is refused, never truncated through
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as err:
        raise RuntimeError(f"run directory {run_dir}: cannot open its lock file {lock} ({err.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        try:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
        finally:
            os.close(fd)
        raise RuntimeError(
            f"run directory {run_dir} is in use by another process (pid {holder} holds {lock}); "
            "two processes on one run directory would interleave its checkpoints and logs") from None
    os.ftruncate(fd, 0)
    os.write(fd, str(os.getpid()).encode())
    _LOCKS[key] = fd
    return lock


def check_no_links(run_dir) -> None:
    """Refuse a run directory holding a symbolic link whose target lies outside it.

    A run writes, appends to and replaces files in its directory (the lock, logs, CSVs, metrics,
    plots, checkpoints); a link placed there by whoever made the directory would carry those
    writes to its target. Links that stay inside (wandb's ``latest-run`` and log links) are
    harmless; the directory itself may be a link the user made."""
    root = Path(run_dir)
    inside = Path(os.path.realpath(root))
    for folder, dirs, files in os.walk(root, followlinks=False):
        for name in (*dirs, *files):
            path = Path(folder) / name
            if path.is_symlink() and not Path(os.path.realpath(path)).is_relative_to(inside):
                raise RuntimeError(
                    f"run directory {root}: {path} is a symbolic link to {os.readlink(path)}, outside the run "
                    "directory; a run writes only inside its directory, and a write through the link would land "
                    "there: remove the link or use another run directory")


def holds_a_run(run_dir) -> str | None:
    """The file showing ``run_dir`` already holds a run (a checkpoint or final metrics), if any."""
    return next((m for m in RUN_MARKERS if (Path(run_dir) / m).exists()), None)


class TrainingRun:
    """Bookkeeping of one run directory, shared by the recipes.

    Args:
        cfg: the resolved Hydra config (``logger``, ``task.metric``, ``eval``, ``algorithm``).
        run_dir: the run directory (Hydra's output dir).
        script: the recipe's path, for the reproducing command in ``metrics.json``.
        state: name → object with ``state_dict``/``load_state_dict`` (modules, optimizers,
            transforms) saved in every checkpoint.
        eval_env, policy: unbatched env and policy of :meth:`evaluate`.
        demo_score: the demonstrations' mean of the task metric (logged next to eval scores).
        replay_buffer: an off-policy recipe's replay buffer, saved with every checkpoint as its
            pair (:func:`~torchrl_fmirl.training.checkpoint.save_checkpoint_and_replay_buffer`:
            ``replay_buffer_dir.frames-<F>.<id>`` beside ``checkpoint.pt``) and refilled by
            :meth:`resume` from the buffer of the checkpoint it loads, never another one's.
        replay_buffer_dir: where the buffer goes (default ``run_dir / "replay_buffer"``).
        allow_empty_buffer: on :meth:`resume`, when the loaded checkpoint's buffer is missing,
            continue with an empty buffer (a warning) instead of raising
            :class:`~torchrl_fmirl.training.checkpoint.ReplayBufferMismatchError`; ``None``: as
            the command line asked (``--resume RUN_DIR --allow-empty-buffer``).

    Attributes ``frames``, ``iteration``, ``history`` (list of logged rows) are restored by
    :meth:`resume`.

    Exact resume (direct collector backend): each checkpoint also holds the state of the
    collector's envs and its pending step (:func:`~torchrl_fmirl.training.env_state.collector_state`)
    and the eval env's state; :meth:`resume` restores the eval env, :meth:`make_collector` puts
    the saved envs and pending step into the new collector and :meth:`start` the global RNGs, so
    a resumed run continues bit for bit as the uninterrupted one would have.
    """

    def __init__(self, cfg: DictConfig, run_dir: Path, *, script: str, state: dict[str, Any], eval_env,
                 policy, demo_score: float | None = None, allow_resume: bool | None = None, replay_buffer=None,
                 replay_buffer_dir: str | os.PathLike | None = None, allow_empty_buffer: bool | None = None):
        console_logging()
        reserved = {"frames", "iteration", "history", "rng", "collector", "eval_env", "transient",
                    "replay_buffer", "env"} & set(state)
        if reserved:
            raise ValueError(f"TrainingRun: state names {sorted(reserved)} are reserved for the run's counters")
        self.cfg, self.run_dir, self.script, self.state = cfg, Path(run_dir), script, state
        # None: as the command line asked (--resume RUN_DIR, see rewrite_resume_flag)
        self.allow_resume = _key(run_dir) in _RESUME_REQUESTED if allow_resume is None else allow_resume
        self.replay_buffer = replay_buffer
        self.replay_buffer_dir = (Path(replay_buffer_dir) if replay_buffer_dir is not None
                                  else self.run_dir / "replay_buffer")
        self.allow_empty_buffer = (_key(run_dir) in _EMPTY_BUFFER_ALLOWED if allow_empty_buffer is None
                                   else allow_empty_buffer)
        acquire_run_lock(self.run_dir)
        marker = holds_a_run(self.run_dir)
        if marker and not self.allow_resume:
            raise RuntimeError(
                f"run directory {self.run_dir} already holds a run ({marker}); a fresh run would take over its "
                f"history under a new config. Continue it with --resume {self.run_dir}, or choose another "
                "hydra.run.dir")
        self.eval_env, self.policy = eval_env, policy
        self.metric = cfg.task.metric
        # summary.env, checked on --resume (None: a config without a task, as in unit tests)
        self.env_record = run_env_settings(cfg) if OmegaConf.select(cfg, "task.name") else None
        # recorded in every checkpoint, checked on --resume: a checkpoint of another recipe / method / student
        # (a SAC run's into a PPO run) is refused instead of its state being skipped
        self.identity = run_identity(script, cfg)
        self.demo_score = demo_score
        self.frames, self.iteration = 0, 0
        self.history: list[dict] = []
        self.ckpt_path = self.run_dir / "checkpoint.pt"
        self.logger = make_logger(cfg.logger.backend, self.run_dir, cfg.logger.exp_name, cfg.logger.project,
                                  cast(dict, OmegaConf.to_container(cfg, resolve=True)), **logger_options(cfg))
        # wandb cannot take rows back: (step, key) pairs already sent by this run's processes
        self._sent = SentLedger(self.run_dir / "logs" / "wandb_sent.tsv") if cfg.logger.backend == "wandb" else None
        self._last_good = (0, 0)
        self._collector = None  # the direct backend's collector, whose state goes into checkpoints
        self._collectors: list = []  # every collector made here, shut down by finish()
        self._bar = None  # the progress bar of the loop (start() to finish())
        self._resumed_rng = None  # the checkpoint's RNG states, put back again right before the loop
        self._resumed_collector = None  # the checkpoint's collector state, for make_collector
        self.resumed = False
        self.next_eval = cfg.eval.interval_frames
        self._t_start, self._start_frames, self._elapsed_before = time.time(), 0, 0.0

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
        if not (self.ckpt_path.exists() or backup_path(self.ckpt_path).exists()):
            if self.allow_resume:
                dropped = truncate_csv_logs(self.run_dir, -1)
                log.info(f"resume: {self.run_dir} holds no checkpoint yet (killed before the first one); restarting "
                      "the run from scratch" + (f", dropped {dropped} CSV row(s)" if dropped else ""))
            return False
        if not self.allow_resume:
            raise RuntimeError(f"run directory {self.run_dir} holds a checkpoint; continue it with "
                               f"--resume {self.run_dir}")
        ckpt, used = load_checkpoint_with_fallback(self.ckpt_path, required=("frames", "iteration", "history", "rng"),
                                                   set_aside_unusable=True, **self.identity)
        refusal = env_change_refusal(f"--resume {self.run_dir}", ckpt.get("env"), self.env_record)
        if refusal:
            raise RuntimeError(refusal)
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
        self.frames, self.iteration, self.history = ckpt["frames"], ckpt["iteration"], ckpt["history"]
        set_rng_state(ckpt["rng"])
        for name, attrs in ckpt.get("transient", {}).items():  # checkpoints of older versions: plain attributes
            if self.state.get(name) is not None:
                for attr, value in attrs.items():
                    setattr(self.state[name], attr, value.clone())
        if ckpt.get("eval_env") and self.eval_env is not None:
            set_env_state(self.eval_env, ckpt["eval_env"])
        self._resumed_rng, self._resumed_collector = ckpt["rng"], ckpt.get("collector") or None
        self.resumed = True
        dropped = truncate_csv_logs(self.run_dir, self.frames)
        log.info(f"resumed {self.run_dir} at frame {self.frames} (iteration {self.iteration}) from {used.name}"
              + (f"; replay buffer: {len(self.replay_buffer)} transitions from {buffer_from.name}"
                 if buffer_from else "")
              + (f"; dropped {dropped} CSV row(s) logged after that checkpoint" if dropped else ""))
        return True

    def _state(self, frames: int | None = None, iteration: int | None = None) -> dict:
        state = {
            **{name: obj.state_dict() if obj is not None else {} for name, obj in self.state.items()},
            "frames": self.frames if frames is None else frames,
            "iteration": self.iteration if iteration is None else iteration,
            "history": self.history, "rng": rng_state(), "env": self.env_record,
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
        written over them: :class:`NonFiniteLossError` instead."""
        state = self._state(frames, iteration)
        bad = [n for name in self.state for n in non_finite_entries(state[name], name)]
        if bad:
            raise NonFiniteLossError(
                f"the state at iteration {self.iteration} holds NaN ({', '.join(bad[:5])}"
                f"{', ...' if len(bad) > 5 else ''}); {self._keep_last_good(state)}")
        try:
            if self.replay_buffer is not None:
                save_checkpoint_and_replay_buffer(state, self.ckpt_path, self.replay_buffer, self.replay_buffer_dir,
                                                  **self.identity)
            else:
                save_checkpoint(state, self.ckpt_path, **self.identity)
        except CheckpointWriteError as err:  # disk full, read-only: one line on the console, the last state kept
            if _FROM_CLI:
                raise SystemExit(str(err)) from None
            raise

    def _lr_key(self, what: str | None) -> str:
        """The learning-rate key of the optimizer behind ``what`` (``discriminator``, ``sac``,
        ``ppo``, ...) in this run's config, for the NaN guard's advice; the student's otherwise."""
        present = [k for k in ("discriminator.lr", "sac.lr", "ppo.lr", "optim.lr")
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
                ckpt, used = load_checkpoint_with_fallback(self.ckpt_path, required=("frames",), **self.identity)
                good = (f"the last good checkpoint {used} (frame {ckpt['frames']}, iteration "
                        f"{ckpt.get('iteration')}) was not written over; resume from it with --resume "
                        f"{self.run_dir} after fixing the cause (e.g. a lower learning rate: "
                        f"--resume {self.run_dir} {self._lr_key(what)}=...)")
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
        """Call once before the loop: logs the untrained policy's score on a fresh run and
        starts the clocks."""
        if self.frames == 0:
            if not self.history:
                self.history.append({"frames": 0, "iteration": 0})
            self.history[0].update({"time/elapsed_s": 0.0, **self.evaluate(self.cfg.eval.episodes)})
            self._log(self.history[0], 0)
        interval = self.cfg.eval.interval_frames
        self.next_eval = (self.frames // interval + 1) * interval
        if self._resumed_rng is not None:  # the RNGs as the checkpoint left them, right before the loop
            set_rng_state(self._resumed_rng)
            self._resumed_rng = None
        self._t_start, self._start_frames = time.time(), self.frames
        self._elapsed_before = self.history[-1].get("time/elapsed_s", 0.0) if self.history else 0.0
        # on a terminal only (disable=None); elsewhere each evaluation logs a progress line
        self._bar = tqdm(total=self.cfg.collector.total_frames, initial=self.frames, unit="frames",
                         dynamic_ncols=True, disable=None)

    @property
    def done(self) -> bool:
        return self.frames >= self.cfg.collector.total_frames

    def _keep_threads(self) -> None:
        # torchrl's SerialEnv.close() (the collector calls it around its last batch) resets torch
        # to the default thread count, which oversubscribes small machines: restore cfg.threads
        if self.cfg.get("threads") and torch.get_num_threads() != int(self.cfg.threads):
            torch.set_num_threads(int(self.cfg.threads))

    def begin_iteration(self, num_frames: int) -> dict:
        """Count a new batch of ``num_frames``; returns the iteration's row to fill. A
        non-finite loss in this iteration saves the state as it was before the batch."""
        self._keep_threads()
        self._last_good = (self.frames, self.iteration)
        self.iteration += 1
        self.frames += num_frames
        self._t_iter = time.time()
        return {"frames": self.frames, "iteration": self.iteration}

    def total_loss(self, losses: TensorDictBase, what: str):
        return guarded_total_loss(losses, what, self.iteration, functools.partial(self._keep_last_good, what=what))

    def end_iteration(self, row: dict, show: Mapping[str, str] | None = None) -> dict:
        """Add timing, evaluate when due, log, checkpoint when due, advance the progress bar;
        returns ``row``. The bar shows fps and the last evaluation, plus ``show``'s entries
        (label → key of ``row``, e.g. ``{"D_exp": "disc/d_expert"}``)."""
        now = time.time()
        row["time/iteration_s"] = now - self._t_iter
        row["time/fps"] = (self.frames - self._start_frames) / max(1e-9, now - self._t_start)
        row["time/elapsed_s"] = self._elapsed_before + now - self._t_start
        evaluated = self.frames >= self.next_eval or self.done
        if evaluated:
            row.update(self.evaluate(self.cfg.eval.episodes if not self.done else self.cfg.eval.final_episodes))
            interval = self.cfg.eval.interval_frames
            self.next_eval = (self.frames // interval + 1) * interval
        self.history.append(row)
        if evaluated:  # a progress bar needs a terminal; this line reaches logs and batch jobs too
            log_beside_bar(self._bar, progress_line(row, self.cfg.collector.total_frames, self.metric))
        self._log(row, self.frames)
        if self.iteration % self.cfg.checkpoint.interval_batches == 0 or self.done:
            self.checkpoint()
        if self._bar is not None and not self._bar.disable:  # no terminal: nothing to show
            self._bar.update(self.frames - self._bar.n)
            extra = {label: f"{row.get(key, float('nan')):.3g}" for label, key in (show or {}).items()}
            self._bar.set_postfix({"fps": f"{row['time/fps']:.0f}", f"eval_{self.metric}": f"{self.last_eval:.3g}",
                                   **extra})
        return row

    @property
    def last_eval(self) -> float:
        key = f"eval/{self.metric}_mean"
        return next((r[key] for r in reversed(self.history) if key in r), float("nan"))

    def evaluate(self, episodes: int) -> dict:
        res = evaluate_policy(self.eval_env, self.policy, episodes, max_steps=self.cfg.task.max_episode_steps)
        out = {f"eval/{k}": v for k, v in res.items()}
        if self.demo_score is not None:
            out[f"eval/demo_{self.metric}"] = self.demo_score
        return out

    def _log(self, values: dict, step: int) -> None:
        """Log a row. CSV rows after the checkpoint are dropped on resume and logged again; wandb
        cannot drop rows, so a (step, key) already sent by an earlier process of this run (the
        iterations a resumed run redoes, with identical values) is not sent again."""
        if self.logger is None:
            return
        fresh = {}
        for k, v in values.items():
            if self._sent is not None:
                if (step, k) in self._sent:
                    continue
                self._sent.add(step, k)  # before sending: a kill in between loses it, never duplicates it
            fresh[k] = float(v)
        if fresh:  # one call per row: one wandb history step, not one per key
            self.logger.log_metrics(fresh, step=step)

    # ------------------------------------------------------------------ the end
    def finish(self, title: str, student=None, extra_summary: dict | None = None) -> dict:
        """Write ``student.pt2`` (if ``student`` is given: a module mapping raw observations to
        actions), ``learning_curve.png`` and ``metrics.json`` (its ``summary`` updated with
        ``extra_summary``); print the final scores."""
        from torchrl_fmirl.training.export import export_student

        if self._bar is not None:
            self._bar.close()
            self._bar = None
        for collector in self._collectors:
            collector.shutdown()
        self._collectors.clear()
        self._keep_threads()

        final = {k: v for k, v in self.history[-1].items() if k.startswith("eval/")} if self.history else {}
        if not final:
            final = self.evaluate(self.cfg.eval.final_episodes)
        if student is not None:  # the program (torch.export) and the weights with their architecture (no code)
            export_student(student, self.run_dir / "student.pt2")
            export_student(student, self.run_dir / "student.safetensors")
        plot_learning_curve(self.history, self.run_dir / "learning_curve.png", self.metric, title=title)
        untrained = self.history[0].get(f"eval/{self.metric}_mean") if self.history else None
        summary = {
            "algorithm": self.cfg.algorithm, "task": self.cfg.task.name, "seed": self.cfg.seed,
            "frames": self.frames, "metric": self.metric, "final": final, "demo_score": self.demo_score,
            "demo_anchor": DEMO_ANCHOR,
            "untrained_score": untrained,
            "minutes": self.history[-1].get("time/elapsed_s", 0.0) / 60 if self.history else 0.0,
            "command": reproducing_command(self.script), "env": self.env_record,
            **(extra_summary or {}),
        }
        write_bytes_atomic(self.run_dir / "metrics.json",
                           json.dumps({"summary": summary, "history": self.history}, indent=1).encode())
        log_run_artifacts(self.logger, f"{self.cfg.logger.exp_name}-student",
                          [self.run_dir / "student.pt2", self.run_dir / "student.safetensors",
                           self.run_dir / "metrics.json"])
        close_logger(self.logger)
        log.info(final_line(final, self.metric, self.cfg.eval.final_episodes, untrained, self.demo_score))
        log.info(f"run directory: {self.run_dir}")
        return summary


def final_line(final: dict, metric: str, episodes: int, untrained: float | None, demo_score: float | None) -> str:
    """The run's last line: the deterministic policy's score (± std over episodes), the return when
    the metric is not the return, the untrained policy's and the demonstrations' scores."""
    m = metric
    text = (f"final eval ({episodes} episodes, deterministic policy): {m} "
            f"{format_value(final.get(f'eval/{m}_mean'), m)} ± {format_value(final.get(f'eval/{m}_std'), m)}")
    if m != "return" and "eval/return_mean" in final:
        text += f" | return {format_value(final['eval/return_mean'])}"
    return text + f" | untrained {format_value(untrained, m)} | demonstrations {format_value(demo_score, m)}"


# overrides a resumed run applies (read from the config after the checkpoint is loaded, or put
# back over the loaded optimizer state); any other key given with --resume is refused, because
# the checkpoint (weights, loss-module buffers, RNG) would silently win over it
RESUME_MUTABLE = (
    "ppo.lr", "discriminator.lr", "sac.lr", "optim.lr", "ppo.epochs", "optim.epochs", "ppo.max_grad_norm",
    "optim.max_grad_norm", "collector.total_frames", "eval.interval_frames", "eval.episodes", "eval.final_episodes",
    "checkpoint.interval_batches", "threads", "device", "compile", "logger.backend",
)
_OVERRIDE = __import__("re").compile(r"^([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z0-9_]+)*)=(.*)$", __import__("re").S)


def _parse_override(override, recipe: str, where: str) -> tuple[str, str]:
    """``(key, value)`` of a ``key=value`` override the recipe's schema knows; anything else
    (``+``/``~`` additions and deletions, ``hydra.*`` keys such as callbacks, ``${...}``
    interpolations and resolvers, ``_target_``) raises ``SystemExit`` naming ``where``."""
    from torchrl_fmirl.training.config_schema import is_known_key

    if not isinstance(override, str):
        raise SystemExit(f"--resume: {where}: entry {override!r} is not a key=value string; refused")
    m = _OVERRIDE.match(override)
    if not m:
        raise SystemExit(f"--resume: {where}: override {override!r} refused: only plain key=value overrides of "
                         "known keys are replayed (no +/~ additions or deletions)")
    key, value = m.groups()
    if key.split(".")[0] == "hydra" or "_target_" in override or "${" in value:
        raise SystemExit(f"--resume: {where}: override {override!r} refused: hydra.* keys, _target_ and ${{...}} "
                         "interpolations are never replayed from a run directory (they can run code)")
    if recipe in __import__("torchrl_fmirl.training.config_schema", fromlist=["SCHEMAS"]).SCHEMAS \
            and not is_known_key(recipe, key):
        hint = ("; a discriminator kind of your own must be registered (register_discriminator_kind) in the "
                "process that resumes the run") if key.startswith("discriminator.") else ""
        raise SystemExit(f"--resume: {where}: override {override!r} refused: {key!r} is not a key of "
                         f"recipes/{recipe}.py's config schema{hint}")
    return key, value


_OPTION_NAME = __import__("re").compile(r"^[A-Za-z0-9_]+$")


def recipe_config_dir(script: str | None) -> Path | None:
    """The folder of the recipes' own Hydra configs: beside ``script`` when it is a recipe file of
    a checkout, else the installed ``torchrl_fmirl.recipes.config`` package's folder."""
    if script and script.endswith(".py") and (Path(script).parent / "config").is_dir():
        return Path(script).parent / "config"
    import importlib.util

    spec = importlib.util.find_spec("torchrl_fmirl.recipes.config")
    locations = list(spec.submodule_search_locations or []) if spec else []
    return Path(locations[0]) if locations else None


def check_group_choice(key: str, value: str, recipe: str, where: str, config_dirs: Sequence[Path]) -> None:
    """A recorded or repeated group choice (``task=...``) must name an option of the group: a
    plain name (no path separator, no ``..``) with a ``<group>/<name>.yaml`` in the recipes' configs
    or in the ``--config-dir`` named on this command line. A run directory is someone else's data:
    a choice such as ``task=../../runs/X/presets/evil`` would load a preset from it, and a preset
    can set ``hydra.*`` keys (callbacks) that run code."""
    from torchrl_fmirl.training.config_schema import GROUPS

    if key not in GROUPS.get(recipe, ()):
        return
    if not _OPTION_NAME.match(value):
        raise SystemExit(f"--resume: {where}: group choice {key}={value!r} refused: an option is a plain name "
                         "(letters, digits, _), never a path")
    if not any((d / key / f"{value}.yaml").is_file() for d in config_dirs):
        raise SystemExit(f"--resume: {where}: group choice {key}={value!r} refused: no {key}/{value}.yaml among the "
                         f"recipe's configs or the --config-dir named on this command line "
                         f"({', '.join(str(d) for d in config_dirs) or 'none found'})")


def _split_config_dir(args: Sequence[str]) -> tuple[str | None, list[str]]:
    """``(config_dir, others)``: Hydra's ``--config-dir DIR`` (also ``--config-dir=DIR``, ``-cd DIR``
    and the abbreviations argparse accepts, the last one winning as in argparse) taken out of
    ``args``; the other arguments in their order."""
    config_dir, others, i = None, [], 0
    while i < len(args):
        flag, eq, value = args[i].partition("=")
        if flag == "-cd" or (len(flag) > len("--config-") and "--config-dir".startswith(flag)):
            if not eq:
                if i + 1 >= len(args):
                    raise SystemExit(f"{args[i]} needs a directory")
                i, value = i + 1, args[i + 1]
            config_dir = value
        else:
            others.append(args[i])
        i += 1
    return config_dir, others


def recorded_config_dir(run_dir) -> str | None:
    """The ``--config-dir`` a run was started with: Hydra records its search path in the run's
    ``hydra/hydra.yaml`` (``hydra.runtime.config_sources``; ``--config-dir`` is the ``file`` source of
    provider ``command-line``, made absolute). Read as YAML data; only that path is taken from it.
    None when the run had none (or has no ``hydra/hydra.yaml``)."""
    import yaml

    path = Path(run_dir) / "hydra" / "hydra.yaml"
    if not path.is_file():
        return None
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise SystemExit(  # noqa: B904  (the message carries the YAML error; no traceback is shown)
            f"--resume: {path}: not plain YAML data ({' '.join(str(err).split())[:200]}); refused")
    sources = data
    for key in ("hydra", "runtime", "config_sources"):
        sources = sources.get(key) if isinstance(sources, dict) else None
    if sources is None:
        return None
    if not isinstance(sources, list) or not all(isinstance(x, dict) for x in sources):
        raise SystemExit(f"--resume: {path}: hydra.runtime.config_sources is not a list of sources; refused")
    dirs = [x.get("path") for x in sources if x.get("provider") == "command-line"]
    if not dirs:
        return None
    if len(dirs) > 1 or not isinstance(dirs[0], str) or not os.path.isabs(dirs[0]) or any(
            x.get("schema") != "file" for x in sources if x.get("provider") == "command-line"):
        raise SystemExit(f"--resume: {path}: the recorded --config-dir {dirs!r} is not one absolute folder; refused")
    return dirs[0]


def rewrite_resume_flag(argv: Sequence[str], recipe: str | None = None) -> list[str]:
    """``--resume RUN_DIR`` → Hydra overrides that reuse the run's directory and config.

    - The run's ``hydra/overrides.yaml`` is read as YAML data (no tags) and each entry must be a
      plain ``key=value`` of a key in the recipe's schema (:mod:`config_schema`); the composed
      config is then validated by the recipe like any other. Nothing is instantiated from it.
    - Overrides given with ``--resume`` are applied if their key is in :data:`RESUME_MUTABLE`
      (learning rates included: the optimizers take them over their loaded state), accepted
      if they repeat the run's value, and refused with a message otherwise. A group choice
      (``task=...``) must name an option of the recipes' configs or of the ``--config-dir`` named
      on this command line (:func:`check_group_choice`).
    - The run directory is locked (``.lock``) before Hydra writes in it, and refused if it holds a
      symbolic link (:func:`check_no_links`).
    - A run directory with a config (``hydra/overrides.yaml``) but no checkpoint yet (a run
      killed before its first one) restarts from scratch with that config.
    - ``--allow-empty-buffer`` (with ``--resume`` only): an off-policy recipe whose checkpoint's
      replay buffer is missing continues with an empty buffer (``TrainingRun(allow_empty_buffer=)``)
      instead of stopping with the error that names the folder.
    - ``--config-dir DIR`` (a folder of the user's own presets, e.g. ``DIR/task/my_task.yaml``): a
      run started with one (:func:`recorded_config_dir`, read as a path, never code) resumes only
      when this command names the same folder again (a preset can set ``hydra.*`` keys, which run
      code, and the run directory's record of it is someone else's data); it goes in front of the
      overrides, where Hydra's parser takes flags.

    Without ``--resume``, an explicit ``hydra.run.dir`` (also ``+``/``++hydra.run.dir``) is created
    and locked before Hydra writes in it, one that already holds a run is refused, and a
    ``--config-dir`` is moved in front of the overrides. ``recipe`` (``fmirl_ppo``, ...) names the
    schema the overrides are checked against; by default the stem of ``argv[0]`` (the script).
    """
    import yaml

    argv = list(argv)
    recipe = recipe or (Path(argv[0]).stem if argv else "")
    empty_buffer = "--allow-empty-buffer" in argv
    if empty_buffer:
        if "--resume" not in argv:
            raise SystemExit("--allow-empty-buffer only applies with --resume RUN_DIR (a fresh run starts with an "
                             "empty replay buffer anyway)")
        argv = [a for a in argv if a != "--allow-empty-buffer"]
    if "--resume" not in argv:
        fresh_dir = next((a.split("=", 1)[1] for a in argv[1:] if a.lstrip("+").startswith("hydra.run.dir=")), None)
        if fresh_dir:
            # locked before Hydra writes hydra/*.yaml into it: a second start into the same folder
            # is refused here, before it could rewrite the live run's recorded config
            try:
                acquire_run_lock(fresh_dir)
            except RuntimeError as err:
                raise SystemExit(str(err)) from None
            marker = holds_a_run(fresh_dir)
            if marker:
                raise SystemExit(f"{fresh_dir} already holds a run ({marker}); a fresh run would take over its "
                                 f"history. Continue it with --resume {fresh_dir}, or choose another hydra.run.dir")
        config_dir, others = _split_config_dir(argv[1:])
        # Hydra's parser takes its flags before the overrides or after all of them, not in between
        return argv[:1] + (["--config-dir", config_dir] if config_dir is not None else []) + others
    i = argv.index("--resume")
    if i + 1 >= len(argv):
        raise SystemExit("--resume needs a run directory")
    run_dir = Path(argv[i + 1])
    if not ((run_dir / "checkpoint.pt").exists() or backup_path(run_dir / "checkpoint.pt").exists()):
        # a run killed before its first checkpoint has its config but nothing to load: it
        # restarts from scratch (the same config and seed, so the same history); TrainingRun.resume
        # drops its CSV rows
        if not (run_dir / "hydra" / "overrides.yaml").is_file():
            raise SystemExit(f"--resume: no checkpoint.pt in {run_dir}, nor the config of a run that started there "
                             "(hydra/overrides.yaml): a run killed before it wrote its config left nothing to resume; "
                             "start it again with its original command")
    try:
        acquire_run_lock(run_dir)
    except RuntimeError as err:
        raise SystemExit(f"--resume: {err}") from None
    given_dir, rest = _split_config_dir(argv[1:i] + argv[i + 2:])
    rest = argv[:1] + rest
    config_dir = recorded_config_dir(run_dir)
    if given_dir is not None and (config_dir is None or os.path.realpath(given_dir) != os.path.realpath(config_dir)):
        raise SystemExit(
            f"--resume: --config-dir {given_dir} refused: the run was started "
            + (f"with --config-dir {config_dir} (hydra/hydra.yaml), and its presets are part of its config; resume "
               "without --config-dir (the recorded one is re-applied)" if config_dir else
               "without --config-dir (hydra/hydra.yaml); resume without it")
            + ", or start a new run")
    if config_dir is not None:
        if not os.path.isdir(config_dir):
            raise SystemExit(f"--resume: the run was started with --config-dir {config_dir} (hydra/hydra.yaml), which "
                             "is not a folder any more; put its presets back there to resume")
        if given_dir is None:
            inside = Path(os.path.realpath(config_dir)).is_relative_to(os.path.realpath(run_dir))
            raise SystemExit(
                f"--resume: the run was started with --config-dir {config_dir} (recorded in its hydra/hydra.yaml"
                + (", a folder inside the run directory, which came with it" if inside else "")
                + "); presets can set hydra.* keys, which run code, so a config dir is taken only when this command "
                f"names it: --resume {run_dir} --config-dir {config_dir}")
    choice_dirs = [d for d in (recipe_config_dir(argv[0]), Path(config_dir) if config_dir else None) if d is not None]
    saved = run_dir / "hydra" / "overrides.yaml"
    previous: list[str] = []
    if saved.exists():
        try:
            data = yaml.safe_load(saved.read_text())
        except yaml.YAMLError as err:
            raise SystemExit(  # noqa: B904  (the message carries the YAML error; no traceback is shown)
                f"--resume: {saved}: not plain YAML data ({' '.join(str(err).split())[:200]}); refused")
        if not isinstance(data, list):
            raise SystemExit(f"--resume: {saved}: expected a list of overrides, got {type(data).__name__}; refused")
        for o in data:
            if isinstance(o, str) and o.startswith("hydra.run.dir="):
                continue
            check_group_choice(*_parse_override(o, recipe, str(saved)), recipe, str(saved), choice_dirs)
            previous.append(o)
    saved_values = dict(o.split("=", 1) for o in previous)
    saved_cfg = None
    for o in rest[1:]:
        key, value = _parse_override(o, recipe, "the command line")
        check_group_choice(key, value, recipe, "the command line", choice_dirs)
        if key in RESUME_MUTABLE or saved_values.get(key) == value:
            continue
        if saved_cfg is None and (run_dir / "hydra" / "config.yaml").exists():
            saved_cfg = yaml.safe_load((run_dir / "hydra" / "config.yaml").read_text()) or {}
        current = saved_cfg
        for part in key.split("."):
            current = current.get(part, {}) if isinstance(current, dict) else None
        if current is not None and current != {} and yaml.safe_load(value or "null") == current:
            continue  # repeats the run's value
        raise SystemExit(
            f"--resume: override {o!r} refused: a resumed run takes {key} from its checkpoint and config, so it "
            f"would be recorded but not applied. Keys that can change on resume: {', '.join(RESUME_MUTABLE)}; "
            "start a new run for anything else")
    _RESUME_REQUESTED.add(_key(run_dir))
    if empty_buffer:
        _EMPTY_BUFFER_ALLOWED.add(_key(run_dir))
    flags = ["--config-dir", config_dir] if config_dir is not None else []
    return [argv[0], *flags, *previous, *rest[1:], f"hydra.run.dir={run_dir}"]
