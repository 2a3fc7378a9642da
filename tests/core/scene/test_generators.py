"""Procedural scenes: counts per size, determinism, geometry against slow
obvious constructions and against the SPD files, NFF round trips."""

from __future__ import annotations

import io
import math
import warnings

import numpy as np
import pytest

from core.errors import AdagridError
from core.scene import generators as gen
from core.scene.generators import GENERATORS, generate
from core.scene.generators._gears import _gear_outline
from core.scene.generators._sphereflake import _flake_directions
from core.scene.model import SOURCE_CONE, SOURCE_PATCH, SOURCE_POLYGON, SOURCE_SPHERE, SOURCE_TRIANGLE
from core.scene.teapot_data import TEAPOT_PATCHES, TEAPOT_VERTICES
from tests.conftest import spd_path

#: A small size of every generator, cheap enough to run everything on.
SMALL = {"sphereflake": 2, "teapot": 3, "tetra": 3, "stadium": 2, "space": 7, "patch": 5, "gears": 2,
         "mount": 2, "tree": 3, "rings": 2}


def _scene_arrays(scene):
    return {
        name: getattr(scene, name)
        for name in (
            "tri_vertices", "tri_normals", "tri_smooth", "spheres", "prim_material",
            "prim_source", "source_kind", "materials", "lights", "background",
        )
    }


# -- slow obvious oracles -----------------------------------------------------------


def _de_casteljau(ctrl, u, v):
    """Point of a bicubic patch ctrl (4, 4, 3) (rows v, columns u) by repeated lerps."""

    def curve(p, t):
        p = [np.asarray(q, dtype=float) for q in p]
        while len(p) > 1:
            p = [(1 - t) * a + t * b for a, b in zip(p[:-1], p[1:])]
        return p[0]

    return curve([curve(row, u) for row in ctrl], v)


def _rotation_taking_z_to(d):
    """Rotation matrix turning +z onto unit d about z x d (Rodrigues, one vector at a time)."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3) if d[2] > 0 else np.diag([-1.0, 1.0, -1.0])
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    c = float(np.dot(z, d))
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def _naive_flake(level):
    """The sphereflake by plain recursion, depth first: list of (x, y, z, r)."""
    out = []

    def rec(centre, direction, radius, depth):
        out.append((*centre, radius))
        if depth == 0:
            return
        rot = _rotation_taking_z_to(direction)
        for d in _flake_directions():
            child_dir = rot @ d
            rec(centre + radius * (4.0 / 3.0) * child_dir, child_dir, radius / 3.0, depth - 1)

    rec(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.5, level)
    return np.array(out)


def _naive_sierpinski(level):
    """Faces of the Sierpinski tetrahedron by recursion, as vertex sets."""
    corners = np.array([[-1, -1, 1], [-1, 1, -1], [1, -1, -1], [1, 1, 1]], dtype=float)
    faces = []

    def rec(verts, depth):
        if depth == 1:
            for a, b, c in ((0, 1, 2), (3, 2, 1), (2, 3, 0), (1, 0, 3)):
                faces.append((verts[a], verts[b], verts[c]))
            return
        for i in range(4):
            rec([(verts[i] + verts[j]) / 2 for j in range(4)], depth - 1)

    rec(list(corners), level)
    return np.array(faces)


def _triangle_set(tris, digits=9):
    """Triangles (n, 3, 3) as a sorted list of sorted corner tuples, for
    comparing triangle sets regardless of corner and triangle order."""
    t = np.round(np.asarray(tris, dtype=float), digits) + 0.0
    return sorted(tuple(sorted(map(tuple, tri.tolist()))) for tri in t)


# -- the registry and sizes ----------------------------------------------------------------


def test_registry_names():
    assert set(GENERATORS) == {"sphereflake", "teapot", "tetra", "stadium", "space", "patch", "gears",
                               "mount", "tree", "rings"}


def test_unknown_name_lists_the_choices():
    with pytest.raises(AdagridError) as err:
        generate("sphereflak", 2)
    for name in GENERATORS:
        assert name in str(err.value)


@pytest.mark.parametrize("name", sorted(GENERATORS))
@pytest.mark.parametrize("bad", [-1, 10**6, 2.5, "3", True])
def test_invalid_size_is_a_clear_error(name, bad):
    with pytest.raises(AdagridError, match=rf"{name}: size .*\[\d+, \d+\]"):
        generate(name, bad)


def test_default_sizes_are_the_spd_ones():
    assert generate("sphereflake").n_spheres == 7381
    assert generate("tetra").n_triangles == 4096
    assert generate("teapot").source_counts()["patch"] == 9120


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_deterministic_and_valid(name):
    a, b = generate(name, SMALL[name]), generate(name, SMALL[name])
    assert a.content_hash() == b.content_hash()
    assert a.n_prims > 0 and len(a.lights) > 0 and a.camera is not None
    a.validate()
    # every source has at least one primitive
    assert np.array_equal(np.unique(a.prim_source), np.arange(a.n_source))
    # sources are numbered in global primitive order
    assert np.all(np.diff(a.prim_source) >= 0)


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_different_size_different_scene(name):
    lo = SMALL[name]
    assert generate(name, lo).content_hash() != generate(name, lo + 1).content_hash()


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_smooth_normals_finite_and_unit(name):
    s = generate(name, SMALL[name])
    n = s.tri_normals[s.tri_smooth]
    assert np.all(np.isfinite(n))
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
    assert not np.any(s.tri_normals[~s.tri_smooth])


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_camera_sees_the_scene(name):
    """The view direction points into the scene's box and the box centre of the
    scene's content is inside the field of view (not behind the camera)."""
    s = generate(name, SMALL[name])
    cam = s.camera
    eye, at = np.array(cam.eye), np.array(cam.at)
    b = s.bounds()
    view = (at - eye) / np.linalg.norm(at - eye)
    assert np.all(at >= b[:3] - 1e-9) and np.all(at <= b[3:] + 1e-9)
    # 'at' is in the scene; at least one primitive centre lies in the view cone
    centres = 0.5 * (s.prim_bounds()[:, :3] + s.prim_bounds()[:, 3:])
    to = centres - eye
    cosang = (to @ view) / np.linalg.norm(to, axis=1)
    assert np.any(cosang > math.cos(math.radians(cam.angle / 2)))


# -- sphereflake -----------------------------------------------------------------------------


@pytest.mark.parametrize("level", [0, 1, 2, 3])
def test_sphereflake_counts(level):
    s = generate("sphereflake", level)
    spheres = sum(9**i for i in range(level + 1))
    assert s.n_spheres == spheres
    assert s.source_counts() == {"triangle": 0, "polygon": 1, "patch": 0, "sphere": spheres, "cone": 0}
    assert s.n_triangles == 2  # the ground square


def test_sphereflake_matches_naive_recursion():
    np.testing.assert_allclose(generate("sphereflake", 3).spheres, _naive_flake(3), rtol=0, atol=1e-13)


def test_sphereflake_children_touch_their_parents():
    s = generate("sphereflake", 2).spheres
    # depth-first order at level 2: root, then 9 blocks of (child, 9 grandchildren)
    root = s[0]
    for b in range(9):
        child = s[1 + 10 * b]
        assert math.isclose(np.linalg.norm(child[:3] - root[:3]), root[3] + child[3], rel_tol=1e-12)
        assert math.isclose(child[3], root[3] / 3, rel_tol=1e-12)
        for g in s[2 + 10 * b: 11 + 10 * b]:
            assert math.isclose(np.linalg.norm(g[:3] - child[:3]), child[3] + g[3], rel_tol=1e-12)
    dirs = s[1:91:10, :3] / np.linalg.norm(s[1:91:10, :3], axis=1, keepdims=True)
    assert np.sum(dirs[:, 2] > 0.5) == 3  # 3 children above, 6 around the equator


def test_sphereflake_level6_is_the_million_primitive_size():
    assert generate("sphereflake", 6).n_spheres == 597_871


def test_sphereflake_against_spd_balls():
    ref = _parse_nff_geometry(spd_path("balls.nff"))
    s = generate("sphereflake", 4)
    assert ref["s"].shape == s.spheres.shape
    np.testing.assert_allclose(s.spheres, ref["s"], rtol=0, atol=1e-5)
    assert len(ref["p"]) == 1
    _assert_same_quads(ref["p"], s.tri_vertices)


# -- teapot ---------------------------------------------------------------------------------


def test_teapot_data_sanity():
    assert TEAPOT_VERTICES.shape == (306, 3)
    assert TEAPOT_PATCHES.shape == (32, 4, 4)
    assert TEAPOT_PATCHES.min() >= 0 and TEAPOT_PATCHES.max() < 306
    pts = TEAPOT_VERTICES[TEAPOT_PATCHES].reshape(-1, 3)
    np.testing.assert_allclose(pts.min(0), [-3.0, -2.0, 0.0])
    np.testing.assert_allclose(pts.max(0), [3.525, 2.0, 3.15])
    # the data is symmetric under y -> -y (a typo breaks that)
    mirrored = TEAPOT_VERTICES * [1, -1, 1]
    d = np.linalg.norm(mirrored[:, None] - TEAPOT_VERTICES[None], axis=2).min(axis=1)
    assert d.max() < 1e-12


def test_teapot_surfaces_of_revolution_have_fourfold_symmetry():
    """Rim, body, lid and bottom come in groups of 4 patches, each the previous
    one turned by 90 degrees about z: clockwise seen from above, except the
    downward-facing bottom, which runs the other way."""
    cw = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # (x, y) -> (y, -x)
    ctrl = TEAPOT_VERTICES[TEAPOT_PATCHES]
    for first, turn in ((0, cw), (4, cw), (8, cw), (20, cw), (24, cw), (28, cw.T)):
        for k in range(3):
            np.testing.assert_allclose(ctrl[first + k] @ turn.T, ctrl[first + k + 1], atol=1e-12)


def test_teapot_patches_meet_along_shared_edges():
    """Each of rim, body, lid and bottom rings is closed: the last column of a
    patch is the first column of the next one in its ring."""
    p = TEAPOT_PATCHES
    for first in (0, 4, 8, 20, 24, 28):
        for k in range(4):
            a, b = p[first + k], p[first + (k + 1) % 4]
            assert np.array_equal(a[:, 3], b[:, 0])
    # rows: rim bottom edge = upper body top edge, and so on down to the bottom
    for upper, lower in ((0, 4), (4, 8)):
        for k in range(4):
            assert np.array_equal(p[upper + k][3], p[lower + k][0])


def test_bezier_grid_matches_de_casteljau_and_finite_differences():
    ctrl = TEAPOT_VERTICES[TEAPOT_PATCHES]
    pts, nrm = gen.bezier_grid(ctrl, 4)
    t = np.linspace(0, 1, 5)
    h = 1e-6
    for p in (0, 5, 13, 17, 22, 30):
        for iv in range(5):
            for iu in range(5):
                u, v = t[iu], t[iv]
                np.testing.assert_allclose(pts[p, iv, iu], _de_casteljau(ctrl[p], u, v), atol=1e-12)
                # normal from central differences, one-sided at the borders;
                # at collapsed edges step a little inside, where it is defined
                uu = min(max(u, 1e-3), 1 - 1e-3)
                vv = min(max(v, 1e-3), 1 - 1e-3)
                du = _de_casteljau(ctrl[p], uu + h, vv) - _de_casteljau(ctrl[p], uu - h, vv)
                dv = _de_casteljau(ctrl[p], uu, vv + h) - _de_casteljau(ctrl[p], uu, vv - h)
                n = np.cross(du, dv)
                n /= np.linalg.norm(n)
                assert np.dot(n, nrm[p, iv, iu]) > 0.999, (p, iv, iu)


def test_teapot_pole_normals_point_along_the_axis():
    pts, nrm = gen.bezier_grid(TEAPOT_VERTICES[TEAPOT_PATCHES], 6)
    lid, bottom = nrm[20:24, 0], nrm[28:32, 0]  # row v = 0 is the pole
    np.testing.assert_allclose(pts[20:24, 0], np.broadcast_to([0, 0, 3.15], (4, 7, 3)), atol=1e-12)
    np.testing.assert_allclose(lid, np.broadcast_to([0, 0, 1.0], lid.shape), atol=1e-9)
    np.testing.assert_allclose(bottom, np.broadcast_to([0, 0, -1.0], bottom.shape), atol=1e-9)


@pytest.mark.parametrize("k", [2, 3, 5])
def test_teapot_counts(k):
    s = generate("teapot", k)
    assert s.source_counts() == {"triangle": 0, "polygon": 144, "patch": 64 * k * k - 8 * k, "sphere": 0, "cone": 0}
    assert s.n_triangles == 288 + 64 * k * k - 8 * k
    assert np.all(s.tri_smooth[288:]) and not np.any(s.tri_smooth[:288])


def test_teapot_size_1_loses_the_flat_spout_tip():
    # at one quad per patch the spout tip's four corners are collinear
    _, _, patch = gen.teapot_mesh(1)
    counts = np.bincount(patch, minlength=32)
    assert counts[18] == counts[19] == 0
    assert np.all(counts[20:24] == 1) and np.all(counts[28:32] == 1)


def test_teapot_bounds_and_outward_normals():
    s = generate("teapot", 6)
    v = s.tri_vertices[288:].reshape(-1, 3)
    np.testing.assert_allclose(v.min(0), [-3.0, -2.0, 0.0], atol=1e-9)
    assert 3.4 < v[:, 0].max() < 3.525 and v[:, 2].max() == pytest.approx(3.15)
    # on the body (patches 4-11) normals point away from the z axis
    tri, nrm, patch = gen.teapot_mesh(6)
    body = (patch >= 4) & (patch < 12)
    radial = tri[body].copy()
    radial[..., 2] = 0
    assert np.all(np.einsum("ijk,ijk->ij", radial, nrm[body]) > 0)


def test_teapot_against_spd_teapot():
    ref = _parse_nff_geometry(spd_path("teapot.nff"))
    s = generate("teapot", 12)
    pp = ref["pp"]
    assert pp.shape == (9120, 3, 6) and len(ref["p"]) == 144
    # the file's triangles in the file's order, vertices and normals; ours may
    # start at another corner (the reader's canonical rotation)
    ours = np.concatenate([s.tri_vertices[288:], s.tri_normals[288:]], axis=2)
    err = np.min([np.abs(np.roll(pp, -i, axis=1) - ours).max(axis=(1, 2)) for i in range(3)], axis=0)
    assert err.max() < 1e-5
    _assert_same_quads(ref["p"], s.tri_vertices[:288])


def _assert_same_quads(quads, tris):
    """Each file quad (m, 4, 3) is covered by the matching pair of our triangles
    (2m, 3, 3): same four corners, same area."""
    pairs = tris.reshape(-1, 2, 3, 3)
    assert len(pairs) == len(quads)
    for q, pair in zip(quads, pairs):
        corners = np.unique(np.round(pair.reshape(-1, 3), 4) + 0.0, axis=0)
        np.testing.assert_allclose(corners, np.unique(np.round(q, 4) + 0.0, axis=0), atol=1e-4)
        area = 0.5 * np.linalg.norm(np.cross(pair[:, 1] - pair[:, 0], pair[:, 2] - pair[:, 0]), axis=1).sum()
        qa = 0.5 * np.linalg.norm(np.cross(q[2] - q[0], q[3] - q[1]))
        assert area == pytest.approx(qa, rel=1e-4)


# -- tetra ----------------------------------------------------------------------------------


@pytest.mark.parametrize("level", [1, 2, 3, 4])
def test_tetra_counts_and_naive(level):
    s = generate("tetra", level)
    assert s.n_triangles == 4**level
    assert s.source_counts()["triangle"] == 4**level
    assert _triangle_set(s.tri_vertices) == _triangle_set(_naive_sierpinski(level))


def test_tetra_faces_point_out_of_their_tetrahedron():
    s = generate("tetra", 3)
    tris = s.tri_vertices.reshape(-1, 4, 3, 3)  # 4 faces per leaf tetrahedron
    centre = tris.reshape(-1, 12, 3).mean(axis=1)
    n = np.cross(tris[..., 1, :] - tris[..., 0, :], tris[..., 2, :] - tris[..., 0, :])
    assert np.all(np.einsum("tfk,tfk->tf", n, tris[..., 0, :] - centre[:, None]) > 0)


def test_tetra_against_spd_tetra():
    ref = _parse_nff_geometry(spd_path("tetra.nff"))
    s = generate("tetra", 6)
    assert _triangle_set(s.tri_vertices, 6) == _triangle_set(ref["p"], 6)


# -- stress scenes --------------------------------------------------------------------------


def test_stadium_teapot_is_tiny_and_framed():
    s = generate("stadium", 4)
    smooth = s.tri_vertices[s.tri_smooth].reshape(-1, 3)
    pot = np.ptp(smooth, axis=0).max()
    scene = np.ptp(s.bounds().reshape(2, 3), axis=0).max()
    assert 5e-4 < pot / scene < 2e-3
    eye, at = np.array(s.camera.eye), np.array(s.camera.at)
    centre = 0.5 * (smooth.min(0) + smooth.max(0))
    view = (at - eye) / np.linalg.norm(at - eye)
    to = (centre - eye) / np.linalg.norm(centre - eye)
    assert np.dot(view, to) > math.cos(math.radians(5))
    assert s.source_counts()["patch"] == 64 * 16 - 32 and s.n_spheres == 12


def test_space_counts_spread_and_seed():
    for n in (1, 2, 9):
        s = generate("space", n)
        assert s.n_spheres == gen.SPACE_FLAKE_SPHERES * ((n + 1) // 2)
        assert s.n_triangles == gen.SPACE_TETRA_TRIANGLES * (n // 2)
    s = generate("space", 100)
    b = s.bounds()
    assert np.all(b[:3] >= -gen.SPACE_EXTENT) and np.all(b[3:] <= gen.SPACE_EXTENT)
    assert np.ptp(b.reshape(2, 3), axis=0).min() > 0.8 * gen.SPACE_EXTENT
    # clusters are small and far apart: cluster boxes do not overlap
    prim = s.prim_bounds()
    group = np.concatenate([np.arange(s.n_triangles) // gen.SPACE_TETRA_TRIANGLES,
                            10**6 + np.arange(s.n_spheres) // gen.SPACE_FLAKE_SPHERES])
    _, inv = np.unique(group, return_inverse=True)
    lo = np.full((inv.max() + 1, 3), np.inf)
    hi = np.full((inv.max() + 1, 3), -np.inf)
    np.minimum.at(lo, inv, prim[:, :3])
    np.maximum.at(hi, inv, prim[:, 3:])
    assert len(lo) == 100
    assert (hi - lo).max() < 0.02 * gen.SPACE_EXTENT
    overlap = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
    assert overlap.sum() == len(lo)  # only each cluster with itself


@pytest.mark.parametrize("k", [1, 3, 8])
def test_flat_patch_lies_in_the_image_plane(k):
    s = generate("patch", k)
    assert s.n_triangles == 2 * k * k
    assert np.all(s.source_kind == SOURCE_PATCH)
    assert np.all(s.tri_vertices[..., 2] == 0.0)
    assert np.all(s.tri_normals == np.array([0.0, 0.0, 1.0]))
    eye, at = np.array(s.camera.eye), np.array(s.camera.at)
    assert eye[0] == at[0] and eye[1] == at[1] and eye[2] > 0  # looking straight down -z
    # no sliver collapsed to nothing: every triangle keeps some area
    area = 0.5 * np.linalg.norm(np.cross(s.tri_vertices[:, 1] - s.tri_vertices[:, 0],
                                         s.tri_vertices[:, 2] - s.tri_vertices[:, 0]), axis=1)
    assert np.all(area > 0)


def test_flat_patch_area_converges():
    def area(k):
        t = generate("patch", k).tri_vertices
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()

    a16, a32, a64 = area(16), area(32), area(64)
    assert abs(a64 - a32) < 0.3 * abs(a32 - a16) + 1e-12  # second-order convergence


@pytest.mark.parametrize("n", [1, 2, 3])
def test_gears_counts(n):
    s = generate("gears", n)
    k = 4 * gen.GEAR_TEETH
    assert k == 144
    assert s.source_counts()["polygon"] == 1 + n * n * (2 + k)
    assert s.n_triangles == 2 + n * n * (2 * (k - 2) + 2 * k)


def test_gear_caps_are_triangulated_correctly():
    """A top cap is a non-convex 144-gon: its triangles all face +z, do not
    overlap (their areas add up to the shoelace area) and use only outline corners."""
    s = generate("gears", 1)
    caps = s.prim_source[: s.n_triangles]
    top = s.tri_vertices[caps == 1]  # source 0 is the floor, 1 the first top cap
    assert len(top) == 142
    outline = _gear_outline(gen.GEAR_TEETH, 0.85, 1.0, 0.0)
    # non-convex: some corner turns clockwise
    e = np.roll(outline, -1, axis=0) - outline
    turns = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    assert turns.min() < 0 < turns.max()
    n = np.cross(top[:, 1] - top[:, 0], top[:, 2] - top[:, 0])
    assert np.all(n[:, 2] > 0)
    x, y = outline[:, 0], outline[:, 1]
    shoelace = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert 0.5 * n[:, 2].sum() == pytest.approx(shoelace, rel=1e-12)
    corners = {tuple(np.round(c, 12)) for c in top[..., :2].reshape(-1, 2)}
    assert corners <= {tuple(np.round(c, 12)) for c in outline}


def test_source_kinds():
    assert set(generate("sphereflake", 1).source_kind.tolist()) == {SOURCE_POLYGON, SOURCE_SPHERE}
    assert set(generate("tetra", 2).source_kind.tolist()) == {SOURCE_TRIANGLE}
    assert set(generate("space", 4).source_kind.tolist()) == {SOURCE_TRIANGLE, SOURCE_SPHERE}
    assert set(generate("stadium", 1).source_kind.tolist()) == {SOURCE_POLYGON, SOURCE_PATCH, SOURCE_SPHERE}
    assert set(generate("mount", 1).source_kind.tolist()) == {SOURCE_TRIANGLE, SOURCE_SPHERE}
    assert set(generate("tree", 2).source_kind.tolist()) == {SOURCE_POLYGON, SOURCE_SPHERE, SOURCE_CONE}
    assert set(generate("rings", 1).source_kind.tolist()) == {SOURCE_POLYGON, SOURCE_SPHERE, SOURCE_CONE}


# -- NFF round trip ------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_nff_round_trip_keeps_the_hash(name):
    nff = pytest.importorskip("core.scene.nff")
    s = generate(name, SMALL[name])
    buf = io.StringIO()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a source written triangle by triangle would change the scene
        nff.write_nff(s, buf)
    back = nff.read_nff(buf.getvalue())
    assert back.content_hash() == s.content_hash()
    assert back.source_counts() == s.source_counts()
    assert back.camera == s.camera


@pytest.mark.parametrize("name,size", [("sphereflake", 4), ("tetra", 6)])
def test_spd_file_read_by_the_reader_matches(name, size):
    nff = pytest.importorskip("core.scene.nff")
    ref = nff.read_nff(spd_path({"sphereflake": "balls.nff", "tetra": "tetra.nff"}[name]))
    s = generate(name, size)
    assert ref.source_counts() == s.source_counts()
    for key, a in _scene_arrays(s).items():
        b = getattr(ref, key)
        assert a.shape == b.shape, key
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5, err_msg=key)
    for field in ("eye", "at", "up"):
        np.testing.assert_allclose(getattr(s.camera, field), getattr(ref.camera, field), atol=1e-6)
    assert (s.camera.angle, s.camera.hither) == (ref.camera.angle, ref.camera.hither)


# -- a tiny NFF geometry parser for the SPD files (independent of core.scene.nff) -----------


def _parse_nff_geometry(path):
    """{'s': (n, 4), 'p': (m, k, 3) of the k-gons, 'pp': (q, k, 6)} from an NFF file."""
    lines = path.read_text().split("\n")
    out = {"s": [], "p": [], "pp": []}
    i = 0
    while i < len(lines):
        w = lines[i].split()
        if w and w[0] == "s":
            out["s"].append([float(x) for x in w[1:5]])
        elif w and w[0] in ("p", "pp"):
            k = int(w[1])
            out[w[0]].append([[float(x) for x in lines[i + j].split()] for j in range(1, k + 1)])
            i += k
        i += 1
    return {key: np.array(v) for key, v in out.items()}


# -- mount, tree, rings ----------------------------------------------------------------------


@pytest.mark.parametrize("level", [1, 3, 6])
def test_mount_counts_and_crack_free_upward_surface(level):
    s = generate("mount", level)
    assert s.n_triangles == 2 * 4**level and s.n_spheres == 4 and s.n_cones == 0
    tri = s.tri_vertices
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(normal[:, 2] > 0)  # a height field seen from above
    # crack free: every edge is shared by two triangles, or lies on the border
    _, vid = np.unique(tri.reshape(-1, 3), axis=0, return_inverse=True)
    vid = vid.reshape(-1, 3)
    edges = np.sort(np.concatenate([vid[:, [0, 1]], vid[:, [1, 2]], vid[:, [2, 0]]]), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    border = 4 * 2**level
    assert np.sum(count == 1) == border and np.all(count <= 2)
    # the glass spheres float above the whole mountain
    sph = s.spheres
    assert np.all(sph[:, 2] - sph[:, 3] > tri[:, :, 2].max())
    assert np.all(s.materials[s.prim_material[s.n_triangles:], 6] > 0)  # transmissive


@pytest.mark.parametrize("levels", [1, 4, 12])
def test_tree_branches_join_their_parents(levels):
    s = generate("tree", levels)
    n = 2**levels - 1
    assert s.n_cones == n and s.n_spheres == n and s.n_triangles == 2
    cones = s.cones
    assert np.all(cones[:, 3] > cones[:, 7])  # every branch narrows upwards
    # level by level: branch k's children are 2k+1 and 2k+2, each starting at its top with its radius
    parent = (np.arange(1, n) - 1) // 2
    np.testing.assert_allclose(cones[1:, :3], cones[parent, 4:7], atol=1e-12)
    np.testing.assert_allclose(cones[1:, 3], cones[parent, 7], rtol=1e-12)
    # a joint sphere at every branch's top (the last level's are the leaves, larger)
    rows = lambda a: a[np.lexsort(a.T[::-1])]  # noqa: E731
    np.testing.assert_allclose(rows(s.spheres[:, :3]), rows(cones[:, 4:7]), atol=1e-12)
    assert np.all(cones[:, 6] > 0)  # above the ground


@pytest.mark.parametrize("layers", [1, 3, 11])
def test_rings_are_closed_chains_of_cylinders(layers):
    s = generate("rings", layers)
    count = 1 + 5 * layers * (layers + 1) // 2
    seg = 12
    assert s.n_cones == s.n_spheres == count * seg and s.n_triangles == 2
    cones = s.cones
    np.testing.assert_array_equal(cones[:, 3], cones[:, 7])  # cylinders
    # every cylinder joins two sphere centres, and the spheres of one ring form a closed chain
    ends = np.concatenate([cones[:, :3], cones[:, 4:7]])
    centres = {tuple(c) for c in s.spheres[:, :3].tolist()}
    assert all(tuple(e) in centres for e in ends.tolist())
    assert np.all(cones[:, 2] - cones[:, 3] > 0) and np.all(cones[:, 6] - cones[:, 7] > 0)  # above the floor
