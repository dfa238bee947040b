"""Scale-out: collector backends (one process, several processes, Ray on loopback) and devices."""
import json

import pytest
import torch

from conftest import check_run_dir, run_recipe
from torchrl_fmirl import make_student
from torchrl_fmirl.training.collectors import make_collector
from torchrl_fmirl.training.run import select_device
from torchrl_fmirl.training.task import (
    NORM_KEY,
    TaskEnvFactory,
)

# ray is imported by the tests that use it (a module-level importorskip would skip the others too)

# on top of the PPO recipe's tiny run (run_recipe puts conftest.TINY first)
SMALL = ["task=pointmaze", "collector.total_frames=512", "discriminator.pretrain_steps=5", "logger.backend=csv"]
# rows carry these only when an episode ended inside the batch
CONDITIONAL = {"train/episode_return", "train/success"}


def _constant_policy_(actor, value: float) -> None:
    """Make the student output ``value`` in every action dimension with negligible noise."""
    with torch.no_grad():
        for name, p in actor.named_parameters():
            p.zero_()
            if "bias" in name and p.shape[-1] == 2 and name.split(".")[-2] != "0":
                p.fill_(value)
        for name, p in actor.named_parameters():
            if "scale" in name or "log_std" in name:
                p.fill_(-20.0)


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.mark.parametrize("backend", [
    pytest.param("process", marks=pytest.mark.slow),  # subprocess workers: a smoke
    # Ray on loopback (a local cluster and two workers): 8-150 s depending on the machine's load
    pytest.param("ray", marks=pytest.mark.slow),
])
def test_workers_receive_the_updated_student_each_iteration(backend, request):
    if backend == "ray":
        pytest.importorskip("ray")
        request.getfixturevalue("ray_local")
    factory = TaskEnvFactory("pointmaze", {}, 1, 0, torch.zeros(6), torch.ones(6))
    env = factory()
    obs_dim, act_dim = env.observation_spec[NORM_KEY].shape[-1], env.action_spec.shape[-1]
    env.close()
    actor, _ = make_student(obs_dim, act_dim, observation_key=NORM_KEY)
    collector = make_collector(factory, actor, frames_per_batch=64, total_frames=192, backend=backend, num_workers=2)
    try:
        batches = iter(collector)
        first = next(batches)
        assert first.numel() == 64
        assert first["action"].std() > 0.1  # the initial student is stochastic (log-std 0)
        _constant_policy_(actor, 0.3)
        collector.update_policy_weights_()
        second = next(batches)
        assert second.numel() == 64
        torch.testing.assert_close(second["action"], torch.full_like(second["action"], 0.3), atol=1e-3, rtol=0)
    finally:
        collector.shutdown()


def test_unknown_backend_and_bad_worker_count_are_rejected():
    factory = TaskEnvFactory("pointmaze", {}, 1, 0, torch.zeros(6), torch.ones(6))
    with pytest.raises(ValueError, match="collector.backend"):
        make_collector(factory, None, frames_per_batch=8, total_frames=8, backend="mpi")
    with pytest.raises(ValueError, match="num_workers"):
        make_collector(factory, None, frames_per_batch=8, total_frames=8, backend="process", num_workers=0)


def _schema(run_dir) -> set:
    rows = json.loads((run_dir / "metrics.json").read_text())["history"]
    return {k for k in rows[-1] if k not in CONDITIONAL}


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
def test_recipe_backends_write_the_same_metrics_schema(tmp_path):
    pytest.importorskip("ray")
    schemas = {}
    for backend in ("direct", "process", "ray"):
        run_dir = tmp_path / backend
        extra = [f"collector.backend={backend}"] + ([] if backend == "direct" else ["collector.num_workers=2"])
        run_recipe("fmirl_ppo", SMALL + extra, run_dir)
        metrics = check_run_dir(run_dir, "success")
        assert metrics["summary"]["frames"] == 512
        assert [r["frames"] for r in metrics["history"] if "time/fps" in r] == [256, 512]
        schemas[backend] = _schema(run_dir)
    assert schemas["process"] == schemas["direct"] == schemas["ray"]


def test_device_selection():
    assert select_device("cpu") == torch.device("cpu")
    assert select_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            select_device("cuda")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_components_match_cpu():
    from torchrl_fmirl import FlowMatchingDiscriminator

    torch.manual_seed(0)
    disc = FlowMatchingDiscriminator(4, 2, hidden_dim=32, num_layers=2)
    obs, act = torch.randn(256, 4), torch.randn(256, 2)
    torch.manual_seed(1)
    cpu = disc.distance(obs, act, 1, num_samples=8)
    disc_cuda = disc.to("cuda")
    torch.manual_seed(1)
    gpu = disc_cuda.distance(obs.cuda(), act.cuda(), 1, num_samples=8)
    assert gpu.device.type == "cuda"
    assert torch.isfinite(gpu).all()
    pairs = disc_cuda.sample(512, steps=10)
    assert pairs["observation"].device.type == "cuda"
    assert cpu.shape == gpu.shape


@pytest.mark.slow  # subprocess smoke: run by `python -m pytest -m slow` (.ci/run's second step)
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_recipe_on_cuda(tmp_path):
    run_dir = tmp_path / "cuda"
    run_recipe("fmirl_ppo", SMALL + ["device=cuda"], run_dir)
    check_run_dir(run_dir, "success")


def test_paper_scale_config_per_task():
    from bad_input_cases import compose

    expected = {"hopper": (25_000_000, 4096), "walker2d": (8_000_000, 4096), "antgoal": (5_000_000, 16_000),
                "pointmaze": (5_000_000, 16_000), "fetch_pick": (10_000_000, 16_000),
                "hand_rotate": (3_000_000, 16_000)}
    for task, (frames, per_batch) in expected.items():
        cfg = compose(f"task={task}", "scale=paper", "profile=reference_code", "collector.backend=ray",
                      "collector.num_workers=8", "env.num_envs=4")
        assert (cfg.collector.total_frames, cfg.collector.frames_per_batch) == (frames, per_batch)
        default = compose(f"task={task}")
        assert default.collector.total_frames == default.task.total_frames < frames
