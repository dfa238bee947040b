"""``torch.compile`` with a fallback to eager, for the fast paths' optional compile switches
(``speed.compile_ppo``, ``speed.compile_bc``, ``train_expert.py --compile-update``)."""
from __future__ import annotations

import warnings
from collections.abc import Callable

import torch


class CompiledOrEager:
    """``fn`` through ``torch.compile`` (``compile=True``, ``compile_kwargs`` passed on) with a
    fallback: if a compiled call raises (e.g. inductor without a C++ compiler) it warns once, naming
    the config ``switch``, and ``fn`` runs eagerly from then on. ``compiled`` says which is in use."""

    def __init__(self, fn: Callable, compile: bool, switch: str, what: str, **compile_kwargs):
        self.fn, self.switch, self.what = fn, switch, what
        self.compiled = bool(compile)
        self._call = torch.compile(fn, **compile_kwargs) if compile else fn

    def __call__(self, *args, **kwargs):
        try:
            return self._call(*args, **kwargs)
        except Exception as err:  # noqa: BLE001 - whatever the compiler raised: run eagerly from now on
            if not self.compiled:
                raise
            warnings.warn(f"{self.switch}: torch.compile of {self.what} failed ({type(err).__name__}: {err}); "
                          f"{self.what} runs eagerly", RuntimeWarning, stacklevel=2)
            self.compiled, self._call = False, self.fn
            return self.fn(*args, **kwargs)
