"""The one factory for acceleration structures, and what it returns."""

from __future__ import annotations

import importlib
import inspect
import time
from dataclasses import dataclass, field

from core.accel.layout import AccelArrays
from core.errors import ParamError, stop_if

#: name -> "module:function".  A builder takes (scene, *, params...) with the
#: paper's defaults as keyword defaults, and the hooks below, and returns
#: (AccelArrays, build_stats dict).
BUILDERS = {
    "brute": "core.accel.brute:build",
    "regular": "core.accel.regular:build",
    "adaptive": "core.accel.adaptive:build",
    "bvh": "core.accel.bvh:build",
}
DEFAULT_KIND = "adaptive"
#: Keywords every builder takes that are not build parameters: they change how
#: a build runs, never what it builds, so they are left out of ``accel_params``
#: (and so of the cache key).  ``cancelled``: a callable taking nothing, or
#: None; the builder calls ``core.errors.stop_if(cancelled, phase)`` between
#: its phases (and per merge pass, per local grid), so a build stops with
#: Cancelled within one phase of its caller's cancel.
BUILD_HOOKS = ("cancelled",)


@dataclass(frozen=True, eq=False)
class Accel:
    """A built acceleration structure: its arrays and how it was made."""

    kind: str
    params: dict
    arrays: AccelArrays
    scene_hash: str
    n_prims: int
    stats: dict = field(default_factory=dict)

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self.arrays))


def _module(kind: str):
    try:
        target = BUILDERS[kind]
    except (KeyError, TypeError):
        raise ParamError(
            f"unknown accel kind {kind!r}: choose one of {', '.join(sorted(BUILDERS))}", param=None
        ) from None
    module, func = target.split(":")
    return importlib.import_module(module), func


def builder(kind: str):
    """The build function registered for ``kind``; ParamError naming the choices."""
    module, func = _module(kind)
    return getattr(module, func)


def accel_params(kind: str) -> dict:
    """The parameters ``kind`` accepts, with their defaults."""
    sig = inspect.signature(builder(kind))
    return {
        name: p.default
        for name, p in sig.parameters.items()
        if p.kind is inspect.Parameter.KEYWORD_ONLY and name not in BUILD_HOOKS
    }


def param_specs(kind: str) -> dict:
    """What each build parameter of ``kind`` accepts: its builder module's
    ``PARAMS`` (core.accel.params specs), in accel_params' order."""
    specs = getattr(_module(kind)[0], "PARAMS", {})
    return {name: specs[name] for name in accel_params(kind)}


def params_schema(kind: str) -> dict:
    """JSON Schema of the build parameters of ``kind``: each one's accepted
    values (param_specs) and default (accel_params), and no others.  What the
    service publishes, so the documented ranges are the checked ones."""
    defaults = accel_params(kind)
    return {"type": "object", "additionalProperties": False, "properties": {
        name: {**spec.json_schema(name), "default": defaults[name]} for name, spec in param_specs(kind).items()}}


def resolve_params(kind: str, params: dict | None = None) -> dict:
    """Every build parameter of ``kind``: ``params`` checked and normalised,
    defaults filled in.  The one place build parameters are validated: an
    unknown kind, a parameter the kind does not take, or a value out of range
    raises ParamError naming it and what is accepted (each builder module's
    ``check_params`` over its PARAMS, core.accel.params).  ``build_accel``
    runs it, and so does the service when a render is requested."""
    allowed = accel_params(kind)
    params = dict(params or {})
    unknown = sorted(set(params) - set(allowed), key=str)
    if unknown:
        accepted = ", ".join(f"{k}={v!r}" for k, v in allowed.items()) or "none"
        raise ParamError(f"accel {kind!r} takes no parameter {', '.join(map(str, unknown))}; it accepts: {accepted}",
                         param=str(unknown[0]))
    full = {**allowed, **params}
    check = getattr(_module(kind)[0], "check_params", None)
    return check(**full) if check is not None else full


def build_accel(scene, kind: str = DEFAULT_KIND, *, cancelled=None, **params) -> Accel:
    """Build the accel ``kind`` over ``scene``.

    Unknown kinds, parameters the kind does not take and values out of range
    are rejected (``resolve_params``) with a message that says what is accepted.
    ``cancelled`` (BUILD_HOOKS; not a build parameter): a callable taking
    nothing, asked before, between the builder's phases and after, that stops
    the build with core.errors.Cancelled once it returns true.
    """
    full = resolve_params(kind, params)
    t0 = time.perf_counter()
    stop_if(cancelled, f"the {kind} build")
    arrays, stats = builder(kind)(scene, cancelled=cancelled, **full)
    stop_if(cancelled, f"the {kind} build")  # built, but nobody wants it now
    stats = dict(stats)
    stats.setdefault("build_s", time.perf_counter() - t0)
    return Accel(kind, full, arrays, scene.content_hash(), scene.n_prims, stats)
