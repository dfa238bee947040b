"""Value types of the recipes' config schema: each checks one value and describes itself in
the error (``config: <key> must be <description>, got <value>``)."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, NoReturn

__all__ = ["Spec", "Int", "Float", "Bool", "Str", "Label", "Choice", "Nullable", "OneOf", "List", "Device",
           "POS_INT", "NONNEG_INT", "POS", "NONNEG", "UNIT", "SIZES", "ANY_NUMBER", "fail"]


class Spec:
    def check(self, key: str, value: Any) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover - interface
        raise NotImplementedError


def fail(key: str, what: str, value: Any) -> NoReturn:
    raise ValueError(f"config: {key} must be {what}, got {value!r}")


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
            return f"an integer in [{self.lo}, {self.hi}]"
        if self.lo is not None:
            return f"an integer >= {self.lo}"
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
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        if self.lo is not None and self.hi is None:
            return f"a finite number {'>' if self.lo_open else '>='} {lo}"
        if self.lo is None and self.hi is None:
            return "a finite number"
        return f"a number in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"

    def check(self, key, value):
        if not _is_number(value) or not math.isfinite(value):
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

    def describe(self):
        n = f"{self.length} " if self.length is not None else ("a non-empty list of " if self.min_len else "a list of ")
        return (f"a list of {n}" if self.length is not None else n) + f"values each {self.item.describe()}"

    def check(self, key, value):
        if not isinstance(value, (list, tuple)) or len(value) < self.min_len or (
                self.length is not None and len(value) != self.length):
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
SIZES = List(POS_INT)
ANY_NUMBER = Float()
