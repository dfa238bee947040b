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

import ast
import io
import json
import os
import re
import zipfile
from pathlib import Path
from typing import NoReturn

import torch
from torch import nn


class UnsafeStudentError(ValueError):
    """A student file that would unpickle or execute code when opened (or is not a student)."""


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
            _check_pt2_student(tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    return path


def _refuse(path, why: str) -> NoReturn:
    raise UnsafeStudentError(f"{path}: refused, {why}; the student was not loaded and nothing in it ran")


def check_student_file(path: str | os.PathLike) -> None:
    """Refuse (:class:`UnsafeStudentError`, naming the file and what is wrong) a student file
    that would run code when opened, or that is not a student. ``.safetensors`` files: see
    :func:`_check_safetensors_student`; any other name is read as a ``.pt2`` program
    (:func:`_check_pt2_student`)."""
    path = Path(path)
    if path.suffix == SAFETENSORS_SUFFIX:
        _check_safetensors_student(path)
    else:
        _check_pt2_student(path)


# ---------------------------------------------------------------------------------------- .pt2


def _tensor_payload_prefixes() -> tuple[str, ...]:
    """File-name prefixes torch.export uses for raw tensor payloads (weights, tensor constants);
    custom-object and opaque-object constants (pickles) have other prefixes."""
    from torch.export.pt2_archive import constants as c

    unsafe = (c.CUSTOM_OBJ_FILENAME_PREFIX, c.OPAQUE_OBJ_FILENAME_PREFIX)
    safe = (c.WEIGHT_FILENAME_PREFIX, c.TENSOR_CONSTANT_FILENAME_PREFIX)
    if any(u.startswith(s_) or s_.startswith(u) for u in unsafe for s_ in safe):
        raise RuntimeError("torch.export payload prefixes overlap; check_student_file needs updating")
    return safe


_TENSOR_PAYLOADS = _tensor_payload_prefixes()
_SAFE_TARGET = re.compile(r"^(torch\.ops\.aten\.[A-Za-z0-9_]+(\.[A-Za-z0-9_]+)?|_operator\.[a-z_]+)$")

# Symbolic shapes. torch.export writes each one as sympy's ``srepr`` text, e.g.
# ``Symbol('s18', positive=True, integer=True)`` for the dynamic batch size (older torch wrote
# ``str(expr)``, e.g. ``s18`` or ``2*s18``), and torch.export.load passes it to ``sympy.sympify``,
# i.e. to ``eval``. A student has one dynamic dimension, the batch, so the only formulas it needs
# are backed size symbols (``s<N>``), integers, ``+ - * //`` and parentheses, spelled either way;
# the text is parsed with ``ast`` (never evaluated) and every node of the tree must be one of those.
_SYMBOL_NAME = re.compile(r"s[0-9]{1,9}")
_SYMBOL_ASSUMPTIONS = frozenset({"positive", "nonnegative", "integer", "real", "finite"})
_SYMPY_OPERATIONS = {"Add": (1, None), "Mul": (1, None), "FloorDiv": (2, 2)}  # name: (min, max) arguments
_MAX_EXPR_CHARS = 1000


def _is_shape_formula(text) -> bool:
    """Whether ``text`` is a plain size formula (see above): nothing in it can call anything but
    ``Symbol``/``Integer``/``Add``/``Mul``/``FloorDiv`` on literals when sympy evaluates it."""
    if not isinstance(text, str) or not 0 < len(text) <= _MAX_EXPR_CHARS or not text.isascii():
        return False
    try:
        tree = ast.parse(text, mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return False

    def integer(node) -> bool:
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            node = node.operand
        return isinstance(node, ast.Constant) and type(node.value) is int

    def formula(node, depth: int = 0) -> bool:
        if depth > 32:
            return False
        if integer(node):
            return True
        if isinstance(node, ast.Name):  # str(expr) form: a symbol; sympify makes it a Symbol
            return _SYMBOL_NAME.fullmatch(node.id) is not None
        if isinstance(node, ast.UnaryOp):
            return isinstance(node.op, ast.USub) and formula(node.operand, depth + 1)
        if isinstance(node, ast.BinOp):
            return isinstance(node.op, (ast.Add, ast.Sub, ast.Mult, ast.FloorDiv)) \
                and formula(node.left, depth + 1) and formula(node.right, depth + 1)
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)):
            return False
        name, args, keywords = node.func.id, node.args, node.keywords
        if name == "Symbol":  # Symbol('s18', positive=True, integer=True)
            return len(args) == 1 and isinstance(args[0], ast.Constant) and isinstance(args[0].value, str) \
                and _SYMBOL_NAME.fullmatch(args[0].value) is not None \
                and all(k.arg in _SYMBOL_ASSUMPTIONS and isinstance(k.value, ast.Constant)
                        and type(k.value.value) is bool for k in keywords)
        if name == "Integer":  # Integer(4), Integer(-1)
            return len(args) == 1 and not keywords and integer(args[0])
        if name in _SYMPY_OPERATIONS:  # Mul(Integer(2), Symbol(...)), FloorDiv(a, b)
            low, high = _SYMPY_OPERATIONS[name]
            return not keywords and low <= len(args) <= (high or len(args)) \
                and all(formula(a, depth + 1) for a in args)
        return False

    return formula(tree.body)


def _json_nodes(value, where: str = ""):
    """Every dict inside a loaded JSON value, with its location (``a.b[3].c``)."""
    if isinstance(value, dict):
        yield where, value
        for k, v in value.items():
            yield from _json_nodes(v, f"{where}.{k}" if where else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _json_nodes(v, f"{where}[{i}]")


def _check_symbolic_shapes(program: dict, model_file: str, refuse) -> None:
    """Every ``expr_str`` anywhere in the program (tensor sizes, strides and storage offsets,
    sym-int/float/bool values, node arguments) must be a plain shape formula, and every range
    constraint a size symbol with integer bounds: torch.export.load hands the former to
    ``sympy.sympify`` (``eval``) and the bounds to ``sympy.Integer``. Checked on the whole file,
    not on the fields torch reads today, so a field added later cannot carry text past it."""
    for where, node in _json_nodes(program):
        if "expr_str" in node and not _is_shape_formula(node["expr_str"]):
            text = node["expr_str"]
            shown = repr(text if not isinstance(text, str) or len(text) <= 80 else text[:77] + "...")
            refuse(f"{model_file} has a symbolic shape that is not a size formula ({where}.expr_str = {shown}); "
                   "torch.export.load would evaluate it as Python")
    constraints = program.get("range_constraints", {})
    if not isinstance(constraints, dict):
        refuse(f"{model_file}: range_constraints is not a JSON object")
    for name, bounds in constraints.items():
        if _SYMBOL_NAME.fullmatch(name) is None:
            refuse(f"{model_file} has a range constraint on {name[:80]!r}, which is not a size symbol (s<N>)")
        if not isinstance(bounds, dict) or set(bounds) - {"min_val", "max_val"} or not all(
                v is None or type(v) is int for v in bounds.values()):
            refuse(f"{model_file}: range_constraints.{name} must be {{min_val, max_val}} integers or null, "
                   f"got {json.dumps(bounds)[:80]}")


def _check_pt2_student(path: str | os.PathLike) -> None:
    """Refuse (:class:`UnsafeStudentError`, naming the file) a ``.pt2`` program that
    ``torch.export.load`` would open with pickle or code execution: weights or constants flagged
    ``use_pickle`` (read with ``torch.load(weights_only=False)``), torchbind/opaque constants
    (pickle), legacy weight files, sample inputs that only load with ``weights_only=False``
    (torch falls back to it), AOTInductor binaries, guard code (compiled with ``exec`` by
    ``.module()``), custom objects, graph nodes calling anything but ATen operators, and symbolic
    shapes other than plain size formulas (``sympy.sympify``, i.e. ``eval``, of their text).
    Every entry under ``models/`` is read by torch as a program, so every one is checked, and an
    archive naming an entry twice is refused (this check and torch's zip reader could each read
    a different copy)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No student file at {path}.")

    def refuse(why: str) -> NoReturn:
        _refuse(path, why)

    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as err:
        raise UnsafeStudentError(f"{path}: not a torch.export program (.pt2 zip archive): {err}") from None
    with archive:
        names = archive.namelist()
        if len(set(names)) != len(names):
            twice = sorted({n for n in names if names.count(n) > 1})
            refuse(f"the archive names entries more than once ({twice[:3]})")
        prefixes = {n.split("/", 1)[0] for n in names}
        if len(prefixes) != 1:
            refuse(f"unexpected archive layout (top-level folders {sorted(prefixes)})")
        root = prefixes.pop() + "/"
        rel = [n[len(root):] for n in names]
        models = [r for r in rel if r.startswith("models/")]
        if not models:
            refuse("no exported program (models/*.json) inside")
        for r in models:
            if not r.endswith(".json") or r.count("/") != 1:
                refuse(f"unexpected entry {r} (torch.export.load reads every models/ entry as a program)")
        for r in rel:
            if r.startswith(("data/aotinductor/", "data/aoti")):
                refuse(f"it contains AOTInductor files ({r}), which load native code")
        for model_file in models:
            model = model_file[len("models/"):-len(".json")]
            for legacy in (f"data/weights/{model}.pt", f"data/constants/{model}.pt"):
                if legacy in rel:
                    refuse(f"legacy pickled payload {legacy}")
            for kind in ("weights", "constants"):
                cfg_name = f"data/{kind}/{model}_{kind}_config.json"
                if cfg_name not in rel:
                    refuse(f"missing {cfg_name}")
                try:
                    config = json.loads(archive.read(root + cfg_name)).get("config", {})
                except (ValueError, AttributeError):
                    refuse(f"{cfg_name} is not a JSON object")
                for fqn, meta in config.items():
                    if meta.get("use_pickle"):
                        refuse(f"{kind[:-1]} {fqn!r} is stored as a pickle (use_pickle in {cfg_name})")
                    if not str(meta.get("path_name", "")).startswith(_TENSOR_PAYLOADS):
                        refuse(f"{kind[:-1]} {fqn!r} is a {meta.get('path_name')!r} payload (pickled objects)")
            try:
                program = json.loads(archive.read(root + model_file))
            except (ValueError, RecursionError):
                refuse(f"{model_file} is not JSON (or is nested too deeply)")
            if not isinstance(program, dict):
                refuse(f"{model_file} is not a JSON object")
            if program.get("guards_code"):
                refuse(f"{model_file} carries guard code, which torch compiles with exec")
            try:
                for _, node in _json_nodes(program.get("graph_module", {})):
                    if node.get("custom_obj_values"):
                        refuse(f"{model_file} has custom objects")
                    target = node.get("target")
                    if isinstance(target, str) and "inputs" in node and not _SAFE_TARGET.match(target):
                        refuse(f"{model_file} calls {target!r}; a student program calls ATen operators only")
                _check_symbolic_shapes(program, model_file, refuse)
            except RecursionError:
                refuse(f"{model_file} is nested too deeply to check")
            sample = f"data/sample_inputs/{model}.pt"
            if sample in rel:
                try:
                    torch.load(io.BytesIO(archive.read(root + sample)), weights_only=True)
                except Exception:
                    refuse(f"{sample} needs pickle (torch.export.load would retry it with weights_only=False)")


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
        _refuse(path, why)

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
    _check_pt2_student(path)
    try:
        program = torch.export.load(str(path))
    except Exception as err:  # noqa: BLE001 - any failure of a checked file: corrupt
        raise UnsafeStudentError(f"{path}: not a loadable torch.export program ({type(err).__name__}: "
                                 f"{' '.join(str(err).split())[:200]})") from None
    return _AnyBatchShape(program.module())
