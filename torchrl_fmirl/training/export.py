"""The deployable student, in one of two files that carry no code:

* ``student.pt2``: one ``torch.export`` program, loadable with plain torch. ``torch.export.load``
  can unpickle (weights, constants, sample inputs) and evaluate text (every symbolic shape is a
  string handed to ``sympy.sympify``, which runs ``eval``), so :func:`check_student_file` reads
  the archive first and refuses anything but tensors, ATen calls and plain shape formulas.
* ``student.safetensors``: the weights of a plain MLP student (safetensors: a JSON header and raw
  tensor bytes, no pickle) and its architecture as JSON metadata; :func:`load_student` rebuilds the
  network from it with neither ``torch.export`` nor pickle. Only students whose mean network is an
  MLP (``nn.Linear`` layers and one activation) can be written this way.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import NoReturn

import torch
from torch import nn

from torchrl_fmirl.training.student_pt2 import UnsafeStudentError, check_pt2_student, refuse_student_file


class DeployedPolicy(nn.Module):
    """Raw observation ``(*batch, ds)`` → deterministic action ``(*batch, da)``: normalizes
    with the training statistics, runs the student's mean network, clips to the bounds."""

    # buffers (registered in __init__), declared for the type checker
    obs_loc: torch.Tensor
    obs_scale: torch.Tensor
    action_low: torch.Tensor
    action_high: torch.Tensor

    def __init__(self, mean_net: nn.Module, obs_loc, obs_scale, action_low, action_high):
        super().__init__()
        self.mean_net = mean_net
        self.register_buffer("obs_loc", torch.as_tensor(obs_loc, dtype=torch.float32).clone())
        self.register_buffer("obs_scale", torch.as_tensor(obs_scale, dtype=torch.float32).clone())
        self.register_buffer("action_low", torch.as_tensor(action_low, dtype=torch.float32).clone())
        self.register_buffer("action_high", torch.as_tensor(action_high, dtype=torch.float32).clone())

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        x = (observation.float() - self.obs_loc) / self.obs_scale
        return torch.maximum(torch.minimum(self.mean_net(x), self.action_high), self.action_low)


SAFETENSORS_SUFFIX = ".safetensors"


def export_student(policy: DeployedPolicy, path: str | os.PathLike) -> Path:
    """Save ``policy`` atomically (temporary file, check, rename) as a file that carries no code.

    ``path`` ending in ``.safetensors``: the weights and the architecture (see the module
    docstring; only MLP mean networks, else a ``ValueError``). Any other name: a ``torch.export``
    program with a dynamic batch size; load it back without this package with
    ``torch.export.load(path).module()(observation)`` for observations of shape ``(batch, ds)``.
    Either way :func:`load_student` reads it back, and the file is checked the way
    :func:`load_student` checks it before it is moved into place.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        if path.suffix == SAFETENSORS_SUFFIX:
            _write_safetensors_student(policy, tmp, path)
            _check_safetensors_student(tmp)  # never write a student that load_student would refuse
        else:
            example = torch.zeros(2, policy.obs_loc.shape[-1])
            batch = torch.export.Dim("batch", min=1)
            with torch.no_grad():
                program = torch.export.export(policy.eval(), (example,), dynamic_shapes={"observation": {0: batch}})
            with open(tmp, "wb") as f:
                torch.export.save(program, f)
            check_pt2_student(tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    return path


def check_student_file(path: str | os.PathLike) -> None:
    """Refuse (:class:`UnsafeStudentError`, naming the file and what is wrong) a student file
    that would run code when opened, or that is not a student. ``.safetensors`` files: see
    :func:`_check_safetensors_student`; any other name is read as a ``.pt2`` program
    (:func:`~torchrl_fmirl.training.student_pt2.check_pt2_student`)."""
    path = Path(path)
    if path.suffix == SAFETENSORS_SUFFIX:
        _check_safetensors_student(path)
    else:
        check_pt2_student(path)


# --------------------------------------------------------------------------------- .safetensors

STUDENT_METADATA_KEY = "torchrl_fmirl.student"
_FORMAT = "torchrl_fmirl.student"
_FORMAT_VERSION = 1
# name -> (class, the constructor's settings that must be left at their defaults); exact classes
# only, so a subclass with another forward is never mistaken for one of these
_ACTIVATIONS: dict[str, tuple[type[nn.Module], dict]] = {
    "tanh": (nn.Tanh, {}), "relu": (nn.ReLU, {}), "elu": (nn.ELU, {"alpha": 1.0}),
    "silu": (nn.SiLU, {}), "gelu": (nn.GELU, {"approximate": "none"}), "sigmoid": (nn.Sigmoid, {}),
}
_HEADS = ("mean", "tanh_squash")
_METADATA_FIELDS = ("format", "format_version", "observation_dim", "action_dim", "hidden_sizes", "activation",
                    "head")


class _TanhSquashedMean(nn.Module):
    """``low + (high − low) · (tanh(first half of net(x)) + 1) / 2``: the deterministic action of
    a SAC student (:class:`torchrl_fmirl.experts.rl.TanhMeanNetwork`, the same operations), rebuilt."""

    low: torch.Tensor
    high: torch.Tensor

    def __init__(self, net: nn.Module, low: torch.Tensor, high: torch.Tensor):
        super().__init__()
        self.net = net
        self.register_buffer("low", low)
        self.register_buffer("high", high)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        loc = self.net(observation).chunk(2, dim=-1)[0]
        return self.low + (self.high - self.low) * (torch.tanh(loc) + 1) / 2


def _mlp_layers(net: nn.Module, path) -> tuple[list[nn.Linear], str | None]:
    """The ``nn.Linear`` layers of a plain MLP (``Linear (activation Linear)*``, one activation
    class, every layer with a bias) and the activation's name; ``ValueError`` for anything else.
    Exact classes only (``nn.Linear``, ``nn.Sequential``, torchrl's ``MLP`` with an int
    ``out_features``, whose forward is then the ``nn.Sequential`` one), so a subclass with
    another forward is never written as a plain MLP."""
    from torchrl.modules import MLP

    def not_plain(why: str) -> NoReturn:
        raise ValueError(f"export_student({path}): {why}; only plain MLP students can be written as "
                         f"{SAFETENSORS_SUFFIX}, export this one as .pt2 instead.")

    if type(net) is nn.Linear:
        modules: list[nn.Module] = [net]
    elif type(net) is nn.Sequential or (type(net) is MLP and type(getattr(net, "out_features", None)) is int):
        modules = list(net.children())
    else:
        not_plain(f"the mean network is a {type(net).__name__}, not nn.Linear layers and one activation")
    linears, activations = modules[0::2], modules[1::2]
    names = set()
    for act in activations:
        name = next((n for n, (cls, fixed) in _ACTIVATIONS.items() if type(act) is cls
                     and all(getattr(act, k, None) == v for k, v in fixed.items())), None)
        if name is None:
            not_plain(f"activation {act!r} is not one of {sorted(_ACTIVATIONS)} with default settings")
        names.add(name)
    if len(names) > 1 or len(linears) != len(activations) + 1:
        not_plain("the mean network is not Linear (activation Linear)* with a single activation")
    for layer in linears:
        if type(layer) is not nn.Linear or layer.bias is None:
            not_plain(f"layer {layer!r} is not an nn.Linear with a bias")
    return linears, names.pop() if names else None  # type: ignore[return-value]


def _write_safetensors_student(policy: DeployedPolicy, tmp: Path, path: Path) -> None:
    """Write ``policy`` to ``tmp`` (errors name ``path``, the file being exported)."""
    from torchrl_fmirl.experts.rl import TanhMeanNetwork

    try:
        from safetensors.torch import save_file
    except ImportError:
        raise ImportError("writing a .safetensors student needs the safetensors package "
                          "(pip install safetensors)") from None
    mean_net, head = policy.mean_net, "mean"
    tensors: dict[str, torch.Tensor] = {}
    if isinstance(mean_net, TanhMeanNetwork):  # a SAC student: its bounds are buffers of the head
        head, tensors["head.low"], tensors["head.high"] = "tanh_squash", mean_net.get_buffer("low"), \
            mean_net.get_buffer("high")
        mean_net = mean_net.net
    linears, activation = _mlp_layers(mean_net, path)
    ds, out = linears[0].in_features, linears[-1].out_features
    if head == "tanh_squash" and out % 2:
        raise ValueError(f"export_student({path}): the SAC network's output ({out}) is not (loc, scale) pairs.")
    da = out // 2 if head == "tanh_squash" else out
    for i, layer in enumerate(linears):
        tensors[f"mlp.{i}.weight"], tensors[f"mlp.{i}.bias"] = layer.weight, layer.bias
    # stored at their full size (the network's input / action size): the loader checks them against it
    for name, value, size in (("obs_loc", policy.obs_loc, ds), ("obs_scale", policy.obs_scale, ds),
                              ("action_low", policy.action_low, da), ("action_high", policy.action_high, da),
                              ("head.low", tensors.get("head.low"), da), ("head.high", tensors.get("head.high"), da)):
        if value is None:
            continue
        try:
            tensors[name] = value.expand(size)
        except RuntimeError:
            raise ValueError(f"export_student({path}): {name} has shape {list(value.shape)}, which does not fit "
                             f"the network's size {size}.") from None
    for name, t in tensors.items():
        if t.dtype != torch.float32:
            raise ValueError(f"export_student({path}): tensor {name!r} is {t.dtype}; a .safetensors student "
                             "holds float32 tensors.")
    metadata = {"format": _FORMAT, "format_version": _FORMAT_VERSION, "observation_dim": int(ds),
                "action_dim": int(da), "hidden_sizes": [int(layer.out_features) for layer in linears[:-1]],
                "activation": activation, "head": head}
    save_file({k: t.detach().cpu().contiguous().clone() for k, t in tensors.items()}, tmp,
              metadata={STUDENT_METADATA_KEY: json.dumps(metadata)})


def _read_safetensors_student(path: str | os.PathLike) -> tuple[dict, dict[str, torch.Tensor]]:
    """The validated architecture and tensors of a ``.safetensors`` student; every problem is an
    :class:`UnsafeStudentError` naming the file and the metadata field or tensor. The header
    (metadata, names, dtypes, shapes) is checked before any tensor is read."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No student file at {path}.")
    try:
        from safetensors import safe_open
    except ImportError:
        raise ImportError("reading a .safetensors student needs the safetensors package "
                          "(pip install safetensors)") from None

    def bad(why: str) -> NoReturn:
        refuse_student_file(path, why)

    def field(meta: dict, name: str, ok, expected: str):
        value = meta.get(name)
        if name not in meta or not ok(value):
            bad(f"metadata field {name!r} must be {expected}, got {json.dumps(value)[:80]}"
                if name in meta else f"metadata field {name!r} is missing")
        return value

    try:
        reader = safe_open(str(path), framework="pt", device="cpu")
    except Exception as err:  # noqa: BLE001 - safetensors raises its own error types for any bad header
        raise UnsafeStudentError(f"{path}: not a safetensors student file ({type(err).__name__}: "
                                 f"{' '.join(str(err).split())[:200]})") from None
    with reader:
        raw = (reader.metadata() or {}).get(STUDENT_METADATA_KEY)
        if raw is None:
            bad(f"no {STUDENT_METADATA_KEY!r} metadata (not a torchrl_fmirl student)")
        try:
            meta = json.loads(raw)
        except ValueError:
            bad(f"the {STUDENT_METADATA_KEY!r} metadata is not JSON")
        if not isinstance(meta, dict):
            bad(f"the {STUDENT_METADATA_KEY!r} metadata is not a JSON object")
        unknown = sorted(set(meta) - set(_METADATA_FIELDS))
        if unknown:
            bad(f"unknown metadata field {unknown[0]!r}")

        def positive_int(v):
            return type(v) is int and v > 0

        field(meta, "format", lambda v: v == _FORMAT, repr(_FORMAT))
        field(meta, "format_version", lambda v: v == _FORMAT_VERSION, str(_FORMAT_VERSION))
        ds = field(meta, "observation_dim", positive_int, "a positive integer")
        da = field(meta, "action_dim", positive_int, "a positive integer")
        hidden = field(meta, "hidden_sizes", lambda v: isinstance(v, list) and all(map(positive_int, v)),
                       "a list of positive integers")
        head = field(meta, "head", lambda v: v in _HEADS, f"one of {list(_HEADS)}")
        if hidden:
            field(meta, "activation", lambda v: v in _ACTIVATIONS, f"one of {sorted(_ACTIVATIONS)}")
        else:
            field(meta, "activation", lambda v: v is None, "null (no hidden layers)")

        sizes = [ds, *hidden, 2 * da if head == "tanh_squash" else da]
        expected = {"obs_loc": [ds], "obs_scale": [ds], "action_low": [da], "action_high": [da]}
        for i in range(len(sizes) - 1):
            expected[f"mlp.{i}.weight"], expected[f"mlp.{i}.bias"] = [sizes[i + 1], sizes[i]], [sizes[i + 1]]
        if head == "tanh_squash":
            expected["head.low"], expected["head.high"] = [da], [da]
        names = set(reader.keys())
        if names != set(expected):
            extra, missing = sorted(names - set(expected)), sorted(set(expected) - names)
            bad(f"tensor {(extra or missing)[0]!r} is {'not part of' if extra else 'missing from'} the student "
                f"that the metadata describes (hidden_sizes {hidden}, head {head!r})")
        for name, shape in expected.items():
            info = reader.get_slice(name)
            if info.get_dtype() != "F32" or list(info.get_shape()) != shape:
                bad(f"tensor {name!r} must be F32 of shape {shape}, got {info.get_dtype()} {list(info.get_shape())}")
        tensors = {name: reader.get_tensor(name) for name in expected}
    for name, t in tensors.items():
        if name in ("action_low", "action_high"):  # ±inf: an unbounded action space (clipping is a no-op)
            if t.isnan().any():
                bad(f"tensor {name!r} has NaN values")
        elif not t.isfinite().all():
            bad(f"tensor {name!r} is not finite")
    if not (tensors["obs_scale"] > 0).all():
        bad("tensor 'obs_scale' must be positive (observations are divided by it)")
    for low, high in (("action_low", "action_high"), ("head.low", "head.high")):
        if low in tensors and not (tensors[low] <= tensors[high]).all():
            bad(f"tensor {low!r} must be <= {high!r}")
    return meta, tensors


def _check_safetensors_student(path: str | os.PathLike) -> None:
    """Refuse (:class:`UnsafeStudentError`, naming the file and the field) a ``.safetensors``
    student whose metadata or tensors do not describe the MLP student it claims to be:
    the ``torchrl_fmirl.student`` JSON metadata (format, version, ``observation_dim``,
    ``action_dim``, ``hidden_sizes``, ``activation``, ``head``; nothing else), the exact set
    of tensors it implies, each float32 of its shape, finite (the action bounds may be ±inf),
    ``obs_scale > 0`` and ``low <= high``. The format cannot hold code: safetensors is a JSON
    header plus raw bytes, and the architecture is built here from the whitelisted names."""
    _read_safetensors_student(path)


def _load_safetensors_student(path: str | os.PathLike) -> nn.Module:
    """The :class:`DeployedPolicy` a checked ``.safetensors`` student describes: its modules are
    built here from the whitelisted names (``nn.Linear``, the activation, the tanh head), so the
    actions are bit-identical to the exported policy's."""
    meta, t = _read_safetensors_student(path)
    sizes = [meta["observation_dim"], *meta["hidden_sizes"], t[f"mlp.{len(meta['hidden_sizes'])}.bias"].shape[0]]
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        if i:
            layers.append(_ACTIVATIONS[meta["activation"]][0]())
        linear = torch.nn.utils.skip_init(nn.Linear, sizes[i], sizes[i + 1])  # no random init: the RNG is untouched
        linear.load_state_dict({"weight": t[f"mlp.{i}.weight"], "bias": t[f"mlp.{i}.bias"]})
        layers.append(linear)
    mean_net: nn.Module = nn.Sequential(*layers)
    if meta["head"] == "tanh_squash":
        mean_net = _TanhSquashedMean(mean_net, t["head.low"], t["head.high"])
    policy = DeployedPolicy(mean_net, t["obs_loc"], t["obs_scale"], t["action_low"], t["action_high"])
    return policy.eval().requires_grad_(False)


# -------------------------------------------------------------------------------------- loading


class _AnyBatchShape(nn.Module):
    """Lets an exported ``(batch, ds) -> (batch, da)`` program take ``(ds,)`` or ``(*batch, ds)``."""

    def __init__(self, program: nn.Module):
        super().__init__()
        self.program = program

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        lead = observation.shape[:-1]
        action = self.program(observation.reshape(-1, observation.shape[-1]))
        return action.reshape(*lead, action.shape[-1])


def load_student(path: str | os.PathLike) -> nn.Module:
    """The deployable student saved by :func:`export_student`, accepting observations of shape
    ``(ds,)`` or ``(*batch, ds)`` (plain ``torch.export.load(path).module()`` takes ``(batch, ds)``).

    The file is checked first (:func:`check_student_file`): a program that would unpickle or
    execute code on opening, or a file that is not a student, is refused with an
    :class:`UnsafeStudentError` naming it. A ``.safetensors`` student is rebuilt from its
    architecture metadata (a :class:`DeployedPolicy`), with neither torch.export nor pickle."""
    if Path(path).suffix == SAFETENSORS_SUFFIX:
        return _load_safetensors_student(path)
    check_pt2_student(path)
    try:
        program = torch.export.load(str(path))
    except Exception as err:  # noqa: BLE001 - any failure of a checked file: corrupt
        raise UnsafeStudentError(f"{path}: not a loadable torch.export program ({type(err).__name__}: "
                                 f"{' '.join(str(err).split())[:200]})") from None
    return _AnyBatchShape(program.module())
