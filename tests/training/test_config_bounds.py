"""Limits and messages of the recipes' config schema: every numeric key has a physical upper bound,
the obvious relations between keys are checked, every refusal is one line naming the key, and no
shipped preset is refused."""
from __future__ import annotations

import re
import time
import traceback

import pytest

from conftest import CONFIG_DIR, compose_recipe
from torchrl_fmirl.training.config_schema import SCHEMAS, check_config
from torchrl_fmirl.training.config_specs import Float, Int, List, Nullable, OneOf
from torchrl_fmirl.training.discriminator_configs import DISCRIMINATOR_CONFIGS, discriminator_specs

TASKS = sorted(p.stem for p in (CONFIG_DIR / "task").glob("*.yaml"))


def _compose(recipe, *overrides):
    return compose_recipe(*overrides, recipe=recipe)


def _refusal(recipe, *overrides) -> ValueError:
    cfg = _compose(recipe, *overrides)
    with pytest.raises(ValueError) as err:
        check_config(cfg, recipe)
    return err.value


# (recipe, overrides, the key the message must name, the bug it catches)
REFUSED = [
    # huge values that ran into numpy / the allocator / an endless loop without naming the key
    ("fmirl_ppo", [f"seed={2**70}"], "seed", "torch/numpy overflow on a seed past 2**32 / 2**64"),
    ("fmirl_ppo", [f"seed={2**32}"], "seed", "np.random.seed refuses seeds >= 2**32"),
    ("fmirl_ppo", [f"seed={2**40}", "protocol=paper", "task=pointmaze"], "seed",
     "reported as demos.fraction_seed (which interpolates ${seed}) instead of seed"),
    ("fmirl_ppo", ["threads=10000"], "threads", "OpenMP spawning 10000 threads until allocation fails"),
    ("fmirl_ppo", ["eval.episodes=1e9"], "eval.episodes", "1e9 evaluation episodes"),
    ("fmirl_ppo", ["eval.episodes=1000000000"], "eval.episodes", "an evaluation that never ends"),
    ("bc", ["eval.episodes=1000000000"], "eval.episodes", "BC's evaluation that never ends"),
    ("fm_policy_rl", ["eval.final_episodes=1000000000"], "eval.final_episodes", "a final evaluation that never ends"),
    ("fmirl_ppo", ["discriminator.lr=1e30"], "discriminator.lr", "a learning rate that destroys the net in one step"),
    ("fmirl_ppo", ["ppo.lr=10"], "ppo.lr", "Adam steps as large as the weights"),
    ("fmirl_ppo", ["ppo.lr=1" + "0" * 400], "ppo.lr", "OverflowError from math.isfinite on a 400-digit int"),
    ("fm_policy_rl", ["optim.lr=100"], "optim.lr", "an unbounded learning rate"),
    ("bc", ["train.lr=1e30"], "train.lr", "an unbounded learning rate"),
    ("fmirl_ppo", ["ppo.adam_eps=1e9"], "ppo.adam_eps", "Adam degenerating to SGD"),
    ("fmirl_ppo", ["env.num_envs=100000"], "env.num_envs", "100000 MuJoCo envs in one process"),
    ("fmirl_ppo", ["collector.total_frames=10000000000000"], "collector.total_frames", "10^13 frames"),
    ("fmirl_ppo", ["collector.frames_per_batch=100000000"], "collector.frames_per_batch", "a batch past memory"),
    ("fmirl_ppo", ["collector.backend=process", "collector.num_workers=100000"], "collector.num_workers",
     "100000 collector processes"),
    ("fmirl_ppo", ["ppo.hidden_sizes=[1000000]"], "ppo.hidden_sizes", "a 10^12-weight layer"),
    ("fmirl_ppo", ["ppo.hidden_sizes=[" + ",".join(["8"] * 1000) + "]"], "ppo.hidden_sizes", "1000 layers"),
    ("fmirl_ppo", ["discriminator.hidden_dim=1000000"], "discriminator.hidden_dim", "a 10^12-weight layer"),
    ("fmirl_ppo", ["method=gail", "discriminator.hidden_sizes=[1000000]"], "discriminator.hidden_sizes",
     "a 10^12-weight layer (GAIL)"),
    ("fmirl_ppo", ["method=vail", "discriminator.latent_dim=1000000"], "discriminator.latent_dim", "VAIL's z"),
    ("fmirl_ppo", ["discriminator.temperature=1e30"], "discriminator.temperature", "all-zero logits"),
    ("fmirl_ppo", ["discriminator.noise_scale=1e30"], "discriminator.noise_scale", "squared FM errors past float32"),
    ("fmirl_ppo", ["fm.steps=100000000"], "fm.steps", "10^8 Euler steps per ODE solve"),
    ("fmirl_ppo", ["reward.num_samples=100000000"], "reward.num_samples", "10^8 reward draws per transition"),
    ("fmirl_ppo", ["fm.coeff=1e30"], "fm.coeff", "a loss weight past float32"),
    ("fmirl_ppo", ["reward.offset=1e30"], "reward.offset", "an offset rounding the learned reward away"),
    ("fmirl_ppo", ["ppo.log_std_init=1000"], "ppo.log_std_init", "exp(1000) = inf std"),
    ("fmirl_ppo", ["ppo.clip_epsilon=1.5"], "ppo.clip_epsilon", "log1p(-1.5) = NaN in the clipped loss"),
    ("fmirl_ppo", ["ppo.epochs=100000000"], "ppo.epochs", "10^8 PPO epochs per batch"),
    ("fmirl_ppo", ["fm.num_generated=100000000"], "fm.num_generated", "10^8 generated pairs per minibatch"),
    ("fmirl_sac", ["sac.utd=1e9"], "sac.utd", "10^12 SAC steps per iteration"),
    ("fmirl_sac", ["sac.buffer_size=10000000000"], "sac.buffer_size", "a replay storage of 10^10 transitions"),
    ("bc", ["train.batch_size=100000000"], "train.batch_size", "a minibatch past memory"),
    ("bc", ["network.hidden_dim=1000000"], "network.hidden_dim", "a 10^12-weight layer"),
    ("fm_policy_rl", ["policy.steps=100000000"], "policy.steps", "10^8 Euler steps per action"),
    # cross-key: configs that ran but could never train
    ("fmirl_sac", ["sac.buffer_size=10"], "sac.buffer_size", "a buffer smaller than a minibatch: SAC never updates"),
    ("fmirl_sac", ["sac.batch_size=100000"], "sac.batch_size",
     "a SAC step drawing 100000 generated pairs from a 16384-pair pool"),
    ("fmirl_sac", ["method=gail", "sac.batch_size=100000", "collector.total_frames=50000"], "sac.batch_size",
     "a run ending before SAC's first update (batch larger than all frames)"),
    ("fmirl_sac", ["sac.init_random_frames=2000000"], "sac.init_random_frames",
     "random warm-up frames the buffer can never hold"),
    ("fmirl_sac", ["collector.total_frames=2000"], "sac.init_random_frames",
     "a run ending inside the random warm-up (no SAC update)"),
    ("fmirl_sac", ["fm.pool_size=0", "sac.batch_size=100000"], "fm.pool_size",
     "an implied pool (batch_size x 16) past one batched ODE solve"),
    ("fmirl_ppo", ["profile=paper", "fm.num_generated=4096", "fm.pool_size=1024"], "fm.num_generated",
     "a PPO minibatch drawing more generated pairs than the pool holds"),
    ("fmirl_ppo", ["fm.pool_size=16"], "fm.num_generated",
     "the fast profile's minibatch-sized draw from a smaller pool"),
    ("fmirl_ppo", ["fm.num_generated=100000", "fm.pool_size=epoch"], "fm.pool_size",
     "an epoch pool of 3.2M pairs in one ODE solve"),
    ("fmirl_ppo", ["fm.pool_size=0", "fm.pool_refresh=0.5"], "fm.pool_refresh",
     "a partial pool refresh without a pool (fresh pairs per minibatch)"),
    ("fmirl_ppo", ["fm.pool_refresh=0"], "fm.pool_refresh", "a pool that is never renewed"),
    # structure: a section given a scalar, a scalar given a mapping
    ("fmirl_ppo", ["env.knobs=5"], "env.knobs", "'Input cfg is not an OmegaConf config object' in task_knobs"),
    ("bc", ["env.knobs=5"], "env.knobs", "the same in BC's evaluation env"),
    ("fmirl_ppo", ["speed=5"], "speed", "a scalar speed section"),
    ("fmirl_ppo", ["eval=5"], "eval", "a section given a scalar reported as an unknown key"),
    ("fmirl_ppo", ["seed={a:1}"], "seed", "a mapping for a scalar reported as unknown key 'seed.a'"),
    # the wrapped specs (null-or, one-of, lists) used to chain the inner error into the traceback
    ("fmirl_ppo", ["threads=abc"], "threads", "a chained traceback from Nullable"),
    ("fmirl_ppo", ["reward.clip=-1"], "reward.clip", "a chained traceback from Nullable"),
    ("fmirl_ppo", ["fm.pool_size=-1"], "fm.pool_size", "a chained traceback from OneOf"),
    ("fmirl_ppo", ["ppo.hidden_sizes=[0]"], "ppo.hidden_sizes", "a chained traceback from List"),
]


@pytest.mark.parametrize("recipe, overrides, key, bug", REFUSED,
                         ids=[f"{r}:{' '.join(o)[:60]}" for r, o, *_ in REFUSED])
def test_refused_with_one_line_naming_the_key(recipe, overrides, key, bug):
    cfg = _compose(recipe, *overrides)
    start = time.perf_counter()
    with pytest.raises(ValueError) as err:
        check_config(cfg, recipe)
    assert time.perf_counter() - start < 5.0, f"slow refusal ({bug})"  # refused up front, not run
    message = str(err.value)
    assert re.match(rf"config: {re.escape(key)}(?![\w.])", message), f"{bug}: {message}"
    assert "\n" not in message and len(message) < 600, message
    # no chained traceback: nothing before the error in what Hydra prints
    printed = "".join(traceback.format_exception(err.value))
    assert "During handling of the above exception" not in printed, printed
    assert err.value.__cause__ is None and (err.value.__context__ is None or err.value.__suppress_context__)


def test_the_env_knobs_message_says_what_it_expects():
    message = str(_refusal("fmirl_ppo", "env.knobs=5"))
    assert "mapping" in message and "+env.knobs.noise_scale=1.5" in message and message.endswith("got 5"), message


@pytest.mark.parametrize("override", ["+env.knobs={noise_scale:1.5}", "+env.knobs.noise_scale=1.5"])
def test_the_knobs_syntax_the_message_suggests_is_accepted(override):
    cfg = _compose("fmirl_ppo", "task=pointmaze", override)
    check_config(cfg, "fmirl_ppo")
    assert cfg.env.knobs.noise_scale == 1.5


def _bounded(spec) -> bool:
    if isinstance(spec, (Int, Float)):
        return spec.hi is not None
    if isinstance(spec, Nullable):
        return _bounded(spec.inner)
    if isinstance(spec, OneOf):
        return all(_bounded(o) for o in spec.options)
    if isinstance(spec, List):
        return _bounded(spec.item) and (spec.length is not None or spec.max_len is not None
                                        or not isinstance(spec.item, (Int, Float)))
    return True  # not numeric


def test_every_numeric_key_has_an_upper_bound():
    # catches a numeric key added to the schema (or a discriminator kind) without a physical limit
    specs = {f"{recipe}: {k}": v for recipe, schema in SCHEMAS.items() for k, v in schema.items()}
    specs.update({f"{kind}: {k}": v for kind in DISCRIMINATOR_CONFIGS for k, v in discriminator_specs(kind).items()})
    assert [name for name, spec in specs.items() if not _bounded(spec)] == []


# ---------------------------------------------------------------- no shipped setting is refused
def _covering(**axes: list) -> list:
    """Every combination of ``axes``; those off a covering set (each value of every axis at least
    once, the i-th combination taking the i-th value of each axis, cycled) are marked ``slow``:
    the default suite composes a handful, ``-m slow`` the whole product."""
    import itertools

    values = list(axes.values())
    width = max(len(v) for v in values)
    cover = {tuple(v[i % len(v)] for v in values) for i in range(width)}
    return [pytest.param(*combo, marks=() if combo in cover else pytest.mark.slow)
            for combo in itertools.product(*values)]


@pytest.mark.parametrize("recipe, task, profile, scale", _covering(
    recipe=["fmirl_ppo", "fmirl_sac"], task=TASKS, profile=["fast", "paper", "reference_code"],
    scale=["laptop", "paper"]))
def test_every_shipped_imitation_config_passes(recipe, task, profile, scale):
    # catches a bound (or a cross-key rule) that refuses a preset the project ships
    check_config(_compose(recipe, f"task={task}", f"profile={profile}", f"scale={scale}"), recipe)


@pytest.mark.parametrize("recipe, task, scale", _covering(recipe=["fmirl_ppo", "fmirl_sac"], task=TASKS,
                                                          scale=["laptop", "paper"]))
def test_every_task_passes_under_the_paper_protocol(recipe, task, scale):
    # the authors' demonstration amounts (demos.* from the preset's paper_protocol, fraction_seed = seed)
    check_config(_compose(recipe, f"task={task}", "protocol=paper", f"scale={scale}"), recipe)


@pytest.mark.parametrize("recipe, method, scale", _covering(
    recipe=["fmirl_ppo", "fmirl_sac"], method=["fmirl", "survival", "gail", "drail", "airl", "wail", "vail"],
    scale=["laptop", "paper"]))
def test_every_method_passes_at_both_scales(recipe, method, scale):
    check_config(_compose(recipe, f"method={method}", f"scale={scale}", "task=hopper"), recipe)


@pytest.mark.parametrize("task, protocol", _covering(task=TASKS, protocol=["ours", "paper"]))
def test_every_shipped_bc_config_passes(task, protocol):
    check_config(_compose("bc", f"task={task}", f"protocol={protocol}"), "bc")


@pytest.mark.parametrize("task, algo, reward", _covering(task=TASKS, algo=["fm_ppo", "fm_a2c", "fpo"],
                                                         reward=["true", "learned"]))
def test_every_shipped_fm_policy_config_passes(task, algo, reward):
    check_config(_compose("fm_policy_rl", f"task={task}", f"algo={algo}", f"reward={reward}"), "fm_policy_rl")


@pytest.mark.parametrize("recipe, overrides", [
    # the largest values the docs and tests use, and the bounds themselves
    ("fmirl_ppo", [f"seed={2**31 - 1}", "threads=1024", "eval.episodes=100000", "discriminator.lr=1.0"]),
    ("fmirl_ppo", ["profile=reference_code", "task=fetch_pick", "scale=paper", "fm.coeff=10"]),
    ("fmirl_ppo", ["ppo.clip_epsilon=1.0", "ppo.log_std_init=-1", "threads=null"]),
    ("fmirl_sac", ["sac.buffer_size=256", "sac.batch_size=256", "sac.init_random_frames=256"]),
    ("fmirl_sac", ["method=gail", "sac.batch_size=100000"]),  # no generator: only buffer and frames bound it
    ("fmirl_sac", ["collector.frames_per_batch=100", "collector.total_frames=400", "sac.init_random_frames=100",
                   "sac.batch_size=64", "sac.buffer_size=2000", "fm.pool_size=256"]),  # conftest.TINY["fmirl_sac"]
    ("fmirl_ppo", ["fm.coeff=0", "fm.pool_size=16"]),  # no generator: the pool is not built
])
def test_the_edges_and_the_largest_documented_values_pass(recipe, overrides):
    check_config(_compose(recipe, *overrides), recipe)
