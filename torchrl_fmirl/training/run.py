"""Plumbing shared by the recipes (fmirl_ppo.py, fmirl_sac.py, fm_policy_rl.py): seeding, the
task env with the discriminator's normalization, collector backends, the run directory's
bookkeeping (history, logger, evaluation, atomic checkpoints, resume, final artefacts) and
the non-finite-loss guard. The recipes keep only their training loop.
"""
from __future__ import annotations

import dataclasses
import json
import random
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import ClipTransform, ObservationNorm

from torchrl_fmirl.envs import make_env
from torchrl_fmirl.training.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from torchrl_fmirl.training.evaluation import evaluate_policy
from torchrl_fmirl.training.loggers import make_logger, plot_learning_curve

NORM_KEY = "observation_norm"  # what the student sees: (obs - loc) / scale, expert statistics
COLLECTOR_BACKENDS = ("direct", "process", "ray")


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


@dataclasses.dataclass
class TaskEnvFactory:
    """A picklable env constructor (for process and Ray collector workers): the task's env,
    then a torchrl ``ObservationNorm`` writing :data:`NORM_KEY` with the expert statistics
    ``loc``/``scale``, then clipping of the executed action to the env's bounds."""

    task: str
    knobs: Mapping[str, Any]
    num_envs: int
    seed: int
    loc: torch.Tensor
    scale: torch.Tensor

    def __call__(self):
        env = make_env(self.task, num_envs=self.num_envs, seed=self.seed, **dict(self.knobs))
        env.append_transform(ObservationNorm(loc=self.loc.clone(), scale=self.scale.clone(),
                                             in_keys=["observation"], out_keys=[NORM_KEY], standard_normal=True))
        low, high = env.action_spec.space.low, env.action_spec.space.high
        if (low == low.min()).all() and (high == high.max()).all():  # ClipTransform takes scalars
            env.append_transform(ClipTransform(in_keys_inv=["action"], low=float(low.min()), high=float(high.max())))
        return env


def env_factory(cfg: DictConfig, normalization: ObservationNorm, num_envs: int, seed: int) -> TaskEnvFactory:
    """:class:`TaskEnvFactory` of ``cfg.task.name`` with ``cfg.env.knobs`` and the statistics of
    ``normalization`` (e.g. ``discriminator.observation_norm()``)."""
    return TaskEnvFactory(cfg.task.name, OmegaConf.to_container(cfg.env.knobs), num_envs, seed,
                          normalization.loc.detach().cpu(), normalization.scale.detach().cpu())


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
    import ray  # the optional dependency: a clear ImportError if it is missing

    collector = Collector(
        [create_env_fn] * num_workers, policy, backend="ray", weight_updater=_object_store_weight_updater(), num_collectors=num_workers, sync=True,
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
    """A loss became NaN/inf; raised before the optimizer step, so the models are still good."""


def guarded_total_loss(losses: TensorDictBase, what: str, iteration: int, on_error: Callable[[], None]):
    """Sum of the ``loss_*`` entries; if any is NaN/inf, call ``on_error()`` (which saves the
    last good state) and stop the run naming the quantity and the iteration."""
    terms = {k: v for k, v in losses.items() if k.startswith("loss_")}
    if not terms:
        raise ValueError(f"{what}: the loss module returned no loss_* entries (keys: {list(losses.keys())})")
    for key, value in terms.items():
        if not torch.isfinite(value).all():
            on_error()
            raise NonFiniteLossError(
                f"{what}: {key} = {float(value.detach())} at iteration {iteration}; the last good state "
                "was saved to checkpoint.pt (resume with --resume after fixing the cause)"
            )
    return sum(terms.values())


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

    Attributes ``frames``, ``iteration``, ``history`` (list of logged rows) are restored by
    :meth:`resume`.
    """

    def __init__(self, cfg: DictConfig, run_dir: Path, *, script: str, state: dict[str, Any], eval_env,
                 policy, demo_score: float | None = None):
        reserved = {"frames", "iteration", "history", "rng"} & set(state)
        if reserved:
            raise ValueError(f"TrainingRun: state names {sorted(reserved)} are reserved for the run's counters")
        self.cfg, self.run_dir, self.script, self.state = cfg, Path(run_dir), script, state
        self.eval_env, self.policy = eval_env, policy
        self.metric = cfg.task.metric
        self.demo_score = demo_score
        self.frames, self.iteration, self.history = 0, 0, []
        self.ckpt_path = self.run_dir / "checkpoint.pt"
        self.logger = make_logger(cfg.logger.backend, self.run_dir, cfg.logger.exp_name, cfg.logger.project,
                                  OmegaConf.to_container(cfg, resolve=True))
        self._last_good = (0, 0)
        self.next_eval = cfg.eval.interval_frames
        self._t_start, self._start_frames, self._elapsed_before = time.time(), 0, 0.0

    # ------------------------------------------------------------------ checkpoints
    def resume(self) -> bool:
        """Load ``checkpoint.pt`` if the run directory has one; returns whether it did."""
        if not self.ckpt_path.exists():
            return False
        ckpt = load_checkpoint(self.ckpt_path)
        for name, obj in self.state.items():
            if obj is not None and ckpt.get(name):
                obj.load_state_dict(ckpt[name])
        self.frames, self.iteration, self.history = ckpt["frames"], ckpt["iteration"], ckpt["history"]
        set_rng_state(ckpt["rng"])
        print(f"resumed {self.run_dir} at frame {self.frames} (iteration {self.iteration})")
        return True

    def checkpoint(self, frames: int | None = None, iteration: int | None = None) -> None:
        save_checkpoint({
            **{name: obj.state_dict() if obj is not None else {} for name, obj in self.state.items()},
            "frames": self.frames if frames is None else frames,
            "iteration": self.iteration if iteration is None else iteration,
            "history": self.history, "rng": rng_state(),
        }, self.ckpt_path)

    # ------------------------------------------------------------------ the loop
    def make_collector(self, create_env_fn: Callable, policy, *, device="cpu", **kwargs):
        """The collector for the frames still to collect (``cfg.collector``: ``frames_per_batch``,
        ``total_frames``, ``backend``, ``num_workers``), or ``None`` when a resumed run has
        collected them all (it only writes its final artefacts)."""
        c = self.cfg.collector
        if self.done:
            return None
        return make_collector(create_env_fn, policy, frames_per_batch=c.frames_per_batch,
                              total_frames=c.total_frames - self.frames, backend=c.backend,
                              num_workers=c.num_workers, device=device, **kwargs)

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
        self._t_start, self._start_frames = time.time(), self.frames
        self._elapsed_before = self.history[-1].get("time/elapsed_s", 0.0) if self.history else 0.0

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
        return guarded_total_loss(losses, what, self.iteration, lambda: self.checkpoint(*self._last_good))

    def end_iteration(self, row: dict) -> dict:
        """Add timing, evaluate when due, log, checkpoint when due; returns ``row``."""
        now = time.time()
        row["time/iteration_s"] = now - self._t_iter
        row["time/fps"] = (self.frames - self._start_frames) / max(1e-9, now - self._t_start)
        row["time/elapsed_s"] = self._elapsed_before + now - self._t_start
        if self.frames >= self.next_eval or self.done:
            row.update(self.evaluate(self.cfg.eval.episodes if not self.done else self.cfg.eval.final_episodes))
            interval = self.cfg.eval.interval_frames
            self.next_eval = (self.frames // interval + 1) * interval
        self.history.append(row)
        self._log(row, self.frames)
        if self.iteration % self.cfg.checkpoint.interval_batches == 0 or self.done:
            self.checkpoint()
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
        if self.logger is not None:
            for k, v in values.items():
                self.logger.log_scalar(k, float(v), step=step)

    # ------------------------------------------------------------------ the end
    def finish(self, title: str, student=None, extra_summary: dict | None = None) -> dict:
        """Write ``student.pt2`` (if ``student`` is given: a module mapping raw observations to
        actions), ``learning_curve.png`` and ``metrics.json`` (its ``summary`` updated with
        ``extra_summary``); print the final scores."""
        from torchrl_fmirl.training.export import export_student

        self._keep_threads()

        final = {k: v for k, v in self.history[-1].items() if k.startswith("eval/")} if self.history else {}
        if not final:
            final = self.evaluate(self.cfg.eval.final_episodes)
        if student is not None:
            export_student(student, self.run_dir / "student.pt2")
        plot_learning_curve(self.history, self.run_dir / "learning_curve.png", self.metric, title=title)
        untrained = self.history[0].get(f"eval/{self.metric}_mean") if self.history else None
        summary = {
            "algorithm": self.cfg.algorithm, "task": self.cfg.task.name, "seed": self.cfg.seed,
            "frames": self.frames, "metric": self.metric, "final": final, "demo_score": self.demo_score,
            "untrained_score": untrained,
            "minutes": self.history[-1].get("time/elapsed_s", 0.0) / 60 if self.history else 0.0,
            "command": " ".join(["python", self.script, *sys.argv[1:]]),
            **(extra_summary or {}),
        }
        (self.run_dir / "metrics.json").write_text(json.dumps({"summary": summary, "history": self.history}, indent=1))
        m = self.metric
        print(f"final eval ({self.cfg.eval.final_episodes} episodes, deterministic policy): "
              f"{m} = {final.get(f'eval/{m}_mean', float('nan')):.3f} ± {final.get(f'eval/{m}_std', float('nan')):.3f}; "
              f"return = {final.get('eval/return_mean', float('nan')):.2f}; untrained: {untrained}; "
              f"demonstrations: {self.demo_score}")
        print(f"run directory: {self.run_dir}")
        return summary


def rewrite_resume_flag(argv: Sequence[str]) -> list[str]:
    """``--resume RUN_DIR`` → Hydra overrides that reuse the run's directory and config."""
    argv = list(argv)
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
