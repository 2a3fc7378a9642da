"""adagrid core: scenes, acceleration structures ("accels"), numba traversal
kernels, the Whitted renderer, statistics and benchmarks.  A pure library: it
imports nothing from ``service`` or ``worker``.

Its one face is the names below: everything ``service`` and ``worker`` use
comes from here (tests/service/test_layering.py holds them to it), and so does
the README's API::

    from core import load_scene, build_accel, intersect, render_tile

The benchmarks have their own face, ``core.bench``.
"""

from __future__ import annotations

from core._face import lazy_face

# name -> the module that defines it (core._face: imported on first use).
_EXPORTS = {
    # scenes
    "Scene": "core.scene.model",
    "Camera": "core.scene.model",
    "MAX_COORD": "core.scene.model",
    "load_scene": "core.scene.io",
    "load_scene_bytes": "core.scene.io",
    "ACCEPTED": "core.scene.nff",
    "ReadLimits": "core.scene.nff",
    # accels
    "Accel": "core.accel.factory",
    "BUILDERS": "core.accel.factory",
    "DEFAULT_KIND": "core.accel.factory",
    "build_accel": "core.accel.factory",
    "params_schema": "core.accel.factory",
    "resolve_params": "core.accel.factory",
    "FORMAT_VERSION": "core.accel.layout",
    "CorruptAccel": "core.accel.serialize",
    "accel_from_bytes": "core.accel.serialize",
    "accel_to_bytes": "core.accel.serialize",
    "BVH_DEPTH": "core.accel.boxes",
    "MAX_BOXES": "core.accel.boxes",
    "MAX_BVH_DEPTH": "core.accel.boxes",
    "accel_boxes": "core.accel.boxes",
    "intersect": "core.accel.query",
    "occluded": "core.accel.query",
    # rendering
    "RenderOptions": "core.render.options",
    "MAX_DEPTH_LIMIT": "core.render.options",
    "MAX_SAMPLES": "core.render.options",
    "MAX_SPACING": "core.render.options",
    "camera_frame": "core.render.camera",
    "orbit_cameras": "core.render.camera",
    "render_tile": "core.render.tiles",
    "render_image": "core.render.tiles",
    "scene_camera": "core.render.tiles",
    "stitch_tiles": "core.render.tiles",
    "tile_rects": "core.render.tiles",
    "num_threads": "core.render.tiles",
    "warm_up": "core.render.tiles",
    "merge_stats": "core.render.stats",
    "empty_stats": "core.render.stats",
    "png_bytes": "core.render.image",
    "PngWriter": "core.render.image",
    "to_8bit": "core.render.image",
    "animation_bytes": "core.render.image",
    # errors
    "AdagridError": "core.errors",
    "SceneError": "core.errors",
    "ParamError": "core.errors",
    "LimitError": "core.errors",
    "Cancelled": "core.errors",
    "stop_if": "core.errors",
}

__all__, __getattr__ = lazy_face(__name__, _EXPORTS)
