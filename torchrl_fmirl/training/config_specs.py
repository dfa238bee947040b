"""Value types of the recipes' config schema: each checks one value and describes itself in
the error (``config: <key> must be <description>, got <value>``, one line, no chained traceback),
and the physical bounds the schema's numeric keys share (:data:`SEED`, :data:`THREADS`, ... below,
each with the reason for its limit)."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, NoReturn

__all__ = ["Spec", "Int", "Float", "Bool", "Str", "Label", "Choice", "Nullable", "OneOf", "List", "Device",
           "spec_field", "BOOL_OR_AUTO", "POS_INT", "NONNEG_INT", "POS", "NONNEG", "UNIT", "SIZES", "ANY_NUMBER",
           "fail",
           # bounded specs (the reasons are next to their definitions)
           "MAX_SEED", "MAX_THREADS", "MAX_WORKERS", "MAX_ENVS", "MAX_FRAMES", "MAX_BATCH_FRAMES", "MAX_EPISODES",
           "MAX_EPISODE_STEPS", "MAX_DEMO_COUNT", "MAX_GRAD_STEPS", "MAX_EPOCHS", "MAX_UPDATES", "MAX_ODE_STEPS",
           "MAX_SAMPLES", "MAX_WIDTH", "MAX_LAYERS", "MAX_MINIBATCH", "MAX_POOL", "MAX_BUFFER", "MAX_LR",
           "MAX_ADAM_EPS", "MAX_COEFF", "MAX_MAGNITUDE", "MAX_LOG_STD", "MAX_UTD", "MAX_NOISE_SCALE",
           "MAX_TEMPERATURE",
           "SEED", "THREADS", "WORKERS", "ENVS", "FRAMES", "BATCH_FRAMES", "EPISODES", "EPISODE_STEPS", "DEMO_COUNT",
           "GRAD_STEPS", "NONNEG_GRAD_STEPS", "EPOCHS", "UPDATES", "ODE_STEPS", "SAMPLES", "WIDTH", "LAYERS",
           "MINIBATCH", "POOL", "NONNEG_POOL", "BUFFER", "LR", "ADAM_EPS", "COEFF", "OFFSET", "MAGNITUDE",
           "GRAD_NORM", "LOG_STD", "UTD", "NOISE_SCALE", "TEMPERATURE", "CLIP_EPSILON", "BOUNDED_SIZES"]


def spec_field(default, spec: Spec, *, resume_mutable: bool = False, optional: bool = False):
    """A config dataclass field with its range check and its resume contract: ``spec`` (e.g.
    ``POS_INT`` or ``Choice(("a", "b"))``) in the field's metadata, which
    :func:`~torchrl_fmirl.training.config_schema.check_config` applies, and ``resume_mutable``:
    whether ``--resume <run dir> key=value`` may change the key (the checkpoint would otherwise
    silently win over it, so every other key given with ``--resume`` is refused). ``optional``: a
    config may leave the key out (a user's own task preset without it). Every field of a config
    section has one."""
    metadata: dict[str, Any] = {"spec": spec, "resume_mutable": resume_mutable}
    if optional:
        metadata["optional"] = True
    if isinstance(default, list):
        value = list(default)
        return field(default_factory=lambda: list(value), metadata=metadata)
    return field(default=default, metadata=metadata)


class Spec:
    def check(self, key: str, value: Any) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover - interface
        raise NotImplementedError


def fail(key: str, what: str, value: Any) -> NoReturn:
    """Raise the one-line ``config: <key> must be <what>, got <value>``. ``from None``: the specs
    that wrap others (:class:`Nullable`, :class:`OneOf`, :class:`List`) call this while handling
    the inner spec's error, whose message the outer one replaces (no chained traceback)."""
    raise ValueError(f"config: {key} must be {what}, got {_one_line(_repr(value))}") from None


def _repr(value) -> str:
    try:
        return repr(value)
    except ValueError:  # an int past Python's 4300-digit str() limit
        return "an integer of more than 4300 digits"


def _one_line(text: str, limit: int = 200) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _num(x) -> str:
    """A bound as the error prints it: integers in full (``10000000``, what a command line
    takes), other floats in ``%g`` (``1e-06``)."""
    if isinstance(x, int) or (isinstance(x, float) and x.is_integer() and abs(x) < 1e16):
        return str(int(x))
    return f"{x:g}"


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Int(Spec):
    lo: int | None = None
    hi: int | None = None

    def describe(self):
        if self.lo is not None and self.hi is not None:
            return f"an integer in [{_num(self.lo)}, {_num(self.hi)}]"
        if self.lo is not None:
            return f"an integer >= {_num(self.lo)}"
        if self.hi is not None:
            return f"an integer <= {_num(self.hi)}"
        return "an integer"

    def check(self, key, value):
        if not _is_int(value) or (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
            fail(key, self.describe(), value)


@dataclass(frozen=True)
class Float(Spec):
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def describe(self):
        lo = "-inf" if self.lo is None else _num(self.lo)
        hi = "inf" if self.hi is None else _num(self.hi)
        if self.lo is not None and self.hi is None:
            return f"a finite number {'>' if self.lo_open else '>='} {lo}"
        if self.lo is None and self.hi is None:
            return "a finite number"
        return f"a number in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"

    def check(self, key, value):
        # an int is compared exactly (math.isfinite would raise OverflowError on a 400-digit one)
        if not _is_number(value) or (isinstance(value, float) and not math.isfinite(value)):
            fail(key, self.describe(), value)
        if self.lo is not None and (value < self.lo or (self.lo_open and value == self.lo)):
            fail(key, self.describe(), value)
        if self.hi is not None and (value > self.hi or (self.hi_open and value == self.hi)):
            fail(key, self.describe(), value)


@dataclass(frozen=True)
class Bool(Spec):
    def describe(self):
        return "true or false"

    def check(self, key, value):
        if not isinstance(value, bool):
            fail(key, self.describe(), value)


@dataclass(frozen=True)
class Str(Spec):
    nonempty: bool = True

    def describe(self):
        return "a non-empty string" if self.nonempty else "a string"

    def check(self, key, value):
        if not isinstance(value, str) or (self.nonempty and not value):
            fail(key, self.describe(), value)


_LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class Label(Spec):
    """A name that ends up in paths and logger names (``algorithm``: ``fmirl``, ``fmirl_beta0``,
    ...): letters, digits, ``_``, ``.``, ``-``, no path separators."""

    def describe(self):
        return "a name of letters, digits, '_', '.' or '-'"

    def check(self, key, value):
        if not isinstance(value, str) or not _LABEL.match(value):
            fail(key, self.describe(), value)


@dataclass(frozen=True)
class Choice(Spec):
    values: tuple

    def describe(self):
        return "one of " + ", ".join(repr(v) for v in self.values)

    def check(self, key, value):
        if isinstance(value, bool) and not any(isinstance(v, bool) for v in self.values):
            fail(key, self.describe(), value)
        if value not in self.values:
            fail(key, self.describe(), value)


@dataclass(frozen=True)
class Nullable(Spec):
    inner: Spec

    def describe(self):
        return f"null or {self.inner.describe()}"

    def check(self, key, value):
        if value is not None:
            try:
                self.inner.check(key, value)
            except ValueError:
                fail(key, self.describe(), value)


@dataclass(frozen=True)
class OneOf(Spec):
    options: tuple

    def describe(self):
        return " or ".join(o.describe() for o in self.options)

    def check(self, key, value):
        for option in self.options:
            try:
                option.check(key, value)
                return
            except ValueError:
                pass
        fail(key, self.describe(), value)


@dataclass(frozen=True)
class List(Spec):
    item: Spec
    min_len: int = 1
    length: int | None = None
    max_len: int | None = None

    def describe(self):
        if self.length is not None:
            head = f"a list of {self.length} "
        else:
            head = "a non-empty list of " if self.min_len else "a list of "
            if self.max_len is not None:
                head += f"at most {self.max_len} "
        return head + f"values each {self.item.describe()}"

    def check(self, key, value):
        if not isinstance(value, (list, tuple)) or len(value) < self.min_len or (
                self.length is not None and len(value) != self.length) or (
                self.max_len is not None and len(value) > self.max_len):
            fail(key, self.describe(), value)
        for i, v in enumerate(value):
            try:
                self.item.check(f"{key}[{i}]", v)
            except ValueError:
                fail(key, self.describe(), value)


_DEVICE = re.compile(r"^(cpu|cuda|auto|cuda:\d+)$")


@dataclass(frozen=True)
class Device(Spec):
    def describe(self):
        return "cpu, cuda, cuda:N or auto"

    def check(self, key, value):
        if not isinstance(value, str) or not _DEVICE.match(value):
            fail(key, self.describe(), value)


POS_INT, NONNEG_INT = Int(1), Int(0)
POS, NONNEG = Float(0, lo_open=True), Float(0)
UNIT = Float(0, 1)
BOOL_OR_AUTO = OneOf((Bool(), Choice(("auto",))))
"""A switch that may also be ``auto`` (the recipe decides from the run's size)."""
ANY_NUMBER = Float()

# ---------------------------------------------------------------- physical bounds
# Every numeric key of the schema has an upper bound, so a huge value (seed=2**70, threads=10000,
# eval.episodes=1000000000, discriminator.lr=1e30) is refused up front with the key's name instead
# of failing later in numpy, the allocator or an endless loop. The bounds are constants, not read
# from the machine (os.cpu_count(), free memory), so a config valid on one machine is valid on all.
# Each sits well above every value in recipes/config/** and the docs (tests/training/test_config_bounds.py
# checks all shipped presets).
MAX_SEED = 2**31 - 1
"""np.random.seed takes [0, 2**32 - 1] (torch: 2**64 - 1); the recipes also seed the eval env with
seed + 10_000 and a resumed collector with seed + iteration, so seeds stop at int32's max to leave
those derived seeds inside numpy's range."""
MAX_THREADS = 1024
"""torch intra-op threads: above the hardware threads of today's largest 2-socket servers (768), and
more threads than cores only slow torch down; 10000 makes OpenMP spawn threads until allocation fails."""
MAX_WORKERS = 1024
"""collector processes (process/ray backends), each with env.num_envs envs: as many as cores."""
MAX_ENVS = 4096
"""envs stepped side by side in one process (each a MuJoCo/gymnasium instance, ~1-10 MB): 4096 of
them are GBs already; the shipped presets use 8 (paper scale 32)."""
MAX_FRAMES = 10**12
"""a frame count (total frames, eval interval, random warm-up frames): 10^12 env steps is years at
10^4 frames/s; the paper's longest run is 2.5e7."""
MAX_BATCH_FRAMES = 10**7
"""frames of one collected batch, held in memory with observations, next observations, actions,
log-probs, values (~0.5-2 KB a frame): 10^7 frames is 5-20 GB; the paper's batches are 16000."""
MAX_EPISODES = 100_000
"""evaluation episodes per evaluation, run one after another: 10^5 x 1000 steps is already hours; the
recipes use 10-20 (eval.episodes=1e9 would loop for ever)."""
MAX_EPISODE_STEPS = 10**6
"""steps of one episode (time limit, demonstration subsample stride): the longest shipped is 1000."""
MAX_DEMO_COUNT = 10**9
"""demonstration transitions or episodes to keep: a set of 10^9 transitions is ~100 GB in memory."""
MAX_GRAD_STEPS = 10**9
"""gradient steps (BC training, FM pretraining) and their intervals: 10^9 is weeks at 1 ms a step."""
MAX_EPOCHS = 10_000
"""passes over one batch (PPO epochs): each is a full pass; the recipes use 10."""
MAX_UPDATES = 10_000
"""discriminator updates per collected batch: the profiles use 8-16."""
MAX_ODE_STEPS = 10_000
"""Euler / DDPM steps (each a network pass over the batch) and the antithetic time grid: 100 is the
paper's, DDPMs use <= 1000."""
MAX_SAMPLES = 10_000
"""Monte-Carlo draws per transition (reward S, FPO draws, Hutchinson probes): the reward pass runs
batch x S network rows; the paper's S = 100 on a 16000-frame batch is 1.6e6 rows."""
MAX_WIDTH = 16384
"""a layer width (hidden sizes, latent size, time frequencies): a 16384 x 16384 float32 layer is 1 GiB,
4 GiB with its gradient and Adam's two moments; the widest shipped is 1024."""
MAX_LAYERS = 256
"""layers / residual blocks of one network (and the length of a hidden_sizes list): the shipped are 2-4."""
MAX_MINIBATCH = 10**6
"""rows of one minibatch (SAC, discriminator, BC, pretraining): activations of 10^6 rows x 1024 wide
are 4 GB per layer before autograd keeps them; the recipes use 64-512."""
MAX_POOL = 10**6
"""generated (state, action) pairs per iteration (fm.num_generated, fm.pool_size), solved in one
batched ODE pass: 10^6 rows x 1024 wide is 4 GB of activations; the shipped pools are 16384."""
MAX_BUFFER = 10**8
"""replay-buffer transitions, allocated up front at the first write (~0.2-1 KB each with both
observations, normalized and raw): 20-100 GB at 10^8; the longest shipped run (2.5e7 frames) fits."""
MAX_LR = 1.0
"""an Adam learning rate: Adam moves every weight by ~lr a step, so at lr >= 1 one step is as large
as the weights themselves (O(1/sqrt(width))); the recipes use 1e-4 .. 1e-3."""
MAX_ADAM_EPS = 1.0
"""Adam's epsilon: at eps >= 1 the denominator is eps for every gradient < 1, i.e. plain SGD; the
recipes use 1e-12 .. 1e-8."""
MAX_COEFF = 1e6
"""a weight on a loss term (beta, gradient penalty, entropy, critic, FM terms, weight decay): 10^6
already leaves every other term below float32's rounding of the sum; the shipped are <= 10."""
MAX_MAGNITUDE = 1e6
"""a reward-scale value (reward offset, logit clip, reward clip, VAIL's I_c and beta_init, SAC's
initial alpha, grad-norm clip): rewards are float32 (~7 digits), so past 10^6 the learned part of an
offset reward is rounded away and squared returns in the critic's loss head for inf; a gradient-norm
clip of 10^6 already clips nothing in a healthy run. The recipes use <= 20."""
MAX_LOG_STD = 20.0
"""|initial log-std| of the Gaussian student: exp(+-20) and its square (the variance in the
log-prob) stay inside float32; the recipes use 0 and -1."""
MAX_UTD = 1000.0
"""SAC updates per collected frame: high-UTD methods use <= 20; 1000 is 10^6 SAC steps per 1000 frames."""
MAX_NOISE_SCALE = 1000.0
"""std of the FM source noise on standardized inputs: the squared FM errors grow with its square;
the profiles use 0.5 and 1."""
MAX_TEMPERATURE = 1e6
"""T of logit = (Dist0 - Dist1) / T: past 10^6 every logit is 0 and the discriminator says nothing;
the profiles use 0.1 and 1."""

SEED = Int(0, MAX_SEED)
THREADS = Int(1, MAX_THREADS)
WORKERS = Int(1, MAX_WORKERS)
ENVS = Int(1, MAX_ENVS)
FRAMES = Int(1, MAX_FRAMES)
BATCH_FRAMES = Int(1, MAX_BATCH_FRAMES)
EPISODES = Int(1, MAX_EPISODES)
EPISODE_STEPS = Int(1, MAX_EPISODE_STEPS)
DEMO_COUNT = Int(1, MAX_DEMO_COUNT)
GRAD_STEPS, NONNEG_GRAD_STEPS = Int(1, MAX_GRAD_STEPS), Int(0, MAX_GRAD_STEPS)
EPOCHS = Int(1, MAX_EPOCHS)
UPDATES = Int(0, MAX_UPDATES)
ODE_STEPS = Int(1, MAX_ODE_STEPS)
SAMPLES = Int(1, MAX_SAMPLES)
WIDTH = Int(1, MAX_WIDTH)
LAYERS = Int(1, MAX_LAYERS)
MINIBATCH = Int(1, MAX_MINIBATCH)
POOL, NONNEG_POOL = Int(1, MAX_POOL), Int(0, MAX_POOL)
BUFFER = Int(1, MAX_BUFFER)
LR = Float(0, MAX_LR, lo_open=True)
ADAM_EPS = Float(0, MAX_ADAM_EPS, lo_open=True)
COEFF = Float(0, MAX_COEFF)
OFFSET = Float(-MAX_MAGNITUDE, MAX_MAGNITUDE)
MAGNITUDE = Float(0, MAX_MAGNITUDE, lo_open=True)
GRAD_NORM = Float(0, MAX_MAGNITUDE, lo_open=True)
LOG_STD = Float(-MAX_LOG_STD, MAX_LOG_STD)
UTD = Float(0, MAX_UTD, lo_open=True)
NOISE_SCALE = Float(0, MAX_NOISE_SCALE, lo_open=True)
TEMPERATURE = Float(0, MAX_TEMPERATURE, lo_open=True)
CLIP_EPSILON = Float(0, 1, lo_open=True)
"""PPO's ratio clip: the ratio is kept in [1 - eps, 1 + eps] through log1p(-eps), NaN for eps > 1."""
BOUNDED_SIZES = List(WIDTH, max_len=MAX_LAYERS)
SIZES = BOUNDED_SIZES
"""hidden-layer widths: 1 to MAX_LAYERS layers, each of 1 to MAX_WIDTH units."""
