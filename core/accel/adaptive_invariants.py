"""The invariant checker of adaptive-grid accels (core.accel.adaptive):
``check_accel`` walks a built grid hierarchy and raises InvariantError
at the first invariant of core.accel.layout that exact traversal relies on
and the accel breaks.  Meant for tests and ``ADAGRID_DEBUG=1`` builds
(core.accel.adaptive.build runs it then): plain Python and numpy, O(references).
"""

from __future__ import annotations

import math

import numpy as np

from core.accel._robust import EPS_COORD
from core.accel._order import check_slots
from core.accel.layout import KIND_GRID, STACK, AccelArrays, scene_items


class InvariantError(AssertionError):
    """An adaptive-grid accel breaks an invariant of core.accel.layout (a bug, not a user mistake)."""


def _surface_points(scene, p: int, k: int = 8) -> np.ndarray:
    """float64 (m, 3): a lattice of points on primitive ``p`` (global index):
    barycentric steps of 1/k on a triangle, 4 k^2 points spread over a
    sphere, k + 1 rings of 4 k points along a cone."""
    nt, ns = scene.n_triangles, scene.n_spheres
    if p < nt:
        v = scene.tri_vertices[p]
        ij = np.array([(i, j) for i in range(k + 1) for j in range(k + 1 - i)], np.float64) / k
        return v[0] + ij[:, :1] * (v[1] - v[0]) + ij[:, 1:] * (v[2] - v[0])
    if p >= nt + ns:
        cone = scene.cones[p - nt - ns]
        base, apex = cone[:3], cone[4:7]
        w = apex - base
        w = w / np.linalg.norm(w)
        u = np.cross(w, np.eye(3)[int(np.argmin(np.abs(w)))])
        u /= np.linalg.norm(u)
        v = np.cross(w, u)
        s = np.linspace(0.0, 1.0, k + 1)[:, None, None]
        phi = 2.0 * math.pi * np.arange(4 * k) / (4 * k)
        ring = np.cos(phi)[None, :, None] * u + np.sin(phi)[None, :, None] * v
        r = abs(cone[3]) + s * (abs(cone[7]) - abs(cone[3]))
        return (base + s * (apex - base) + r * ring).reshape(-1, 3)
    c, r = scene.spheres[p - nt, :3], abs(scene.spheres[p - nt, 3])
    m = 4 * k * k
    z = 1.0 - (2.0 * np.arange(m) + 1.0) / m
    phi = np.arange(m) * math.pi * (3.0 - math.sqrt(5.0))
    rho = np.sqrt(1.0 - z * z)
    return c + r * np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def check_accel(accel: AccelArrays, scene, *, max_cells: int | None = None) -> None:
    """Check the grid-hierarchy invariants that exact traversal relies on;
    raise InvariantError naming the first one broken.

    - the slots name the scene's primitives (core.accel._order.check_slots);
    - table shapes, voxels per axis >= 1, grid_cell0 the running sum of the
      voxel counts, cell_start monotone from 0 to len(items), total voxels
      within ``max_cells``;
    - items are primitives of the scene or grids 1..G-1; every grid but the
      root is listed by exactly one parent grid, levels go 0 for local grids
      and parent + 1 for subvoxel grids (each listed in one voxel), no cycles,
      depth within the traversal stack;
    - every child box lies inside its parent (a subvoxel grid inside its voxel);
    - a child grid is listed in every voxel of its parent that its box
      overlaps and in no voxel it misses;
    - every primitive belongs to exactly one local grid, which contains its
      box, and each grid lists it (or a subvoxel grid holding it) in every
      voxel holding one of a lattice of points on its surface (primitives are
      listed by their shape, core.accel._grid_build).

    Meant for tests and ``ADAGRID_DEBUG=1`` builds: Python loops, O(references).
    """
    def fail(msg):
        raise InvariantError(f"adaptive grid accel: {msg}")

    if int(accel.kind[0]) != KIND_GRID:
        fail(f"kind {int(accel.kind[0])} is not KIND_GRID")
    gbox, gres, cell0, level = accel.grid_box, accel.grid_res, accel.grid_cell0, accel.grid_level
    cs = accel.cell_start
    try:
        check_slots(accel, scene)
    except ValueError as err:
        fail(str(err))
    items = scene_items(accel)  # slots as scene indices, for the checks below
    G = len(gbox)
    if G < 1 or gbox.shape != (G, 6) or gres.shape != (G, 3) or cell0.shape != (G,) or level.shape != (G,):
        fail("grid table shapes disagree")
    if (gres < 1).any():
        fail("a grid has an axis with no voxel")
    if not (gbox[:, 3:] >= gbox[:, :3]).all():
        fail("a grid box is inverted")
    ncell = np.prod(gres, axis=1)
    if not np.array_equal(cell0, np.concatenate([[0], np.cumsum(ncell)[:-1]])):
        fail("grid_cell0 is not the running sum of the grids' voxel counts")
    total = int(ncell.sum())
    if max_cells is not None and total > max_cells:
        fail(f"{total} voxels exceed max_cells={max_cells}")
    if len(cs) != total + 1 or cs[0] != 0 or cs[-1] != len(items) or (np.diff(cs) < 0).any():
        fail("cell_start is not a monotone offset table over items")
    n = scene.n_prims
    if len(items) and (items.max() >= n or items.min() < -G):
        fail("an item is neither a primitive nor a grid")
    if (items == -1).any():
        fail("the root grid is listed as a child")

    # Which grid (and voxel) lists each child grid.
    cell_grid = np.repeat(np.arange(G), ncell)
    item_cell = np.repeat(np.arange(total), np.diff(cs))
    refs = items < 0
    child = -(items[refs] + 1)
    ref_cell = item_cell[refs]
    ref_grid = cell_grid[ref_cell]
    parent = np.full(G, -1, np.int64)
    for c, p in zip(child.tolist(), ref_grid.tolist()):
        if parent[c] == -1:
            parent[c] = p
        elif parent[c] != p:
            fail(f"grid {c} is listed by grids {parent[c]} and {p}")
        if c == p:
            fail(f"grid {c} lists itself")
    if G > 1 and (parent[1:] < 0).any():
        fail(f"grid {int(np.flatnonzero(parent[1:] < 0)[0]) + 1} is listed by no grid")
    depth = np.zeros(G, np.int64)
    for g in range(1, G):
        a, d = g, 0
        while a != 0:
            a = parent[a]
            d += 1
            if d > G:
                fail(f"grid {g} is in a cycle of parents")
        depth[g] = d
    if depth.max() + 1 > STACK:
        fail(f"hierarchy depth {int(depth.max()) + 1} exceeds the traversal stack ({STACK})")
    if level[0] != 0:
        fail("the root is not a local grid")
    for g in range(1, G):
        p = parent[g]
        if level[g] == 0 and level[p] != 0:
            fail(f"local grid {g} hangs below subvoxel grid {p}")
        if level[g] > 0:
            if level[g] != level[p] + 1:
                fail(f"subvoxel grid {g} has level {level[g]} below a level-{level[p]} grid")
            if np.count_nonzero(child == g) != 1:
                fail(f"subvoxel grid {g} is listed in more than one voxel")

    scale = max(float(np.max(gbox[0, 3:] - gbox[0, :3])), 1e-300)
    # Boxes may stick out by a few pads of the padding rule (_grid_build): its
    # EPS_COORD term grows with the coordinates, not with the scene's size.
    tol = 1e-6 * scale + 8 * EPS_COORD * float(np.max(np.abs(gbox[0])))
    pbox = scene.prim_bounds()

    def voxel_box(g, c):
        r = gres[g]
        local = c - cell0[g]
        idx = np.array([local % r[0], (local // r[0]) % r[1], local // (r[0] * r[1])])
        w = (gbox[g, 3:] - gbox[g, :3]) / r
        lo = gbox[g, :3] + idx * w
        hi = np.where(idx + 1 < r, gbox[g, :3] + (idx + 1) * w, gbox[g, 3:])
        return np.concatenate([lo, hi])

    def inside(inner, outer):
        return bool((inner[:3] >= outer[:3] - tol).all() and (inner[3:] <= outer[3:] + tol).all())

    def must_cells(g, b, expand):
        # Voxels of g that box b overlaps: with expand, every one it may touch;
        # without, those its interior (b shrunk by tol) certainly reaches.
        r = gres[g]
        lo, hi = gbox[g, :3], gbox[g, 3:]
        e = tol if expand else -tol
        b0 = b[:3] - e
        b1 = b[3:] + e
        mid = 0.5 * (b[:3] + b[3:])
        b0 = np.where(b0 > b1, mid, b0)
        b1 = np.where(b0 > b1, mid, b1)
        i0 = np.clip(np.floor((b0 - lo) / (hi - lo) * r).astype(np.int64), 0, r - 1)
        i1 = np.clip(np.floor((b1 - lo) / (hi - lo) * r).astype(np.int64), 0, r - 1)
        zs, ys, xs = np.meshgrid(np.arange(i0[2], i1[2] + 1), np.arange(i0[1], i1[1] + 1),
                                 np.arange(i0[0], i1[0] + 1), indexing="ij")
        return (cell0[g] + (zs * r[1] + ys) * r[0] + xs).ravel()

    def point_cells(g, pts):
        # The voxel of g holding each point (as must_cells for a point box).
        r = gres[g]
        lo, hi = gbox[g, :3], gbox[g, 3:]
        ext = hi - lo
        u = np.divide(pts - lo, ext, out=np.zeros_like(pts), where=ext > 0)
        i = np.clip(np.floor(u * r), 0, r - 1).astype(np.int64)
        return cell0[g] + (i[:, 2] * r[1] + i[:, 1]) * r[0] + i[:, 0]

    # Child grids: inside the parent, listed exactly where they overlap.
    for g in range(1, G):
        p = parent[g]
        cells = ref_cell[child == g]
        if level[g] > 0:
            if not inside(gbox[g], voxel_box(p, int(cells[0]))):
                fail(f"subvoxel grid {g} pokes out of its voxel in grid {p}")
            continue
        if not inside(gbox[g], gbox[p]):
            fail(f"grid {g} pokes out of its parent {p}")
        need = set(must_cells(p, gbox[g], False).tolist())
        may = set(must_cells(p, gbox[g], True).tolist())
        have = set(cells.tolist())
        if not need <= have:
            fail(f"grid {g} is missing from {len(need - have)} voxels of grid {p} that its box overlaps")
        if not have <= may:
            fail(f"grid {g} is listed in voxels of grid {p} that its box misses")

    # Primitives: R[g] = those g holds, directly or through its subvoxel grids.
    voxel_items = [items[cs[c]:cs[c + 1]] for c in range(total)]
    held = [set() for _ in range(G)]
    for g in range(G - 1, -1, -1):
        s = held[g]
        for c in range(cell0[g], cell0[g] + ncell[g]):
            for it in voxel_items[c].tolist():
                if it >= 0:
                    s.add(it)
                elif level[-(it + 1)] > 0:
                    s |= held[-(it + 1)]
    owner = np.full(n, -1, np.int64)
    for g in np.flatnonzero(level == 0).tolist():
        for p in held[g]:
            if owner[p] >= 0:
                fail(f"primitive {p} belongs to local grids {owner[p]} and {g}")
            owner[p] = g
    if n and (owner < 0).any():
        fail(f"primitive {int(np.flatnonzero(owner < 0)[0])} is in no grid")
    for g in range(G):
        for p in held[g]:
            if level[g] == 0 and not inside(pbox[p], gbox[g]):
                fail(f"primitive {p} pokes out of its local grid {g}")
            pts = _surface_points(scene, p)
            pts = pts[np.all((pts >= gbox[g, :3] + tol) & (pts <= gbox[g, 3:] - tol), axis=1)]
            cells = np.unique(point_cells(g, pts)).tolist()
            for c in cells:
                ok = False
                for it in voxel_items[c].tolist():
                    if it == p or (it < 0 and level[-(it + 1)] > 0 and p in held[-(it + 1)]):
                        ok = True
                        break
                if not ok:
                    fail(f"primitive {p} is missing from voxel {c - cell0[g]} of grid {g}, which its surface reaches")
