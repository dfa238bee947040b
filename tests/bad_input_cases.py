"""Every bad-input case the library is tried with, and the error it must give.

Each case is ``(boundary, description, call, exception, message regex)``. ``test_reliability.py``
runs them all; ``python tests/bad_input_cases.py`` runs them and prints the markdown table
recorded in docs/reliability.md (the messages there are the real ones, not paraphrases).
"""
from __future__ import annotations

import functools
from pathlib import Path

import torch
from tensordict import TensorDict

from conftest import compose_recipe
from torchrl_fmirl import (
    DiscountedReturnNormalization,
    FlowMatchingDiscriminator,
    FlowMatchingDiscriminatorLoss,
    FMRegularizedPPOLoss,
    FMRewardTransform,
    make_student,
)
from torchrl_fmirl.data import load_demonstrations, subset_demonstrations, validate_demonstrations
from torchrl_fmirl.envs import make_env
from torchrl_fmirl.modules import sample_times
from torchrl_fmirl.testing import make_discriminator_batch, make_rollout, make_transitions
from torchrl_fmirl.training import load_checkpoint, load_student

OBS, ACT = 5, 2


def disc(**kw):
    return FlowMatchingDiscriminator(OBS, ACT, hidden_dim=16, num_layers=1, **kw)


def loss(**kw):
    return FlowMatchingDiscriminatorLoss(disc(), **kw)


def batch(**kw):
    return make_discriminator_batch(OBS, ACT, 8, 8, seed=0, **kw)


def with_nan(td, key):
    td = td.clone()
    td[key][0, 0] = float("nan")
    return td


def ppo(fm_coeff=1.0, **kw):
    actor, critic = make_student(OBS, ACT, hidden_sizes=(8,))
    return FMRegularizedPPOLoss(actor, critic, fm_coeff=fm_coeff, **kw)


def ppo_batch():
    loss_ = ppo(0.0)
    td = make_rollout(OBS, ACT, 2, 8, episode_length=4, seed=0)
    loss_.make_value_estimator(gamma=0.99, lmbda=0.95)
    with torch.no_grad():
        loss_.value_estimator(td, params=loss_.critic_network_params, target_params=loss_.target_critic_network_params)
    return td.reshape(-1)


def nan_generator(num):
    return TensorDict({"observation": torch.full((num, OBS), float("nan")), "action": torch.zeros(num, ACT)}, [num])


@functools.lru_cache(maxsize=1)
def maze_demos():
    return load_demonstrations("pointmaze")


def compose(*overrides):
    """The PPO recipe's config (as the command line would compose it), validated."""
    return compose_recipe(*overrides, check=True)


def schema(*overrides, recipe="fmirl_ppo"):

    from torchrl_fmirl.training.config_schema import check_config


    check_config(compose_recipe(*overrides, recipe=recipe), recipe)


@functools.cache
def _scratch() -> Path:
    import tempfile

    return Path(tempfile.mkdtemp(prefix="torchrl_fmirl_bad_input_"))


def demo_copy(name: str, n: int = 40, edit=None) -> Path:
    """A fresh copy of the first ``n`` pointmaze transitions at ``<scratch>/name``, ``edit(td)``
    applied before saving (the returned folder may then be damaged by the caller)."""
    import shutil

    from torchrl_fmirl.data import save_demonstrations

    path = _scratch() / name
    shutil.rmtree(path, ignore_errors=True)
    td = maze_demos()[:n].clone()
    if edit is not None:
        td = edit(td)
    return save_demonstrations(td, path, {"task": "pointmaze"})


def truncated_memmap(size_fraction: float) -> Path:
    path = demo_copy(f"truncated_{size_fraction}")
    f = path / "tensordict" / "observation.memmap"
    with open(f, "r+b") as fh:
        fh.truncate(int(f.stat().st_size * size_fraction))
    return path


def wrong_meta(**changes) -> Path:
    import json

    path = demo_copy("wrong_meta_" + "_".join(changes))
    meta = json.loads((path / "metadata.json").read_text())
    meta.update(changes)
    (path / "metadata.json").write_text(json.dumps(meta))
    return path


def bad_json_meta() -> Path:
    path = demo_copy("bad_json")
    (path / "metadata.json").write_text("{")
    return path


def scaled_actions(td):
    td["action"] = td["action"] * 3.0
    return td


def task_demos(*overrides):
    from torchrl_fmirl.training.task import load_task_demonstrations

    return load_task_demonstrations(compose_recipe(*overrides))


def bytes_file(name: str, content: bytes) -> Path:
    path = _scratch() / name
    path.write_bytes(content)
    return path


def _hydra_errors():
    from hydra.errors import ConfigCompositionException, MissingConfigException

    return (ConfigCompositionException, MissingConfigException)


V = ValueError
CASES = [
    # ---------------------------------------------------------------- FlowMatchingDiscriminator
    ("discriminator", "observation dim disagrees with the discriminator's input size",
     lambda: disc().distance(torch.randn(4, OBS + 1), torch.randn(4, ACT)), V, "observation must have trailing dimension 5"),
    ("discriminator", "action dim disagrees",
     lambda: disc().logit(torch.randn(4, OBS), torch.randn(4, ACT + 3)), V, "action must have trailing dimension 2"),
    ("discriminator", "observation/action batch sizes differ",
     lambda: disc().distance(torch.randn(4, OBS), torch.randn(3, ACT)), V, "batch shapes differ"),
    ("discriminator", "NaN in a batch",
     lambda: disc().logit(torch.full((4, OBS), float("nan")), torch.randn(4, ACT)), V, "observation contains non-finite values"),
    ("discriminator", "inf in a batch",
     lambda: disc().fm_loss(torch.randn(4, OBS), torch.full((4, ACT), float("inf")), 1), V, "action contains non-finite values"),
    ("discriminator", "label other than 0/1",
     lambda: disc().distance(torch.randn(4, OBS), torch.randn(4, ACT), torch.tensor([0, 1, 2, 1])), V, "labels must be 0 .agent. or 1 .expert."),
    ("discriminator", "label batch shape mismatch",
     lambda: disc().distance(torch.randn(4, OBS), torch.randn(4, ACT), torch.tensor([0, 1])), V, "label shape"),
    ("discriminator", "num_samples = 0",
     lambda: disc(num_samples=0), V, "num_samples must be >= 1"),
    ("discriminator", "temperature <= 0",
     lambda: disc(temperature=0.0), V, "temperature must be > 0"),
    ("discriminator", "noise_scale <= 0",
     lambda: disc(noise_scale=-1.0), V, "noise_scale must be > 0"),
    ("discriminator", "unknown time sampling scheme",
     lambda: disc(time_sampling="sobol"), V, "Unknown time_sampling 'sobol'"),
    ("discriminator", "zero input size",
     lambda: FlowMatchingDiscriminator(0, ACT), V, "observation_dim and action_dim must be positive"),
    ("discriminator", "normalization fitted on empty data",
     lambda: disc().fit_normalization(torch.empty(0, OBS)), V, "empty observation batch"),
    ("discriminator", "normalization fitted on NaN data",
     lambda: disc().fit_normalization(torch.full((3, OBS), float("nan"))), V, "observation contains non-finite"),
    ("discriminator", "sample(0)",
     lambda: disc().sample(0), V, "num must be >= 1"),
    ("discriminator", "stratified jitter outside [0, 1]",
     lambda: sample_times((2, 2), "stratified", jitter=1.5), V, r"jitter must lie in \[0, 1\]"),
    # ---------------------------------------------------------------- FlowMatchingDiscriminatorLoss
    ("discriminator loss", "missing key",
     lambda: loss()(batch().exclude(("agent", "action"))), V, r"key \('agent', 'action'\) not found"),
    ("discriminator loss", "empty expert batch",
     lambda: loss()(FlowMatchingDiscriminatorLoss.make_input(make_transitions(OBS, ACT, 0), make_transitions(OBS, ACT, 4))),
     V, "Empty batch: 0 expert and 4 agent samples"),
    ("discriminator loss", "NaN in the agent batch",
     lambda: loss()(with_nan(batch(), ("agent", "observation"))), V, "non-finite"),
    ("discriminator loss", "data dims disagree with the discriminator",
     lambda: loss()(make_discriminator_batch(OBS + 2, ACT, 4, 4)), V, "trailing dimension 5"),
    ("discriminator loss", "negative coefficient",
     lambda: loss(gp_coeff=-1.0), V, "gp_coeff must be >= 0"),
    ("discriminator loss", "num_samples = 0",
     lambda: loss(num_samples=0), V, "num_samples must be >= 1"),
    # ---------------------------------------------------------------- FMRewardTransform
    ("reward transform", "unknown reward type",
     lambda: FMRewardTransform(disc(), reward_type="wasserstein"), V, "Unknown reward_type 'wasserstein'"),
    ("reward transform", "num_samples = 0",
     lambda: FMRewardTransform(disc(), num_samples=0), V, "num_samples must be >= 1"),
    ("reward transform", "misspelled estimator option",
     lambda: FMRewardTransform(disc(), nosie_scale=0.5), V, r"Unknown FMRewardTransform arguments: \['nosie_scale'\]"),
    ("reward transform", "torchrl's in_keys/out_keys instead of its key arguments",
     lambda: FMRewardTransform(disc(), in_keys=["obs", "action"], out_keys=["reward"]), V,
     r"FMRewardTransform reads \(observation_key, action_key\) and writes reward_key; pass those instead of in_keys"),
    ("reward transform", "missing observation key",
     lambda: FMRewardTransform(disc(), observation_key="pixels")(make_transitions(OBS, ACT, 3)), V, "key 'pixels' not found"),
    ("reward transform", "NaN in the batch",
     lambda: FMRewardTransform(disc())(with_nan(make_transitions(OBS, ACT, (2, 3)), "action")), V, "action contains non-finite"),
    ("reward normalization", "gamma outside [0, 1]",
     lambda: DiscountedReturnNormalization(gamma=1.5), V, r"gamma must lie in \[0, 1\]"),
    # ---------------------------------------------------------------- FMRegularizedPPOLoss
    ("PPO loss", "negative fm_coeff",
     lambda: ppo(-1.0), V, "fm_coeff must be >= 0"),
    ("PPO loss", "num_generated = 0",
     lambda: ppo(num_generated=0), V, "num_generated must be >= 1"),
    ("PPO loss", "unknown fm_reduction",
     lambda: ppo(fm_reduction="max"), V, "fm_reduction must be 'sum' or 'mean'"),
    ("PPO loss", "beta > 0 but no generated pairs and no generator",
     lambda: ppo(1.0)(ppo_batch()), V, "No generated pairs"),
    ("PPO loss", "generator returns NaN",
     lambda: ppo(1.0, generator=nan_generator)(ppo_batch()), V, "generated observation contains non-finite"),
    ("student", "zero observation dim",
     lambda: make_student(0, ACT), V, "observation_dim and action_dim must be positive"),
    # ---------------------------------------------------------------- demonstrations
    ("demonstrations", "missing key",
     lambda: validate_demonstrations(maze_demos().exclude("action")), V, r"miss required key\(s\) 'action'"),
    ("demonstrations", "NaN values",
     lambda: validate_demonstrations(with_nan(maze_demos(), "observation")), V, "'observation' has 1 NaN/inf value"),
    ("demonstrations", "empty",
     lambda: validate_demonstrations(maze_demos()[:0]), V, "Demonstrations are empty"),
    ("demonstrations", "observation dims disagree with the env",
     lambda: validate_demonstrations(maze_demos(), make_env("hopper")), V, r"shape \(6,\) per transition but the env expects \(11,\)"),
    ("demonstrations", "unknown shipped set or missing folder",
     lambda: load_demonstrations("no_such_task"), V, "no_such_task"),
    ("demonstrations", "more episodes asked than stored",
     lambda: subset_demonstrations(maze_demos(), num_episodes=10_000), V, "num_episodes must be in"),
    ("demonstrations", "subsample stride not a positive integer",
     lambda: subset_demonstrations(maze_demos(), subsample=0), V, "subsample must be a positive integer"),
    ("demonstrations", "fraction outside (0, 1]",
     lambda: subset_demonstrations(maze_demos(), fraction=1.5), V, "fraction must be in"),
    # ---------------------------------------------------------------- envs
    ("envs", "unknown task",
     lambda: make_env("no_such_task"), V, "Unknown task 'no_such_task'"),
    ("envs", "num_envs = 0",
     lambda: make_env("pointmaze", num_envs=0), V, "num_envs must be >= 1"),
    # ---------------------------------------------------------------- recipe config
    ("recipe config", "unknown config key",
     lambda: compose("ppo.learning_rate=1e-3"), _hydra_errors, "learning_rate"),
    ("recipe config", "unknown task",
     lambda: compose("task=no_such_task"), _hydra_errors, "no_such_task"),
    ("recipe config", "unknown profile",
     lambda: compose("profile=fastest"), _hydra_errors, "fastest"),
    ("recipe config", "a key of another discriminator kind",
     lambda: compose("method=gail", "discriminator.temperature=1.0"), _hydra_errors,
     "Could not override 'discriminator.temperature'"),  # Hydra adds: Key 'temperature' not in 'GAIL...'
    ("recipe config", "a discriminator value of the wrong type",
     lambda: compose("discriminator.lr=abc"), _hydra_errors, "Error merging override discriminator.lr=abc"),
    ("recipe config", "discriminator kind changed by hand",
     lambda: compose("discriminator.kind=gail"), V,
     "config: discriminator.kind='gail' but the section holds the 'fm' discriminator's keys"),
    ("recipe config", "negative learning rate",
     lambda: compose("ppo.lr=-1e-4"), V, r"config: ppo.lr must be a number in \(0, 1\], got -0.0001"),
    ("recipe config", "zero frames per batch",
     lambda: compose("collector.frames_per_batch=0"), V, r"config: collector.frames_per_batch must be an integer in \[1, 10000000\], got 0"),
    ("recipe config", "negative beta",
     lambda: compose("fm.coeff=-2"), V, r"config: fm.coeff must be a number in \[0, 1000000\], got -2"),
    ("recipe config", "discount outside [0, 1]",
     lambda: compose("ppo.gamma=1.2"), V, r"config: ppo.gamma must be a number in \[0, 1\], got 1.2"),
    ("recipe config", "more minibatches than frames",
     lambda: compose("collector.frames_per_batch=16", "env.num_envs=8", "ppo.num_minibatches=32"), V,
     "num_minibatches must not exceed"),
    ("recipe config", "batch not a multiple of the number of envs",
     lambda: compose("collector.frames_per_batch=100", "env.num_envs=8", "ppo.num_minibatches=4"), V,
     "must be a multiple of env.num_envs"),
    ("recipe config", "unknown collector backend",
     lambda: compose("collector.backend=mpi"), V, "config: collector.backend must be one of"),
    ("recipe config", "zero collector workers",
     lambda: compose("collector.backend=process", "collector.num_workers=0"), V,
     r"config: collector.num_workers must be an integer in \[1, 1024\], got 0"),
    ("recipe config", "unknown device",
     lambda: compose("device=tpu"), V, "config: device must be cpu, cuda, cuda:N or auto"),
    ("recipe config", "unknown discriminator kind",
     lambda: compose("discriminator.kind=gan"), V, "config: discriminator.kind must be one of"),
    ("recipe config", "device=cuda:abc",
     lambda: compose("device=cuda:abc"), V, "config: device must be cpu, cuda, cuda:N or auto, got 'cuda:abc'"),
    ("recipe config", "threads=-1",
     lambda: compose("threads=-1"), V, r"config: threads must be null or an integer in \[1, 1024\], got -1"),
    ("recipe config", "ppo.epochs=1.5 (not an integer)",
     lambda: compose("ppo.epochs=1.5"), V, r"config: ppo.epochs must be an integer in \[1, 10000\], got 1.5"),
    ("recipe config", "discriminator.temperature=inf",
     lambda: compose("discriminator.temperature=inf"), V, r"config: discriminator.temperature must be a number in \(0, 1000000\], got inf"),
    ("recipe config", "ppo.hidden_sizes=[0]",
     lambda: compose("ppo.hidden_sizes=[0]"), V, r"config: ppo.hidden_sizes must be a non-empty list of at most 256 values each an integer in \[1, 16384\], got \[0\]"),
    ("recipe config", "a number given as a string",
     lambda: compose("ppo.lr=abc"), V, r"config: ppo.lr must be a number in \(0, 1\], got 'abc'"),
    ("recipe config", "total_frames below one batch",
     lambda: compose("collector.total_frames=100"), V, r"config: collector.total_frames \(100\) is below one batch"),
    ("recipe config", "unknown update_order",
     lambda: compose("update_order=random"), V, "config: update_order must be one of 'authors', 'paper'"),
    ("recipe config", "reward.logit_momentum outside (0, 1]",
     lambda: compose("reward.logit_momentum=0"), V, r"config: reward.logit_momentum must be a number in \(0, 1\]"),
    ("recipe config", "reward.logit_clip <= 0",
     lambda: compose("reward.logit_clip=0"), V, r"config: reward.logit_clip must be a number in \(0, 1000000\]"),
    ("recipe config", "unknown fm.action",
     lambda: compose("fm.action=mode"), V, "config: fm.action must be one of 'mean', 'sample'"),
    ("recipe config", "a key the schema does not know (added by a preset)",
     lambda: schema("+discriminator.dropout=0.1"), V, "config: unknown key 'discriminator.dropout'"),
    ("recipe config", "SAC: sac.tau outside (0, 1]",
     lambda: schema("sac.tau=2", recipe="fmirl_sac"), V, r"config: sac.tau must be a number in \(0, 1\]"),
    ("recipe config", "BC: train.steps=0",
     lambda: schema("train.steps=0", recipe="bc"), V, r"config: train.steps must be an integer in \[1, 1000000000\]"),
    ("recipe config", "seed=2**70", lambda: compose("seed=1180591620717411303424"), V,
     r"config: seed must be an integer in \[0, 2147483647\], got 1180591620717411303424"),
    ("recipe config", "threads=10000", lambda: compose("threads=10000"), V,
     r"config: threads must be null or an integer in \[1, 1024\], got 10000"),
    ("recipe config", "eval.episodes=1e9 (refused up front, not run)", lambda: compose("eval.episodes=1e9"), V,
     r"config: eval.episodes must be an integer in \[1, 100000\], got 1000000000.0"),
    ("recipe config", "discriminator.lr=1e30", lambda: compose("discriminator.lr=1e30"), V,
     r"config: discriminator.lr must be a number in \(0, 1\], got 1e\+30"),
    ("recipe config", "env.knobs=5 (a scalar for the knobs mapping)", lambda: compose("env.knobs=5"), V,
     r"config: env.knobs must be a mapping of task knob names to values"),
    ("recipe config", "a generated-pair draw larger than the pool",
     lambda: compose("profile=paper", "fm.num_generated=4096", "fm.pool_size=1024"), V,
     r"config: fm.num_generated \(4096\) exceeds fm.pool_size \(1024\)"),
    ("recipe config", "SAC: sac.buffer_size=10 (below one minibatch)",
     lambda: schema("sac.buffer_size=10", recipe="fmirl_sac"), V,
     r"config: sac.buffer_size \(10\) is smaller than one SAC minibatch"),
    ("recipe config", "SAC: sac.batch_size=100000 (above the generated-pair pool)",
     lambda: schema("sac.batch_size=100000", recipe="fmirl_sac"), V,
     r"config: sac.batch_size \(100000\) exceeds fm.pool_size \(16384\)"),
    ("recipe config", "FM policy RL: fpo.clip_epsilon=1",
     lambda: schema("fpo.clip_epsilon=1", recipe="fm_policy_rl"), V, r"config: fpo.clip_epsilon must be a number in \(0, 1\)"),
    # ---------------------------------------------------------------- demonstration files
    ("demonstration files", "truncated .memmap",
     lambda: load_demonstrations(truncated_memmap(0.5)), V, r"observation.memmap: 480 bytes but .*meta.json describes torch.float32 \[40, 6\] = 960 bytes"),
    ("demonstration files", "0-byte .memmap",
     lambda: load_demonstrations(truncated_memmap(0.0)), V, r"observation.memmap: 0 bytes but"),
    ("demonstration files", "metadata.json claims another action dim",
     lambda: load_demonstrations(wrong_meta(action_dim=3)), V, r"metadata.json records action_dim = 3 but .* holds 2"),
    ("demonstration files", "metadata.json claims another size",
     lambda: load_demonstrations(wrong_meta(num_transitions=1000)), V, r"records num_transitions = 1000 but .* holds 40"),
    ("demonstration files", "metadata.json is not JSON",
     lambda: load_demonstrations(bad_json_meta()), V, r"metadata.json: not valid JSON"),
    ("demonstration files", "actions outside the env's action space",
     lambda: load_demonstrations(demo_copy("scaled", edit=scaled_actions), env=make_env("pointmaze")), V,
     r"'action' lies outside the env's action space \[-1, 1\]"),
    ("demonstration files", "recipe: demonstrations of another task (dims vs the env)",
     lambda: task_demos("task=hopper", "demos.name=pointmaze"), V,
     r"demos.name=pointmaze does not fit task=hopper: Demonstration 'observation' has shape \(6,\) per transition but the env expects \(11,\)"),
    # ---------------------------------------------------------------- checkpoints
    ("checkpoint", "random bytes",
     lambda: load_checkpoint(bytes_file("random.pt", bytes(range(256)) * 4)), V, r"random.pt: corrupt or not a torch checkpoint"),
    ("checkpoint", "empty file",
     lambda: load_checkpoint(bytes_file("empty.pt", b"")), V, r"empty.pt: empty file \(0 bytes\)"),
    ("student", "not a .pt2 archive",
     lambda: load_student(bytes_file("student.pt2", b"not a zip")), V, r"student.pt2: not a torch.export program"),
]


def expected_exception(exc):
    return exc() if exc is _hydra_errors else exc


def run_case(call, exc):
    """The exception ``call`` raises (``None`` if it raises nothing)."""
    try:
        call()
    except expected_exception(exc) as err:  # noqa: PERF203
        return err
    return None


def table_row(boundary: str, what: str, err: BaseException | None) -> str:
    """The docs/reliability.md row of a case whose call raised ``err``."""
    msg = " ".join(str(err).split()).replace(str(_scratch()), "<tmp>")
    msg = msg.replace(str(Path(__file__).resolve().parents[1]), "<repo>").replace("|", "\\|")
    if len(msg) > 220:
        msg = msg[:217] + "..."
    return f"| {boundary} | {what} | `{type(err).__name__}` | {msg} |"


def markdown_table() -> str:
    lines = ["| boundary | bad input | error | message |", "|---|---|---|---|"]
    lines += [table_row(boundary, what, run_case(call, exc)) for boundary, what, call, exc, _ in CASES]
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown_table())
