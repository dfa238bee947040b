"""Why ``torch.load(weights_only=True)`` refused a checkpoint, worded by what the file holds: the
globals its pickle would import are read with :mod:`pickletools` (nothing is executed) and set
against the ones weights-only loading accepts, so a file holding pickled code is told apart from a
corrupt one whatever torch's own message says (:func:`refusal_of_load_error`, used by
:func:`~torchrl_fmirl.training.checkpoint.load_checkpoint`)."""
from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path
from typing import Any, cast

import torch

__all__ = ["refusal_of_load_error", "pickle_globals"]


def _allowed_globals() -> tuple[set[str], bool]:
    """The ``module.name`` globals ``torch.load(weights_only=True)`` accepts, and whether that set
    is torch's own (a private API; otherwise a conservative approximation)."""
    names: set[str] = set()
    exact = False
    try:
        from torch import _weights_only_unpickler as wou

        names |= set(wou._get_allowed_globals())
        exact = True
    except Exception:  # noqa: BLE001 - moved or renamed in another torch version
        pass
    try:
        for entry in torch.serialization.get_safe_globals():
            obj, name = entry if isinstance(entry, tuple) else (entry, None)
            names.add(name or f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', '')}")
    except Exception:  # noqa: BLE001
        pass
    return names, exact


_STRING_OPS = {"SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "UNICODE", "SHORT_BINSTRING", "BINSTRING", "STRING"}
_NO_PUSH_OPS = {"PROTO", "FRAME", "MEMOIZE", "PUT", "BINPUT", "LONG_BINPUT", "STOP"}


def pickle_globals(blob: bytes) -> list[str] | None:
    """The ``module.name`` of each global the pickle stream(s) in ``blob`` would import, read with
    :mod:`pickletools` (nothing is executed); ``None`` if ``blob`` does not start with a readable
    pickle. Several pickles one after the other (torch's legacy format) are all read."""
    import pickletools

    found: list[str] = []
    pos, streams = 0, 0
    while pos < len(blob) and streams < 8:
        stack: list[Any] = []  # the strings on the stack (None: anything else), enough for STACK_GLOBAL
        memo: dict[int, Any] = {}
        try:
            for op, arg_, at_ in pickletools.genops(io.BytesIO(blob[pos:])):
                name, arg, at = op.name, cast(Any, arg_), cast(int, at_)
                if name in ("GLOBAL", "INST"):
                    found.append(str(arg).replace(" ", "."))
                    stack.append(None)
                elif name == "STACK_GLOBAL":
                    mod, attr = (stack[-2], stack[-1]) if len(stack) >= 2 else (None, None)
                    del stack[-2:]
                    found.append(f"{mod}.{attr}" if isinstance(mod, str) and isinstance(attr, str) else "<global>")
                    stack.append(None)
                elif name in _STRING_OPS:
                    stack.append(arg if isinstance(arg, str) else arg.decode("latin-1"))
                elif name in ("PUT", "BINPUT", "LONG_BINPUT"):
                    memo[arg] = stack[-1] if stack else None
                elif name == "MEMOIZE":
                    memo[len(memo)] = stack[-1] if stack else None
                elif name in ("GET", "BINGET", "LONG_BINGET"):
                    stack.append(memo.get(arg))
                elif name not in _NO_PUSH_OPS:
                    stack.append(None)
                if name == "STOP":
                    pos += at + 1
                    break
            else:
                break
        except Exception:  # noqa: BLE001 - not (or no longer) a pickle stream
            if streams == 0:
                return None
            break
        streams += 1
    return found if streams else None


def refusal_of_load_error(path: Path, data: bytes, err: BaseException) -> str:
    """Why ``torch.load(weights_only=True)`` failed, worded by what the file holds (its pickle is
    read with :mod:`pickletools`), not by torch's message."""
    blob = data
    if data[:4] == b"PK\x03\x04":
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as archive:
                name = next((n for n in archive.namelist() if n.endswith("data.pkl")), None)
                blob = archive.read(name) if name is not None else b""
        except Exception:  # noqa: BLE001 - a damaged archive: classified as corrupt below
            blob = b""
    names = pickle_globals(blob) if blob else None
    if names is not None:
        allowed, exact = _allowed_globals()
        foreign = sorted({n for n in names if n not in allowed
                          and (exact or not (n.startswith("torch.") or n == "collections.OrderedDict"))})
        if foreign or isinstance(err, pickle.UnpicklingError):
            what = f" ({', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''})" if foreign else ""
            return (f"{path}: refused, it holds pickled objects other than tensors{what}: pickled code or objects, "
                    "which weights_only loading refuses; checkpoints are read with torch.load(weights_only=True) and "
                    "nothing from this one was run")
    if isinstance(err, pickle.UnpicklingError):
        return (f"{path}: corrupt or not a torch checkpoint (neither a torch zip archive nor a readable stream of "
                "tensors).")
    msg = " ".join(str(err).split())[:200]
    return f"{path}: corrupt or not a torch checkpoint ({type(err).__name__}: {msg})."
