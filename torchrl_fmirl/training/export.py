"""The deployable student: one ``torch.export`` program, loadable with plain torch."""
from __future__ import annotations

import io
import json
import os
import re
import zipfile
from pathlib import Path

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


def export_student(policy: DeployedPolicy, path: str | os.PathLike) -> Path:
    """Export ``policy`` with ``torch.export`` (dynamic batch size) and save it atomically.

    Load it back without this package: ``torch.export.load(path).module()(observation)``
    for observations of shape ``(batch, ds)``; see :func:`load_student`.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    example = torch.zeros(2, policy.obs_loc.shape[-1])
    batch = torch.export.Dim("batch", min=1)
    with torch.no_grad():
        program = torch.export.export(policy.eval(), (example,), dynamic_shapes={"observation": {0: batch}})
    with open(tmp, "wb") as f:
        torch.export.save(program, f)
    try:
        check_student_file(tmp)  # never write a student that load_student would refuse
    except UnsafeStudentError:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    return path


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


def _walk(value):
    if isinstance(value, dict):
        yield value
        for v in value.values():
            yield from _walk(v)
    elif isinstance(value, list):
        for v in value:
            yield from _walk(v)


def check_student_file(path: str | os.PathLike) -> None:
    """Refuse (:class:`UnsafeStudentError`, naming the file) a ``.pt2`` program that
    ``torch.export.load`` would open with pickle or code execution: weights or constants flagged
    ``use_pickle`` (read with ``torch.load(weights_only=False)``), torchbind/opaque constants
    (pickle), legacy weight files, sample inputs that only load with ``weights_only=False``
    (torch falls back to it), AOTInductor binaries, guard code (compiled with ``exec`` by
    ``.module()``), custom objects, and graph nodes calling anything but ATen operators."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No student file at {path}.")

    def refuse(why: str):
        raise UnsafeStudentError(f"{path}: refused, {why}; the student was not loaded and nothing in it ran")

    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as err:
        raise UnsafeStudentError(f"{path}: not a torch.export program (.pt2 zip archive): {err}") from None
    with archive:
        names = archive.namelist()
        prefixes = {n.split("/", 1)[0] for n in names}
        if len(prefixes) != 1:
            refuse(f"unexpected archive layout (top-level folders {sorted(prefixes)})")
        root = prefixes.pop() + "/"
        rel = [n[len(root):] for n in names]
        models = [r for r in rel if r.startswith("models/") and r.endswith(".json")]
        if not models:
            refuse("no exported program (models/*.json) inside")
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
                except ValueError:
                    refuse(f"{cfg_name} is not JSON")
                for fqn, meta in config.items():
                    if meta.get("use_pickle"):
                        refuse(f"{kind[:-1]} {fqn!r} is stored as a pickle (use_pickle in {cfg_name})")
                    if not str(meta.get("path_name", "")).startswith(_TENSOR_PAYLOADS):
                        refuse(f"{kind[:-1]} {fqn!r} is a {meta.get('path_name')!r} payload (pickled objects)")
            try:
                program = json.loads(archive.read(root + model_file))
            except ValueError:
                refuse(f"{model_file} is not JSON")
            if program.get("guards_code"):
                refuse(f"{model_file} carries guard code, which torch compiles with exec")
            for node in _walk(program.get("graph_module", {})):
                if node.get("custom_obj_values"):
                    refuse(f"{model_file} has custom objects")
                target = node.get("target")
                if isinstance(target, str) and "inputs" in node and not _SAFE_TARGET.match(target):
                    refuse(f"{model_file} calls {target!r}; a student program calls ATen operators only")
            sample = f"data/sample_inputs/{model}.pt"
            if sample in rel:
                try:
                    torch.load(io.BytesIO(archive.read(root + sample)), weights_only=True)
                except Exception:
                    refuse(f"{sample} needs pickle (torch.export.load would retry it with weights_only=False)")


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
    execute code on opening is refused with an :class:`UnsafeStudentError` naming it."""
    check_student_file(path)
    try:
        program = torch.export.load(str(path))
    except Exception as err:  # noqa: BLE001 - any failure of a checked file: corrupt
        raise UnsafeStudentError(f"{path}: not a loadable torch.export program ({type(err).__name__}: "
                                 f"{' '.join(str(err).split())[:200]})") from None
    return _AnyBatchShape(program.module())
