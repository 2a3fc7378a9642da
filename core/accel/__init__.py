"""Acceleration structures ("accels"), one module per kind, and the shared traversal kernels."""

from core.accel.factory import BUILDERS, DEFAULT_KIND, Accel, accel_params, build_accel

__all__ = ["BUILDERS", "DEFAULT_KIND", "Accel", "accel_params", "build_accel"]
