"""A package's public face, loaded lazily: each public name maps to the
module that defines it, imported on first use, so importing the package
stays cheap (``from core import AdagridError`` loads no numpy or numba)."""

from __future__ import annotations

import importlib
import sys


def lazy_face(package: str, exports: dict[str, str]):
    """``(__all__, __getattr__)`` for ``package`` (its ``__name__``) whose
    public names are the keys of ``exports`` (name -> defining module)."""

    def __getattr__(name: str):
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)
        return value

    return sorted(exports), __getattr__
