"""Stress suite, degenerate input (issue 7): NaN / Inf rejected at load with
the line named, zero-area triangles dropped and counted, zero-radius spheres
and cones with coincident ends rejected, bad rays rejected by the facade."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from core.accel.query import intersect
from core.accel.factory import build_accel
from core.errors import AdagridError, SceneError
from core.scene.mesh import read_mesh
from core.scene.nff import read_nff
from core.scene.stress_scenes import single

HEAD = "b 0 0 0\nf 1 1 1 1 0 1 0 1\n"


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "1e999"])
@pytest.mark.parametrize("entity,template", [
    ("s", "s 0 0 {x} 1\n"),
    ("p", "p 3\n0 0 0\n1 0 0\n0 {x} 0\n"),
    ("c", "c\n0 0 0 1\n0 0 {x} 0.5\n"),
    ("l", "l 1 {x} 1\n"),
])
def test_non_finite_numbers_are_rejected_with_the_line(bad, entity, template):
    text = HEAD + "s 5 5 5 1\n" + template.format(x=bad)
    with pytest.raises(SceneError) as err:
        read_nff(text, source="stress.nff")
    e = err.value
    first = HEAD.count("\n") + 2  # the entity's first line, 1-based
    assert e.path == "stress.nff" and e.line is not None and first <= e.line <= first + 3
    assert "finite" in str(e) and f"stress.nff:{e.line}:" in str(e)


def test_zero_area_triangles_are_dropped_and_counted():
    text = HEAD + (
        "p 3\n0 0 0\n1 0 0\n0 1 0\n"  # kept
        "p 3\n0 0 0\n1 1 1\n2 2 2\n"  # collinear
        "p 3\n0 0 0\n0 0 0\n1 0 0\n"  # repeated vertex
        "p 3\n5 5 5\n5 5 5\n5 5 5\n"  # a point
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = read_nff(text)
    assert scene.n_triangles == 1 and scene.dropped_degenerate == 3
    assert any("3 degenerate" in str(w.message) for w in caught)


def test_obj_zero_area_faces_are_dropped_and_counted():
    obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\n"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = read_mesh(obj, filename="m.obj")
    assert scene.n_triangles == 1 and scene.dropped_degenerate == 1


def test_zero_radius_sphere_and_coincident_cone_ends_are_rejected():
    with pytest.raises(SceneError) as err:
        read_nff(HEAD + "s 1 2 3 0\n", source="z.nff")
    assert err.value.line == 3 and "radius" in str(err.value)
    with pytest.raises(SceneError) as err:
        read_nff(HEAD + "c\n1 1 1 0.5\n1 1 1 0.2\n", source="z.nff")
    assert err.value.line == 3 and "coincide" in str(err.value)
    with pytest.raises(SceneError):
        read_nff(HEAD + "c\n0 0 0 0\n0 0 1 0\n", source="z.nff")


def test_bad_rays_are_rejected_with_the_fix():
    scene = single("sphere")
    st = build_accel(scene, "brute")
    o = np.zeros((2, 3))
    for d, word in (([[1.0, 0, 0], [0.0, -0.0, 0.0]], "zero"), ([[1.0, 0, 0], [np.nan, 1, 0]], "finite"),
                    ([[1.0, 0, 0], [np.inf, 0, 0]], "finite")):
        with pytest.raises(AdagridError, match=word):
            intersect(scene, st, o, np.array(d))
    with pytest.raises(AdagridError, match="NaN"):
        intersect(scene, st, o, np.ones((2, 3)), tmin=np.nan)
