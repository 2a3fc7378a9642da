"""Each generator's size argument: its range, default and meaning, checked in
one place.
"""

from __future__ import annotations

import numpy as np

from core.errors import AdagridError


#: Each generator's size argument: (lowest, highest, default, meaning).
SIZES = {
    "sphereflake": (0, 7, 4, "(recursion level)"),
    "teapot": (1, 512, 12, "(quads per patch edge)"),
    "tetra": (1, 10, 6, "(recursion level)"),
    "stadium": (1, 512, 12, "(teapot quads per patch edge)"),
    "space": (1, 20000, 100, "(number of clusters)"),
    "patch": (1, 1024, 32, "(quads per patch edge)"),
    "gears": (1, 64, 4, "(gears per side)"),
    "mount": (1, 10, 6, "(subdivision level)"),
    "tree": (1, 18, 12, "(branch levels)"),
    "rings": (1, 100, 11, "(pentagonal layers)"),
}


def check_size(name: str, size) -> int:
    """The size generator ``name`` runs at (``size``, or its default for
    None); AdagridError naming the valid range otherwise."""
    lo, hi, default, meaning = SIZES[name]
    if size is None:
        return default
    if isinstance(size, (bool, np.bool_)) or not isinstance(size, (int, np.integer)):
        raise AdagridError(
            f"{name}: size must be an integer {meaning} in [{lo}, {hi}] (default {default}), got {size!r}"
        )
    if not lo <= int(size) <= hi:
        raise AdagridError(
            f"{name}: size {int(size)} is out of range; use an integer {meaning} in [{lo}, {hi}] (default {default})"
        )
    return int(size)
