"""Checks of build parameters, shared by every structure's ``check_params``.

Each builder module (core.accel.structure.BUILDERS) defines
``check_params(**params) -> dict``: every parameter it takes, checked and
normalised (numbers as float or int, flags as bool), raising AdagridError that
names the parameter and the range it wants.  ``build`` calls it, and so does
``core.accel.structure.resolve_params``, which the service runs when a render
is requested, so a bad value is a 422 at once, never a failed build on a
worker.
"""

from __future__ import annotations

import math

import numpy as np

from core.errors import AdagridError


def number(kind: str, name: str, value, ok, need: str) -> float:
    """``value`` as a finite float with ``ok(value)`` true; else the error
    ``"{kind}: {name}=... is ...; give {need}"``."""
    if isinstance(value, (bool, np.bool_)):
        raise AdagridError(f"{kind}: {name}={value!r} is not a number; give {need}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise AdagridError(f"{kind}: {name}={value!r} is not a number; give {need}") from None
    if not math.isfinite(v) or not ok(v):
        raise AdagridError(f"{kind}: {name}={value!r} is out of range; give {need}")
    return v


def whole(kind: str, name: str, value, lo: int, hi: int, need: str) -> int:
    """``value`` as an int in [lo, hi] (a float with no fraction passes)."""
    v = number(kind, name, value, lambda v: lo <= v <= hi and v == int(v), f"{need} ({lo}..{hi})")
    return int(v)


def flag(kind: str, name: str, value) -> bool:
    """``value`` as a bool: True/False (or 1/0); nothing else."""
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, (int, np.integer)) and value in (0, 1)):
        return bool(value)
    raise AdagridError(f"{kind}: {name}={value!r} is not true or false; give true or false")
