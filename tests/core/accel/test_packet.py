"""Packet traversal (core.accel._packet) against brute force: every lane's
nearest hit and occlusion bit for bit, on coherent rays in tile order and on
rays that are not coherent at all."""

from __future__ import annotations

import numpy as np
import pytest

from core.accel import build_accel
from core.accel.layout import LANES, NSTATS, STAT_PACKET_STEPS, STAT_PACKETS, STAT_QUERIES, STAT_TESTS_TRI
from core.accel.query import intersect_prims, occluded
from core.render.tiles import num_threads
from tests.core.shared import block_rays, random_rays, random_scene

ACCELS = (
    ("regular", {}),
    ("adaptive", {}),
    ("adaptive", {"max_levels": 3, "max_objects": 4}),
    ("bvh", {}),
)


def scenes():
    rng = np.random.default_rng(7)
    yield "uniform", random_scene(rng, 600, 60, 30)
    yield "clustered", random_scene(rng, 900, 40, 20, clusters=3)
    yield "triangles", random_scene(np.random.default_rng(8), 1500, clusters=2, size=0.2)


SCENES = dict(scenes())
BRUTE = {name: build_accel(scene, "brute") for name, scene in SCENES.items()}


def views(scene):
    b = scene.bounds()
    lo, hi = b[:3], b[3:]
    c = (lo + hi) / 2
    ext = float(np.max(hi - lo))
    yield c + np.array([1.3, -1.1, 0.7]) * ext, c  # outside, looking in
    yield c + np.array([-0.2, 0.1, 0.05]) * ext, c + np.array([0.3, 0.2, -0.1]) * ext  # inside the scene
    yield c + np.array([0.0, 0.0, 1.5]) * ext, c  # straight down: x and y of d cross zero


@pytest.mark.parametrize("name", SCENES)
@pytest.mark.parametrize("kind,params", ACCELS)
def test_packets_nearest_and_shadow_hits_equal_brute_force(name, kind, params):
    scene = SCENES[name]
    accel = build_accel(scene, kind, **params)
    packet_steps = 0
    blocked, shadow_rays = 0, 0
    # A wide view (packets wider than many voxels: grids walked lane by lane,
    # _packet._too_fine) and a narrow one (grids walked as packets).
    for eye, at, fov in ((eye, at, fov) for fov in (0.9, 0.9 / 8) for eye, at in views(scene)):
        o, d = block_rays(eye, at, fov=fov)
        tb, pb = intersect_prims(scene, BRUTE[name], o, d)
        c = np.zeros(NSTATS, np.int64)
        t, p = intersect_prims(scene, accel, o, d, counters=c, packets=True)
        assert np.array_equal(p, pb) and np.array_equal(t, tb), f"{np.sum((p != pb) | (t != tb))} rays differ"
        assert c[STAT_QUERIES] == len(o)
        if kind != "bvh":
            assert c[STAT_PACKETS] > 0
        packet_steps += c[STAT_PACKET_STEPS]
        # Shadow rays from the hits (moved off along the ray) to a light
        # inside the scene's box, and the same rays reversed.
        hit = pb >= 0
        pts = o[hit] + (tb[hit] * (1 - 1e-7))[:, None] * d[hit]
        light = at + np.array([0.1, 0.2, 0.3])
        sd = light - pts
        for so, sdir in ((pts, sd), (light + 0.0 * pts, -sd)):
            want = occluded(scene, BRUTE[name], so, sdir, 1e-6, 1.0 - 1e-6)
            got = occluded(scene, accel, so, sdir, 1e-6, 1.0 - 1e-6, packets=True)
            assert np.array_equal(got, want)
            blocked, shadow_rays = blocked + want.sum(), shadow_rays + len(want)
    assert 0 < blocked < shadow_rays  # the test has both kinds of answer
    assert (packet_steps > 0) == (kind != "bvh")  # the grids' packets walked voxels themselves


@pytest.mark.parametrize("kind,params", ACCELS[:3])
def test_axis_parallel_packets(kind, params):
    """Parallel rays along -z (x, y components exactly 0.0 and -0.0), a
    lattice of origins above the scene: every lane's slope is 0."""
    scene = SCENES["clustered"]
    b = scene.bounds()
    lo, hi = b[:3], b[3:]
    xs = np.linspace(lo[0], hi[0], 40)
    ys = np.linspace(lo[1], hi[1], 40)
    o = np.array([(x, y, hi[2] + 1.0) for y in ys for x in xs])
    d = np.tile([0.0, -0.0, -1.0], (len(o), 1))
    accel = build_accel(scene, kind, **params)
    tb, pb = intersect_prims(scene, BRUTE["clustered"], o, d)
    t, p = intersect_prims(scene, accel, o, d, packets=True)
    assert np.array_equal(p, pb) and np.array_equal(t, tb)
    assert (pb >= 0).any()


def test_incoherent_rays_with_packets_equal_brute_force():
    """Random rays (axis-parallel ones among them) asked for as packets: each
    run of LANES rays that is not coherent goes ray by ray, and the answers
    are brute force's."""
    scene = SCENES["uniform"]
    rng = np.random.default_rng(3)
    b = scene.bounds()
    lo, hi = b[:3], b[3:]
    o, d = random_rays(rng, np.r_[lo, hi], 40 * LANES)
    accel = build_accel(scene, "adaptive")
    tb, pb = intersect_prims(scene, BRUTE["uniform"], o, d)
    t, p = intersect_prims(scene, accel, o, d, packets=True)
    assert np.array_equal(p, pb) and np.array_equal(t, tb)
    tmax = np.where(np.isfinite(tb), tb * 0.5 + 1.0, 1e3)
    assert np.array_equal(occluded(scene, accel, o, d, 0.0, tmax, packets=True),
                          occluded(scene, BRUTE["uniform"], o, d, 0.0, tmax))


def test_packet_counters_do_not_depend_on_threads():
    """Packets are runs of LANES consecutive rays wherever the schedule cuts
    the batch, so their counts are the same on 1 and 2 threads; the lanes'
    tests add up to at least one per hit."""
    scene = SCENES["clustered"]
    accel = build_accel(scene, "adaptive")
    o, d = block_rays(*next(views(scene)), n=64)
    got = []
    for threads in (1, 2):
        c = np.zeros(NSTATS, np.int64)
        with num_threads(min(threads, __import__("numba").config.NUMBA_NUM_THREADS)):
            t, p = intersect_prims(scene, accel, o, d, counters=c, packets=True)
        got.append(c)
    assert np.array_equal(got[0], got[1])
    assert got[0][STAT_PACKETS] == len(o) // LANES
    assert got[0][STAT_TESTS_TRI] >= int(np.sum(p >= 0))


def test_a_grid_is_too_fine_for_a_packet_where_its_voxels_hold_few_lanes():
    """``_too_fine``: the lanes' entry (or exit) points span the grid's
    voxels on the packet's two cross axes; fewer than MIN_LANES_PER_VOXEL
    lanes a voxel on average and the grid is walked lane by lane."""
    from core.accel._packet import MIN_LANES_PER_VOXEL, _too_fine, new_packet

    accel = build_accel(SCENES["uniform"], "regular").arrays
    cs = accel.grid_cell[0, :3]
    pk = new_packet(0, 0)
    side = 8
    full = (1 << LANES) - 1 if LANES < 64 else -1
    for spread, lanes_per_voxel in ((0.0, LANES), (1.0, LANES / 4), (3.0, LANES / 16), (7.0, LANES / 64)):
        # An 8 x 8 square of points across `spread` voxels on x and y, rays along +z.
        g = np.linspace(0.0, spread, side)
        pk.o[0, :] = np.repeat(g, side) * cs[0]
        pk.o[1, :] = np.tile(g, side) * cs[1]
        pk.o[2, :] = 0.0
        pk.d[:, :] = np.array([[0.0], [0.0], [1.0]])
        pk.lane[1, 0, :] = 0.0
        pk.lane[1, 1, :] = 5.0
        assert _too_fine(accel, pk, 1, 0, 0, 1, full) == (lanes_per_voxel < MIN_LANES_PER_VOXEL), spread
        # One lane alone is never spread over voxels, but is fewer than the minimum.
        assert _too_fine(accel, pk, 1, 0, 0, 1, 1) == (1 < MIN_LANES_PER_VOXEL)
        # The same square where the rays leave, from one point where they enter.
        pk.d[0, :], pk.d[1, :] = pk.o[0, :] / 5.0, pk.o[1, :] / 5.0
        pk.o[:2, :] = 0.0
        assert _too_fine(accel, pk, 1, 0, 0, 1, full) == (lanes_per_voxel < MIN_LANES_PER_VOXEL), spread
