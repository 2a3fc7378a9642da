"""Scene.content_hash through the readers: formatting does not change it, any
change to geometry, materials or lights does, the camera does not."""

from __future__ import annotations

import pytest

from core.scene.model import Camera
from core.scene.nff import read_nff

BASE = """v
from 0 -5 1
at 0 0 0
up 0 0 1
angle 45
hither 0.01
resolution 64 48
b 0.1 0.2 0.3
l 1 2 3
l -1 -2 3 0.5 0.5 0.5
f 1 0 0 0.7 0.3 10 0 1
s 0 0 0 1
c
0 0 0 0.5
0 0 2 0.25
p 4
0 0 0
2 0 0
2 2 0
0 2 0
f 0 1 0 0.5 0.5 5 0.5 1.5
pp 3
0 0 1 0 0 1
1 0 1 0 0 1
0 1 1 0 0 1
"""

# The same scene: other whitespace, comments, number spellings, v block order,
# material lines repeated, an unused material, CRLF line ends.
REFORMATTED = """# the same scene, written differently\r
v\r
resolution   64 48\r
up 0.0 0 1.000\r
hither 1e-2\r
from 0 -5.0 1\r
at 0 0 0\r
angle 45.0\r
\r
b 0.10 0.20 0.30\r
l 1.0 2 3    # default colour\r
l -1 -2 3 .5 .5 .5\r
f 0 0 0 0 0 1 0 1\r
f 1.000 0 0 0.70 0.30 1e1 0 1\r
s 0 0 0 1.0\r
f 1 0 0 0.7 0.3 10 0 1\r
c\r
  0 0 0   0.5\r
  0 0 2 2.5e-1\r
p 4\r
0 0 0\r
2.0 0 0\r
2 2.0 0\r
0 2 0\r
f 0 1 0 0.5 0.5 5 0.5 1.5\r
pp 3\r
0 0 1  0 0 1\r
1 0 1  0 0 1\r
0 1 1  0 0 1\r
"""


def h(text: str) -> str:
    return read_nff(text).content_hash()


def test_same_scene_in_two_formattings_has_one_hash():
    assert h(BASE) == h(REFORMATTED)


def test_camera_and_name_do_not_change_the_hash():
    other_view = BASE.replace("from 0 -5 1", "from 3 3 3").replace("resolution 64 48", "resolution 640 480")
    assert h(other_view) == h(BASE)
    no_view = BASE.split("b 0.1")[1]
    assert h("b 0.1" + no_view) == h(BASE)
    s = read_nff(BASE, name="x")
    assert s.with_camera(Camera()).content_hash() == s.content_hash()
    assert read_nff(BASE, name="y").content_hash() == s.content_hash()


CHANGES = [
    ("s 0 0 0 1", "s 0 0 0 1.0000001"),  # sphere radius
    ("s 0 0 0 1", "s 0 0 0 -1"),  # inside flag
    ("0 0 2 0.25", "0 0 2 0.3"),  # cone
    ("0 0 0 0.5\n0 0 2 0.25", "0 0 0 -0.5\n0 0 2 -0.25"),  # cone inside flag
    ("2 2 0\n", "2 2.5 0\n"),  # polygon vertex
    ("1 0 1 0 0 1", "1 0 1 0 0.6 0.8"),  # patch normal
    ("f 1 0 0 0.7 0.3 10 0 1", "f 1 0 0 0.7 0.3 10 0 1.1"),  # material ior
    ("f 0 1 0 0.5 0.5 5 0.5 1.5", "f 0 1 0 0.5 0.4 5 0.5 1.5"),  # material Ks
    ("l 1 2 3\n", "l 1 2 3.5\n"),  # light position
    ("l -1 -2 3 0.5 0.5 0.5", "l -1 -2 3 0.5 0.5 0.6"),  # light colour
    ("l 1 2 3\n", ""),  # a light fewer
    ("b 0.1 0.2 0.3", "b 0.1 0.2 0.4"),  # background
    ("pp 3\n", "p 3\n"),  # patch -> flat triangle (normals ignored) is another scene
]


@pytest.mark.parametrize("old,new", CHANGES, ids=[n or "remove" for _, n in CHANGES])
def test_any_content_change_changes_the_hash(old, new):
    assert old in BASE
    changed = BASE.replace(old, new, 1)
    if new == "p 3\n":
        changed = changed.replace("0 0 1 0 0 1\n1 0 1 0 0 1\n0 1 1 0 0 1\n", "0 0 1\n1 0 1\n0 1 1\n")
    assert h(changed) != h(BASE)


def test_primitive_order_changes_the_hash():
    # source order is part of the scene (statistics count by it)
    a = "s 0 0 0 1\ns 5 0 0 1\n"
    b = "s 5 0 0 1\ns 0 0 0 1\n"
    assert h(a) != h(b)


OBJ = """v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 0 0\nv 6 0 0\nv 5 1 0\nv 0 0 5\nv 1 0 5\nv 0 1 5
{g1}f 1 2 3\n{g2}f 4 5 6\n{g3}f 7 8 9\n"""


def obj_hash(g1="", g2="", g3="") -> str:
    from core.scene.io import load_scene_bytes

    return load_scene_bytes(OBJ.format(g1=g1, g2=g2, g3=g3).encode(), "m.obj").content_hash()


def test_the_modeler_groups_the_build_reads_are_part_of_the_hash():
    """The adaptive build starts from the OBJ groups, so a grouped and an
    ungrouped file of the same geometry are two scenes to the accel cache;
    the groups' names are not (the build never reads them)."""
    plain = obj_hash()
    grouped = obj_hash("g a\n", "", "g b\n")
    assert grouped != plain
    assert obj_hash("g x\n", "", "g y\n") == grouped  # names do not matter
    assert obj_hash("g a\n", "g b\n", "") != grouped  # membership does
