"""Statistics of a built grid hierarchy (regular grid or adaptive grids), the
columns of Klimaszewski & Sederberg's Tables 1-3: grids per kind and level,
depth, voxels, references, occupancy moments and nonuniformity, memory.

Occupancy is counted over the leaf level of the accel: the primitives a
voxel lists directly (a voxel that handed its primitives to a subvoxel grid
counts only those left in it; child-grid entries are not primitives).  Its
distribution is taken over the voxels listing at least one primitive.
"""

from __future__ import annotations

import numpy as np

from core.accel.layout import KIND_BRUTE, KIND_BVH, KIND_GRID, AccelArrays


def occupancy_moments(counts) -> dict:
    """Moments of a sample of voxel occupancies (int, any shape).

    Returns mean, variance (population), skewness (third standardized moment),
    kurtosis (fourth standardized moment minus 3, so a normal sample gives 0)
    and nonuniformity = standard deviation / mean; zeros for an empty sample
    and 0 skewness / kurtosis where the variance is 0.
    """
    x = np.asarray(counts, dtype=np.float64).ravel()
    if x.size == 0:
        return dict(mean=0.0, variance=0.0, skewness=0.0, kurtosis=0.0, nonuniformity=0.0)
    mean = float(x.mean())
    dev = x - mean
    var = float(np.mean(dev * dev))
    if var > 0.0:
        sd = var ** 0.5
        skew = float(np.mean(dev**3)) / sd**3
        kurt = float(np.mean(dev**4)) / var**2 - 3.0
    else:
        sd = skew = kurt = 0.0
    return dict(mean=mean, variance=var, skewness=skew, kurtosis=kurt,
                nonuniformity=sd / mean if mean > 0 else 0.0)


def grid_parents(accel: AccelArrays) -> np.ndarray:
    """int64 (G,): the grid listing each grid (-1 for the root and unlisted grids)."""
    G = len(accel.grid_box)
    ncell = np.prod(accel.grid_res, axis=1)
    cell_grid = np.repeat(np.arange(G), ncell)
    counts = np.diff(accel.cell_start)
    item_grid = np.repeat(cell_grid, counts)
    refs = accel.items < 0
    parent = np.full(G, -1, np.int64)
    parent[-(accel.items[refs] + 1)] = item_grid[refs]
    return parent


def accel_stats(accel: AccelArrays, n_prims: int | None = None) -> dict:
    """Statistics (JSON-ready dict) of any AccelArrays; the grid columns for KIND_GRID.

    Keys for grids: ``grids``, ``local_grids`` (level-0 grids below the
    root), ``subvoxel_grids`` {level: count}, ``depth`` (grids on the longest
    root-to-leaf chain), ``voxels``, ``nonempty_voxels``, ``nonempty_pct``,
    ``references`` (item list length), ``prim_references``, ``grid_references``,
    ``occupancy`` (occupancy_moments of the non-empty leaf voxels, plus
    ``max``), ``kept_bytes`` (sum of the arrays' nbytes),
    ``refs_per_prim`` when n_prims is given.
    """
    kind = int(accel.kind[0])
    out: dict = {
        "kind": {KIND_BRUTE: "brute", KIND_GRID: "grid", KIND_BVH: "bvh"}.get(kind, str(kind)),
        "kept_bytes": int(sum(a.nbytes for a in accel)),
    }
    if kind != KIND_GRID:
        if kind == KIND_BVH:
            out.update(nodes=int(len(accel.node_box)), references=int(len(accel.node_prims)))
        return out
    G = len(accel.grid_box)
    level = accel.grid_level
    parent = grid_parents(accel)
    depth = np.ones(G, np.int64)
    # Parents precede children in every builder's numbering but do not rely on it.
    for g in range(G):
        d, a = 1, g
        while parent[a] >= 0 and d <= G:
            a = parent[a]
            d += 1
        depth[g] = d
    counts = np.diff(accel.cell_start)
    ncell = int(len(counts))
    prim_item = (accel.items >= 0).astype(np.int64)
    csum = np.concatenate([[0], np.cumsum(prim_item)])
    prim_counts = csum[accel.cell_start[1:]] - csum[accel.cell_start[:-1]]
    occ = prim_counts[prim_counts > 0]
    sub_levels = {int(k): int(v) for k, v in zip(*np.unique(level[level > 0], return_counts=True))}
    nonempty = int(np.count_nonzero(counts))
    out.update(
        grids=G,
        local_grids=int(np.count_nonzero(level == 0)) - 1,
        subvoxel_grids=sub_levels,
        depth=int(depth.max()),
        voxels=ncell,
        nonempty_voxels=nonempty,
        nonempty_pct=100.0 * nonempty / ncell if ncell else 0.0,
        references=int(len(accel.items)),
        prim_references=int(prim_item.sum()),
        grid_references=int(len(accel.items) - prim_item.sum()),
        occupancy=dict(occupancy_moments(occ), max=int(occ.max()) if occ.size else 0),
    )
    if n_prims:
        out["refs_per_prim"] = out["prim_references"] / n_prims
    return out


def build_report(accel) -> dict:
    """Everything known about a built core.accel.factory.Accel: its kind,
    parameters, the builder's own stats (stage times, orphans, peak bytes) and
    accel_stats, as one JSON-ready dict."""
    stats = accel_stats(accel.arrays, accel.n_prims)
    build = {k: _jsonable(v) for k, v in accel.stats.items()}
    stage = {k[len("time_"):-2]: v for k, v in build.items() if k.startswith("time_") and k.endswith("_s")}
    return {
        "kind": accel.kind,
        "params": {k: _jsonable(v) for k, v in accel.params.items()},
        "n_prims": accel.n_prims,
        "scene_hash": accel.scene_hash,
        "build_s": build.get("build_s"),
        "stage_s": stage,
        "orphans": build.get("orphans", 0),
        "peak_build_bytes": build.get("peak_build_bytes", stats["kept_bytes"]),
        "builder": build,
        "accel": stats,
    }


def _jsonable(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v
