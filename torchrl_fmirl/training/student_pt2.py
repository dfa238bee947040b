"""The check of a ``student.pt2`` file before ``torch.export.load`` opens it.

``torch.export.load`` can unpickle (weights, constants, sample inputs) and evaluate text (every
symbolic shape is a string handed to ``sympy.sympify``, which runs ``eval``), so
:func:`check_pt2_student` reads the archive with ``zipfile`` and refuses anything but raw tensors,
ATen calls and plain shape formulas (:mod:`~torchrl_fmirl.training.export` writes and loads the
students; its ``check_student_file`` dispatches here).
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


class UnsafeStudentError(ValueError):
    """A student file that would unpickle or execute code when opened (or is not a student)."""


def refuse_student_file(path, why: str) -> NoReturn:
    raise UnsafeStudentError(f"{path}: refused, {why}; the student was not loaded and nothing in it ran")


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


def check_pt2_student(path: str | os.PathLike) -> None:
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
        refuse_student_file(path, why)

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
