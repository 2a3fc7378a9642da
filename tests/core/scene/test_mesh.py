"""Mesh readers: OBJ (groups, normals, polygons) and PLY/STL/OFF/glTF through
trimesh, the default camera, and errors that name the file."""

from __future__ import annotations

import dataclasses
import io
import warnings

import numpy as np
import pytest
import trimesh

from core.errors import LimitError, SceneError
from core.scene.mesh import default_camera, read_mesh
from core.scene.model import SOURCE_PATCH, SOURCE_POLYGON, SOURCE_TRIANGLE
from core.scene.nff import ReadLimits, read_nff, write_nff

PYRAMID_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1]], float)
PYRAMID_F = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])

OBJ = """# a cube-ish test object
v 0 0 0
v 2 0 0
v 2 2 0
v 1 0.5 0
v 0 2 0
v 0 0 1
vn 0 0 1
vn 0 1 0
o body
g left
f 1 2 3 4 5
f 1 2 6
g right
usemtl red
f 2//1 3//1 6//2
g left
f -6 -2 -1
"""


def same_triangles(tris, ref) -> bool:
    """Equal as sets of triangles, each up to a rotation of its vertices."""
    def canon(t):
        t = np.asarray(t).reshape(-1, 3, 3)
        rots = np.stack([np.roll(t, r, axis=1) for r in range(3)])
        best = []
        for i in range(len(t)):
            best.append(min(tuple(rots[r, i].reshape(-1)) for r in range(3)))
        return sorted(best)
    return canon(tris) == canon(ref)


def test_obj_groups_normals_and_polygons(tmp_path):
    path = tmp_path / "thing.obj"
    path.write_text(OBJ)
    s = read_mesh(path)
    assert s.name == "thing"
    # faces in file order: pentagon (3 triangles), triangle, smooth triangle, triangle
    assert s.source_kind.tolist() == [SOURCE_POLYGON, SOURCE_TRIANGLE, SOURCE_PATCH, SOURCE_TRIANGLE]
    assert s.prim_source.tolist() == [0, 0, 0, 1, 2, 3]
    assert s.node_names == ("body", "left", "right")
    assert [s.node_names[i] for i in s.prim_node] == ["left"] * 4 + ["right", "left"]
    assert s.tri_smooth.tolist() == [False] * 4 + [True, False]
    assert s.tri_normals[4].tolist() == [[0, 0, 1], [0, 0, 1], [0, 1, 0]]
    # negative indices count back from the last vertex
    assert s.tri_vertices[5].tolist() == [[0, 0, 0], [0, 2, 0], [0, 0, 1]]
    # the non-convex pentagon is ear-clipped: area 2.5, where a fan gives 3.5
    pent = s.tri_vertices[:3]
    area = 0.5 * np.linalg.norm(np.cross(pent[:, 1] - pent[:, 0], pent[:, 2] - pent[:, 0]), axis=1).sum()
    assert area == pytest.approx(2.5)
    assert len(s.lights) == 1 and s.camera is not None


def test_obj_without_groups_has_no_nodes():
    s = read_mesh(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", format="obj")
    assert s.node_names == () and s.prim_node is None


@pytest.mark.parametrize("text,line,words", [
    ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", 3, ["refers past the 2 vertices"]),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", 4, ["at least 3 vertices"]),
    ("v 0 0\n", 1, ["missing numbers"]),
    ("v 0 x 0\n", 1, ["must be numbers"]),
    ("v 0 nan 0\n", 1, ["NaN or Inf"]),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 a\n", 4, ["'a' is not a vertex reference"]),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//2\n", 5, ["normal", "past the 1 normals"]),
])
def test_obj_errors_name_file_and_line(tmp_path, text, line, words):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(SceneError) as info:
        read_mesh(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}:{line}: ") and "\n" not in msg
    for w in words:
        assert w in msg


def test_empty_and_degenerate_meshes(tmp_path):
    path = tmp_path / "empty.obj"
    path.write_text("# nothing\nv 0 0 0\n")
    with pytest.raises(SceneError, match=rf"^{path}: .*no faces"):
        read_mesh(path)
    with pytest.warns(UserWarning, match="dropped 1 degenerate"):
        s = read_mesh(b"v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n", format="obj", filename="d.obj")
    assert s.dropped_degenerate == 1 and s.n_triangles == 1 and s.n_source == 1
    with pytest.raises(SceneError, match="no faces of nonzero area"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        read_mesh(b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", format="obj", filename="d.obj")


@pytest.mark.parametrize("fmt", ["ply", "stl", "off", "glb"])
def test_trimesh_formats_keep_the_triangles(tmp_path, fmt):
    mesh = trimesh.Trimesh(PYRAMID_V, PYRAMID_F, process=False)
    path = tmp_path / f"pyramid.{fmt}"
    mesh.export(path)
    s = read_mesh(path)
    assert s.n_triangles == len(PYRAMID_F) and s.n_source == len(PYRAMID_F)
    assert same_triangles(s.tri_vertices, PYRAMID_V[PYRAMID_F])
    assert not s.tri_smooth.any()


@pytest.mark.parametrize("fmt", ["ply", "glb"])
def test_vertex_normals_make_smooth_patches(fmt):
    normals = (PYRAMID_V - 0.5) / np.linalg.norm(PYRAMID_V - 0.5, axis=1, keepdims=True)
    mesh = trimesh.Trimesh(PYRAMID_V, PYRAMID_F, vertex_normals=normals, process=False)
    s = read_mesh(mesh.export(file_type=fmt), format=fmt, filename=f"n.{fmt}")
    assert s.tri_smooth.all() and (s.source_kind == SOURCE_PATCH).all()
    # every vertex carries its own normal (glb stores float32)
    for v, n in zip(s.tri_vertices.reshape(-1, 3), s.tri_normals.reshape(-1, 3)):
        i = int(np.argmin(np.linalg.norm(PYRAMID_V - v, axis=1)))
        assert np.allclose(n, normals[i], atol=1e-6)


def test_gltf_nodes_and_transforms():
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.Trimesh(PYRAMID_V, PYRAMID_F, process=False), node_name="left")
    scene.add_geometry(trimesh.Trimesh(PYRAMID_V, PYRAMID_F, process=False), node_name="right",
                       transform=trimesh.transformations.translation_matrix([5, 0, 0]))
    s = read_mesh(scene.export(file_type="glb"), format="glb", filename="two.glb")
    assert sorted(s.node_names) == ["left", "right"]
    right = s.prim_node == s.node_names.index("right")
    assert right.sum() == 6
    assert same_triangles(s.tri_vertices[right], PYRAMID_V[PYRAMID_F] + [5, 0, 0])
    assert np.allclose(s.bounds(), [0, 0, 0, 6, 1, 1])


@pytest.mark.parametrize("fmt,data", [
    ("ply", b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n"),
    ("ply", b"not a ply at all"),
    ("off", b"OFF\n3 1 0\n0 0\n"),
    ("glb", b"glTF\x02\x00\x00\x00garbage"),
    ("stl", b""),
])
def test_corrupt_files_name_the_file(fmt, data):
    with pytest.raises(SceneError) as info:
        read_mesh(data, format=fmt, filename=f"broken.{fmt}")
    assert str(info.value).startswith(f"broken.{fmt}: ") and "\n" not in str(info.value)


def test_mesh_limits(tmp_path):
    mesh = trimesh.Trimesh(PYRAMID_V, PYRAMID_F, process=False)
    data = mesh.export(file_type="ply")
    with pytest.raises(LimitError, match="max_prims=5"):
        read_mesh(data, format="ply", filename="p.ply", limits=ReadLimits(max_prims=5))
    with pytest.raises(LimitError, match="max_bytes"):
        read_mesh(data, format="ply", filename="p.ply", limits=ReadLimits(max_bytes=10))
    obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f 1 2 3\n" * 10 + b"f 1 2 x\n"
    with pytest.raises(LimitError, match=r"o.obj:9: .*max_prims=5"):
        read_mesh(obj, format="obj", filename="o.obj", limits=ReadLimits(max_prims=5))


def test_default_camera_sees_the_whole_box():
    rng = np.random.default_rng(1)
    for _ in range(5):
        lo = rng.normal(size=3) * 10
        hi = lo + rng.uniform(0.01, 50, size=3)
        cam = default_camera(np.concatenate([lo, hi]))
        eye, at = np.array(cam.eye), np.array(cam.at)
        view = (at - eye) / np.linalg.norm(at - eye)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        d = corners - eye
        angles = np.degrees(np.arccos(d @ view / np.linalg.norm(d, axis=1)))
        assert angles.max() < cam.angle / 2
        assert np.all(d @ view > cam.hither)


def test_mesh_exported_to_nff_reads_back_as_the_same_scene(tmp_path):
    path = tmp_path / "thing.obj"
    path.write_text(OBJ)
    a = read_mesh(path)
    buf = io.StringIO()
    write_nff(a, buf)
    b = read_nff(buf.getvalue())
    # NFF has no groups: the same scene but for the OBJ's modeler hierarchy,
    # which the adaptive build reads, so the hash tells them apart.
    assert a.node_names and b.content_hash() != a.content_hash()
    ungrouped = dataclasses.replace(a, node_names=(), prim_node=None, _cache={})
    assert b.content_hash() == ungrouped.content_hash()
