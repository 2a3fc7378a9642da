"""NFF reader and writer: every entity, every error (file, line, entity, what,
on one line), limits, round trips and the SPD reference scenes."""

from __future__ import annotations

import io
import warnings

import numpy as np
import pytest

from core.errors import LimitError, SceneError
from core.scene.model import (
    MAT_IOR, MAT_KD, SOURCE_CONE, SOURCE_PATCH, SOURCE_POLYGON, SOURCE_SPHERE, SOURCE_TRIANGLE, Scene,
)
from core.scene.nff import DEFAULT_MATERIAL, ReadLimits, read_nff, write_nff
from tests.conftest import spd_path

VIEW = """v
from 1 2 3
at 0 0 0
up 0 0 1
angle 40
hither 0.5
resolution 320 200
"""


def nff_file(tmp_path, text: str, name: str = "scene.nff"):
    path = tmp_path / name
    path.write_text(text)
    return path


def read_error(tmp_path, text: str) -> SceneError:
    path = nff_file(tmp_path, text)
    with pytest.raises(SceneError) as info:
        read_nff(path)
    err = info.value
    assert "\n" not in str(err)
    assert str(err).startswith(f"{path}:{err.line}: ")
    return err


def roundtrip(scene: Scene) -> Scene:
    buf = io.StringIO()
    write_nff(scene, buf)
    return read_nff(buf.getvalue(), name=scene.name)


# -- entities ---------------------------------------------------------------------------


def test_viewpoint_background_lights():
    s = read_nff(VIEW + "b 0.1 0.2 0.3\nl 1 2 3\nl 4 5 6 0.5 0.25 1\ns 0 0 0 1\n")
    cam = s.camera
    assert (cam.eye, cam.at, cam.up) == ((1, 2, 3), (0, 0, 0), (0, 0, 1))
    assert (cam.angle, cam.hither, cam.width, cam.height) == (40, 0.5, 320, 200)
    assert s.background.tolist() == [0.1, 0.2, 0.3]
    assert s.lights.tolist() == [[1, 2, 3, 1, 1, 1], [4, 5, 6, 0.5, 0.25, 1]]


def test_viewpoint_lines_in_any_order_hither_optional():
    s = read_nff("v\nresolution 4 2\nangle 30\nup 0 1 0\nat 0 0 -1\nfrom 0 0 5\ns 0 0 0 1\n")
    assert s.camera.eye == (0, 0, 5) and s.camera.width == 4 and s.camera.hither > 0


def test_spheres_materials_and_inside_flag():
    text = "f 1 0 0 0.7 0.3 10 0 1\ns 0 0 0 2\nf 0 1 0 0.5 0.5 5 0.9 1.5\ns 1 2 3 -0.5\nf 1 0 0 0.7 0.3 10 0 1\ns 5 5 5 1\n"
    s = read_nff(text)
    assert s.spheres.tolist() == [[0, 0, 0, 2], [1, 2, 3, 0.5], [5, 5, 5, 1]]
    assert s.sphere_inside.tolist() == [False, True, False]
    # equal materials share a row; rows in order of first use
    assert s.prim_material.tolist() == [0, 1, 0]
    assert s.materials.tolist() == [[1, 0, 0, 0.7, 0.3, 10, 0, 1], [0, 1, 0, 0.5, 0.5, 5, 0.9, 1.5]]
    assert s.source_kind.tolist() == [SOURCE_SPHERE] * 3


def test_primitives_before_any_material_get_the_default():
    s = read_nff("s 0 0 0 1\n")
    assert s.materials.tolist() == [list(DEFAULT_MATERIAL)]


def test_cones_and_cylinders():
    s = read_nff("c\n0 0 0 1\n0 0 2 0.5\nc\n1 1 1 -1\n1 1 3 -1\nc\n0 0 0 0\n1 0 0 2\n")
    assert s.cones.tolist() == [[0, 0, 0, 1, 0, 0, 2, 0.5], [1, 1, 1, 1, 1, 1, 3, 1], [0, 0, 0, 0, 1, 0, 0, 2]]
    assert s.cone_inside.tolist() == [False, True, False]
    assert s.source_kind.tolist() == [SOURCE_CONE] * 3


def test_a_polygon_over_the_vertex_limit_is_refused_before_triangulating():
    """Ear clipping is ~k^2: a 20,000-vertex polygon took 6 s.  Over
    ReadLimits.max_polygon_vertices the reader refuses it at once, naming the
    line and the limit; ACCEPTED (re-reading an accepted upload) has none."""
    import math

    from core.errors import LimitError
    from core.scene.nff import ACCEPTED, ReadLimits

    k = 20_000
    ring = "".join(f"{math.cos(2 * math.pi * i / k)} {math.sin(2 * math.pi * i / k)} 0\n" for i in range(k))
    text = "s 0 0 5 1\np " + str(k) + "\n" + ring
    with pytest.raises(LimitError, match=r"<text>:2: a polygon of 20,000 vertices is over max_polygon_vertices=4,096") as err:
        read_nff(text)
    assert err.value.limit == "max_polygon_vertices"  # raised on the p line, before its vertices
    small = "p 5\n0 0 0\n2 0 0\n2 2 0\n1 0.5 0\n0 2 0\n"
    with pytest.raises(LimitError, match="max_polygon_vertices=4"):
        read_nff(small, limits=ReadLimits(max_polygon_vertices=4))
    assert read_nff(small, limits=ACCEPTED).n_triangles == 3


def test_cones_in_every_layout_the_spd_programs_write_read_the_same():
    """SPD 3.x writes ``c bx by bz br ax ay az ar`` on one line (lib_output_cylcone),
    older releases and the NFF document three lines; the base alone on the c line
    with the apex after it reads too.  Comments and spacing do not matter."""
    three = read_nff("f 1 0 0 0.5 0.5 3 0 1\nc\n0 0 0 1\n0 0 2 0.5\nc\n1 1 1 -1\n1 1 3 -1\n")
    one = read_nff("f 1 0 0 0.5 0.5 3 0 1\nc 0 0 0 1 0 0 2 0.5\nc  1 1 1 -1\t1 1 3 -1  # cylinder\n")
    split = read_nff("f 1 0 0 0.5 0.5 3 0 1\nc 0 0 0 1\n0 0 2 0.5\nc 1 1 1 -1\n1 1 3 -1\n")
    assert one.cones.tolist() == three.cones.tolist() == split.cones.tolist()
    assert one.cone_inside.tolist() == three.cone_inside.tolist() == [False, True]
    assert one.content_hash() == three.content_hash() == split.content_hash()


def test_polygons_patches_and_source_map():
    text = (
        "p 3\n0 0 0\n1 0 0\n0 1 0\n"
        "p 5\n0 0 1\n2 0 1\n2 2 1\n1 0.5 1\n0 2 1\n"  # non-convex pentagon
        "pp 3\n0 0 2 0 0 1\n1 0 2 0 0.6 0.8\n0 1 2 0.6 0 0.8\n"
        "pp 4\n0 0 3 0 0 1\n1 0 3 0 0 1\n1 1 3 0 0 1\n0 1 3 0 0 1\n"
        "s 0 0 0 1\n"
    )
    s = read_nff(text)
    assert s.n_triangles == 1 + 3 + 1 + 2 and s.n_spheres == 1
    assert s.source_kind.tolist() == [SOURCE_TRIANGLE, SOURCE_POLYGON, SOURCE_PATCH, SOURCE_PATCH, SOURCE_SPHERE]
    assert s.prim_source.tolist() == [0, 1, 1, 1, 2, 3, 3, 4]
    assert s.tri_smooth.tolist() == [False, False, False, False, True, True, True]
    assert np.all(s.tri_normals[:4] == 0)
    assert s.tri_normals[4].tolist() == [[0, 0, 1], [0, 0.6, 0.8], [0.6, 0, 0.8]]
    # the non-convex pentagon's triangles cover its area (shoelace: 2.5); a fan
    # from its first vertex would overlap itself and sum to 3.5
    pent = s.tri_vertices[1:4]
    area = 0.5 * np.linalg.norm(np.cross(pent[:, 1] - pent[:, 0], pent[:, 2] - pent[:, 0]), axis=1).sum()
    assert area == pytest.approx(2.5)
    # every patch vertex carries its own normal through triangulation
    for t in (5, 6):
        for v, n in zip(s.tri_vertices[t], s.tri_normals[t]):
            assert n.tolist() == [0, 0, 1] and v[2] == 3


def test_comments_blank_lines_crlf_and_trailing_comments():
    s = read_nff("# header\r\n\r\n   \ns 0 0 0 1 # a sphere\r\n# done\n")
    assert s.n_spheres == 1


def test_degenerate_triangles_dropped_with_one_counted_warning(tmp_path):
    text = (
        "p 3\n0 0 0\n1 0 0\n2 0 0\n"  # collinear
        "p 3\n0 0 0\n0 0 0\n0 1 0\n"  # repeated point
        "p 4\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n"
        "p 4\n0 0 0\n1 1 1\n2 2 2\n3 3 3\n"  # collinear polygon: both triangles degenerate
        "s 0 0 0 1\n"
    )
    path = nff_file(tmp_path, text)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = read_nff(path)
    msgs = [str(w.message) for w in caught]
    assert len(msgs) == 1 and "4 degenerate" in msgs[0] and str(path) in msgs[0]
    assert s.dropped_degenerate == 4 and s.n_triangles == 2
    # sources with nothing left are gone; the square and the sphere remain
    assert s.source_kind.tolist() == [SOURCE_POLYGON, SOURCE_SPHERE]
    assert s.prim_source.tolist() == [0, 0, 1]


def test_ior_zero_is_accepted_for_opaque_materials():
    # the SPD files write "0" where nothing refracts
    s = read_nff("f 1 1 1 0.5 0.5 3 0 0\ns 0 0 0 1\n")
    assert s.materials[0, MAT_IOR] == 0 and s.materials[0, MAT_KD] == 0.5


# -- errors -----------------------------------------------------------------------------

ERRORS = [
    # (text, line, entity, words in the message)
    ("s 0 0 0 1\nq 1 2 3\n", 2, None, ["unknown keyword", "'q'"]),
    ("s 0 0 1\n", 1, "s (sphere)", ["missing numbers", "expected 4, found 3"]),
    ("s 0 0 0 1 7\n", 1, "s (sphere)", ["extra numbers", "found 5"]),
    ("s 0 0 zero 1\n", 1, "s (sphere)", ["'zero' is not a number"]),
    ("s 0 nan 0 1\n", 1, "s (sphere)", ["nan", "not a finite number"]),
    ("s 0 0 0 inf\n", 1, "s (sphere)", ["inf", "not a finite number"]),
    # magnitudes whose products overflow float64 (core.scene.model.MAX_COORD)
    ("s 1e308 1e308 1e308 1\n", 1, "s (sphere)", ["1e+308", "beyond", "scale the scene down"]),
    ("s 0 0 0 1\nl 1e308 1e308 1\n", 2, "l (light)", ["1e+308", "beyond"]),
    ("s 0 0 0 1e308\n", 1, "s (sphere)", ["1e+308", "beyond"]),
    ("p 3\n0 0 0\n1e70 0 0\n0 1 0\n", 3, "p (polygon)", ["1e+70", "beyond", "vertex 2 of 3"]),
    ("\n\ns 1 1 1 0\n", 3, "s (sphere)", ["radius is 0"]),
    ("c\n0 0 0 1\n0 0 0 2\n", 1, "c (cone)", ["base and apex coincide"]),
    ("c\n0 0 0 0\n0 0 1 0\n", 1, "c (cone)", ["both radii are 0"]),
    ("c\n0 0 0 1\n0 0 1 -1\n", 1, "c (cone)", ["differ in sign"]),
    ("c\n0 0 0 1\n", 1, "c (cone)", ["file ends", "apex"]),
    ("c\n0 0 0 1\n0 0 1\n", 3, "c (cone)", ["missing numbers", "apex"]),
    ("c 1\n0 0 0 1\n0 0 1 1\n", 1, "c (cone)", ["missing numbers", "on the 'c' line", "expected 4 or 8, found 1"]),
    ("c 0 0 0 1 0 0 1\n", 1, "c (cone)", ["expected 4 or 8, found 7"]),
    ("c 0 0 0 1 0 0 1 1 5\n", 1, "c (cone)", ["extra numbers", "found 9"]),
    ("c 0 0 0 1 0 0 0 2\n", 1, "c (cone)", ["base and apex coincide"]),
    ("c 0 0 0 1 0 0 x 1\n", 1, "c (cone)", ["'x' is not a number"]),
    ("c 0 0 0 1\ns 0 0 0 1\n", 2, "c (cone)", ["expected the cone's apex line", "'s'"]),
    ("c 0 0 0 1\n", 1, "c (cone)", ["file ends", "apex"]),
    ("p 4\n0 0 0\n1 0 0\n1 1 0\n", 1, "p (polygon)", ["file ends after 3 of its 4 vertices"]),
    ("p 4\n0 0 0\n1 0 0\n1 1 0\ns 0 0 0 1\n", 1, "p (polygon)", ["expected 4 vertices, found 3", "'s' on line 5"]),
    ("p 3\n0 0 0\n1 0\n0 1 0\n", 3, "p (polygon)", ["missing numbers", "vertex 2 of 3"]),
    ("p 3\n0 0 0\n1 0 0 4\n0 1 0\n", 3, "p (polygon)", ["extra numbers", "vertex 2 of 3"]),
    ("p 2\n0 0 0\n1 0 0\n", 1, "p (polygon)", ["at least 3 vertices", "has 2"]),
    ("p 0\n", 1, "p (polygon)", ["vertex count 0 is not a positive integer"]),
    ("p -3\n", 1, "p (polygon)", ["not a positive integer"]),
    ("p 3.5\n0 0 0\n", 1, "p (polygon)", ["'3.5' is not a positive integer"]),
    ("p\n0 0 0\n", 1, "p (polygon)", ["missing numbers", "COUNT"]),
    ("pp 3\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0\n", 4, "pp (patch)", ["missing numbers", "nx ny nz"]),
    ("f 1 1 1 0.5 0.5 3 0.5 0\n", 1, "f (material)", ["index of refraction 0", "transparent"]),
    ("f 1 1 1 0.5 0.5 3 0 -1\n", 1, "f (material)", ["index of refraction -1"]),
    ("f 1 1 1 0.5 0.5 3 0\n", 1, "f (material)", ["missing numbers", "expected 8"]),
    ("l 1 2\n", 1, "l (light)", ["missing numbers", "expected 3 or 6, found 2"]),
    ("l 1 2 3 1 1\n", 1, "l (light)", ["expected 3 or 6, found 5"]),
    ("b 0 0\n", 1, "b (background)", ["missing numbers"]),
    ("v\nfrom 0 0 1\nat 0 0 0\nup 0 1 0\nangle 45\nresolution 512 0\n", 6, "v (viewpoint)", ["resolution 512 0", "positive integers"]),
    ("v\nfrom 0 0 1\nat 0 0 0\nup 0 1 0\nangle 45\nresolution 512.5 5\n", 6, "v (viewpoint)", ["positive integers"]),
    ("v\nfrom 0 0 1\nat 0 0 0\nup 0 1 0\nresolution 5 5\n", 1, "v (viewpoint)", ["lacks angle"]),
    ("v\nfrom 0 0 1\nat 0 0 0\nup 0 1 0\nangle 45\nangle 40\nresolution 5 5\n", 6, "v (viewpoint)", ["second 'angle'"]),
    ("v\nfrom 0 0 1\nat 0 0 1\nup 0 1 0\nangle 45\nresolution 5 5\n", 3, "v (viewpoint)", ["'at' equals 'from'"]),
    ("v\nfrom 0 0 1\nat 0 0 0\nup 0 1 0\nangle 190\nresolution 5 5\n", 5, "v (viewpoint)", ["angle 190"]),
    ("v\nfrom 0 0 1 1\nat 0 0 0\nup 0 1 0\nangle 45\nresolution 5 5\n", 2, "v (viewpoint)", ["extra numbers in 'from'"]),
    ("v 1\n", 1, "v (viewpoint)", ["extra numbers"]),
    ("s 0 0 0 1\nangle 45\n", 2, "'angle'", ["outside a v block"]),
]


@pytest.mark.parametrize("text,line,entity,words", ERRORS, ids=[f"{i}:{e[3][0][:24]}" for i, e in enumerate(ERRORS)])
def test_errors_name_file_line_entity_and_what(tmp_path, text, line, entity, words):
    err = read_error(tmp_path, text)
    assert err.line == line
    assert err.entity == entity
    for w in words:
        assert w in str(err), (w, str(err))
    if entity:
        assert f":{line}: {entity}: " in str(err)


def test_text_input_errors_are_labelled():
    with pytest.raises(SceneError, match=r"^<text>:2: s \(sphere\): radius is 0"):
        read_nff("s 0 0 0 1\ns 0 0 0 0\n")
    with pytest.raises(SceneError, match=r"^upload.nff:1: "):
        read_nff(b"x\n", source="upload.nff")


def test_missing_file(tmp_path):
    with pytest.raises(SceneError, match="no such file"):
        read_nff(tmp_path / "absent.nff")


# -- limits ---------------------------------------------------------------------------------


def test_max_prims_fails_as_soon_as_it_is_passed(tmp_path):
    # a valid prefix, then the limit is passed on line 3; the garbage after it is never reached
    path = nff_file(tmp_path, "s 0 0 0 1\np 4\n0 0 0\n1 0 0\n1 1 0\n0 1 0\nthis is not nff\n")
    with pytest.raises(LimitError, match=r"scene.nff:2: .*max_prims=2") as info:
        read_nff(path, limits=ReadLimits(max_prims=2))
    assert info.value.limit == "max_prims"
    assert read_nff(path.read_text().replace("this is not nff\n", ""), limits=ReadLimits(max_prims=3)).n_prims == 3


def test_max_bytes_checked_before_reading(tmp_path):
    path = nff_file(tmp_path, "s 0 0 0 1\n" * 100 + "garbage\n")
    with pytest.raises(LimitError, match="max_bytes=100") as info:
        read_nff(path, limits=ReadLimits(max_bytes=100))
    assert info.value.limit == "max_bytes"
    with pytest.raises(LimitError, match="max_bytes"):
        read_nff("s 0 0 0 1\n" * 20, limits=ReadLimits(max_bytes=100))


# -- writer ---------------------------------------------------------------------------------


def test_round_trip_keeps_every_entity_and_the_hash():
    text = (
        VIEW + "b 0.1 0.2 0.3\nl 1 2 3\nl 4 5 6 0.5 0.25 1\n"
        "f 1 0 0 0.7 0.3 10 0 1\ns 0 0 0 2\ns 1 1 1 -0.1\n"
        "c\n0 0 0 1\n0 0 2 0.5\nc\n1 1 1 -1\n1 1 3 -1\n"
        "f 0 0 1 0.5 0.5 5 0.9 1.33\np 3\n0 0 0\n1 0 0\n0 1 0\n"
        "p 6\n0 0 0\n3 0 0\n3 3 0\n2 1 0\n1 1 0\n0 3 0\n"
        "pp 4\n0 0 3 0 0 1\n1 0 3 0 0.6 0.8\n1 1 3 0 0 1\n0 1 3 0.6 0 0.8\n"
        "f 1 0 0 0.7 0.3 10 0 1\ns 0.1 0.2 0.3 0.4\n"
    )
    a = read_nff(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b = roundtrip(a)
    assert b.content_hash() == a.content_hash()
    assert b.camera == a.camera
    for field in ("tri_vertices", "tri_normals", "spheres", "cones", "materials", "lights", "prim_source", "source_kind"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field


def test_write_to_path_and_exact_floats(tmp_path):
    a = read_nff("s 0.1 0.2 0.30000000000000004 1e-300\ns 1.2345678901234567e59 -2.5e-7 3 1\n")
    write_nff(a, tmp_path / "out.nff")
    b = read_nff(tmp_path / "out.nff")
    assert b.spheres.tobytes() == a.spheres.tobytes()


def test_unfaithful_polygon_sources_are_written_as_triangles_with_a_warning():
    # a quad split along the diagonal the reader would not choose
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    canon = read_nff("p 4\n" + "".join(f"{x} {y} {z}\n" for x, y, z in v))
    other = v[[[1, 2, 3], [1, 3, 0]]]
    assert not np.array_equal(other, canon.tri_vertices)
    scene = Scene.from_arrays(tri_vertices=other, prim_source=[0, 0], source_kind=[SOURCE_POLYGON])
    with pytest.warns(UserWarning, match="1 source primitive"):
        back = roundtrip(scene)
    assert np.array_equal(back.tri_vertices, other)  # the same surface, as two triangles


@pytest.mark.parametrize("name,counts", [
    ("balls.nff", {"sphere": 7381, "polygon": 1}),
    ("teapot.nff", {"patch": 9120, "polygon": 144}),
    ("tetra.nff", {"triangle": 4096}),
])
def test_spd_scenes(name, counts):
    path = spd_path(name)
    s = read_nff(path)
    got = {k: v for k, v in s.source_counts().items() if v}
    assert got == counts
    assert s.n_source == sum(counts.values())
    assert s.camera is not None and (s.camera.width, s.camera.height) == (512, 512)
    assert s.dropped_degenerate == 0
    back = roundtrip(s)
    assert back.content_hash() == s.content_hash()
