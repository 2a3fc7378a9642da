"""Build parameters: what each one accepts, declared once.

Each builder module (core.accel.factory.BUILDERS) declares ``PARAMS``, its
build parameters by name, each a spec below (Number, Whole, Flag, Choice), and
``check_params(**params) -> dict``, which runs them (``checked``): every
parameter checked and normalised (numbers as float or int, flags as bool),
raising ParamError that names the parameter and the range it wants.  ``build``
calls it, and so does ``core.accel.factory.resolve_params``, which the
service runs when a render is requested, so a bad value is a 422 at once,
never a failed build on a worker.  The same specs give the JSON Schema the
service publishes (``json_schema``), so the documented range is the checked one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.errors import ParamError


def number(kind: str, name: str, value, ok, need: str) -> float:
    """``value`` as a finite float with ``ok(value)`` true; else the error
    ``"{kind}: {name}=... is ...; give {need}"``."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ParamError(f"{kind}: {name}={value!r} is not a number; give {need}", param=name)
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParamError(f"{kind}: {name}={value!r} is not a number; give {need}", param=name) from None
    if not math.isfinite(v) or not ok(v):
        raise ParamError(f"{kind}: {name}={value!r} is out of range; give {need}", param=name)
    return v


def whole(kind: str, name: str, value, lo: int, hi: int, need: str) -> int:
    """``value`` as an int in [lo, hi] (a float with no fraction passes)."""
    v = number(kind, name, value, lambda v: lo <= v <= hi and v == int(v), f"{need} ({lo}..{hi})")
    return int(v)


def flag(kind: str, name: str, value) -> bool:
    """``value`` as a bool: True/False (or 1/0); nothing else."""
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, (int, np.integer)) and value in (0, 1)):
        return bool(value)
    raise ParamError(f"{kind}: {name}={value!r} is not true or false; give true or false", param=name)


# -- specs: one per parameter, in each builder's PARAMS ------------------------------

@dataclass(frozen=True)
class Number:
    """A finite number within the bounds given, named as in JSON Schema:
    ``gt`` (exclusive minimum), ``ge`` (minimum), ``lt``, ``le``.
    ``about`` says what it is, ``note`` where it comes from."""

    about: str
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    note: str | None = None

    def need(self, name: str) -> str:
        """What to give, e.g. ``a size bound 0 < m <= 1 (Eq. 2, 3; ...)``."""
        lo = f"{_num(self.gt)} < " if self.gt is not None else f"{_num(self.ge)} <= " if self.ge is not None else ""
        hi = f" < {_num(self.lt)}" if self.lt is not None else f" <= {_num(self.le)}" if self.le is not None else ""
        if lo and not hi:  # "f > 0" reads better than "0 < f"
            lo, hi = "", f" {'>' if self.gt is not None else '>='} {_num(self.gt if self.gt is not None else self.ge)}"
        return f"{self.about} {lo}{name}{hi}" + (f" ({self.note})" if self.note else "")

    def contains(self, v: float) -> bool:
        return ((self.gt is None or v > self.gt) and (self.ge is None or v >= self.ge)
                and (self.lt is None or v < self.lt) and (self.le is None or v <= self.le))

    def check(self, kind: str, name: str, value) -> float:
        return number(kind, name, value, self.contains, self.need(name))

    def json_schema(self, name: str) -> dict:
        bounds = {"exclusiveMinimum": self.gt, "minimum": self.ge, "exclusiveMaximum": self.lt, "maximum": self.le}
        return {"type": "number", **{k: v for k, v in bounds.items() if v is not None},
                "description": self.need(name)}


@dataclass(frozen=True)
class Whole:
    """A whole number ``lo <= n <= hi`` (a float with no fraction passes)."""

    about: str
    lo: int
    hi: int

    def need(self, name: str) -> str:
        return f"{self.about} ({self.lo}..{self.hi})"

    def check(self, kind: str, name: str, value) -> int:
        return whole(kind, name, value, self.lo, self.hi, self.about)

    def json_schema(self, name: str) -> dict:
        return {"type": "integer", "minimum": self.lo, "maximum": self.hi, "description": self.need(name)}


@dataclass(frozen=True)
class Flag:
    """true or false (1 and 0 pass too)."""

    about: str

    def need(self, name: str) -> str:
        return f"{self.about}: true or false"

    def check(self, kind: str, name: str, value) -> bool:
        return flag(kind, name, value)

    def json_schema(self, name: str) -> dict:
        return {"anyOf": [{"type": "boolean"}, {"enum": [0, 1]}], "description": self.need(name)}


@dataclass(frozen=True)
class Choice:
    """One of a few names."""

    about: str
    choices: tuple[str, ...]

    def need(self, name: str) -> str:
        return f"{self.about}: one of {', '.join(self.choices)}"

    def check(self, kind: str, name: str, value) -> str:
        if not isinstance(value, str) or value not in self.choices:
            raise ParamError(f"{kind}: {name}={value!r} is not one of {', '.join(self.choices)}", param=name)
        return value

    def json_schema(self, name: str) -> dict:
        return {"type": "string", "enum": list(self.choices), "description": self.need(name)}


def checked(kind: str, specs: dict, params: dict) -> dict:
    """Every parameter of ``specs`` (a builder's PARAMS), from ``params``,
    checked and normalised by its spec; ``kind`` labels the errors."""
    return {name: spec.check(kind, name, params[name]) for name, spec in specs.items()}


def _num(v) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e16 else f"{v:g}"
