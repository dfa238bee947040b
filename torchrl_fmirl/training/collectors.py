"""The collector backends of the recipes (``collector.backend``): torchrl's ``Collector`` in this
process, in worker processes, or on Ray actors."""
from __future__ import annotations

from collections.abc import Callable

import torch
from torchrl.collectors import Collector

from torchrl_fmirl._validation import require_optional
from torchrl_fmirl.training.config_sections import COLLECTOR_BACKENDS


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
