"""load_scene / load_scene_bytes: dispatch on format, extension and content."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import core
from core.errors import LimitError, SceneError
from core.scene.io import load_scene, load_scene_bytes, sniff_format
from core.scene.nff import ReadLimits, read_nff

NFF = "b 0 0 0\ns 0 0 0 1\np 3\n0 0 0\n1 0 0\n0 1 0\n"
OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])


def mesh_bytes(fmt: str) -> bytes:
    data = trimesh.Trimesh(V, F, process=False).export(file_type=fmt)
    return data.encode() if isinstance(data, str) else data


def test_public_entry_point_is_core_load_scene():
    assert core.load_scene is load_scene


@pytest.mark.parametrize("fmt", ["nff", "obj", "ply", "stl", "off", "glb"])
def test_extension_and_content_give_the_format(tmp_path, fmt):
    data = {"nff": NFF.encode(), "obj": OBJ.encode()}.get(fmt) or mesh_bytes(fmt)
    want = {"nff": 2, "obj": 1}.get(fmt, len(F))
    named = tmp_path / f"scene.{fmt}"
    named.write_bytes(data)
    assert load_scene(named).n_prims == want
    anonymous = tmp_path / "scene.data"  # no useful extension: sniffed from the content
    anonymous.write_bytes(data)
    assert load_scene(anonymous).n_prims == want
    assert load_scene(data).n_prims == want
    assert load_scene_bytes(data, f"upload.{fmt}").n_prims == want
    assert load_scene_bytes(data, f"upload.{fmt}").name == "upload"


def test_sniffing_binary_and_ascii_stl():
    assert sniff_format(mesh_bytes("stl"), len(mesh_bytes("stl"))) == "stl"
    ascii_stl = trimesh.Trimesh(V, F, process=False).export(file_type="stl_ascii").encode()
    assert sniff_format(ascii_stl, len(ascii_stl)) == "stl"


def test_format_argument_wins(tmp_path):
    path = tmp_path / "looks.obj"
    path.write_text(NFF)
    assert load_scene(path, format="nff").n_prims == 2
    with pytest.raises(SceneError, match="unknown scene format 'xyz'; choose one of nff, obj"):
        load_scene(path, format="xyz")


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(SceneError, match=r"absent\.nff: no such file"):
        load_scene(tmp_path / "absent.nff")
    with pytest.raises(SceneError, match="not a file"):
        load_scene(tmp_path)


def test_upload_errors_are_labelled_with_the_filename():
    with pytest.raises(SceneError, match=r"^up\.nff:2: s \(sphere\): radius is 0"):
        load_scene_bytes(b"s 0 0 0 1\ns 0 0 0 0\n", "up.nff")
    with pytest.raises(SceneError, match=r"^<upload>:1: "):
        load_scene_bytes(b"s 0 0 0\n", "")
    with pytest.raises(SceneError, match=r"^up\.ply: cannot read it as PLY"):
        load_scene_bytes(b"ply\ngarbage", "up.ply")


def test_limits_pass_through(tmp_path):
    with pytest.raises(LimitError, match="max_prims"):
        load_scene_bytes(NFF.encode(), "a.nff", limits=ReadLimits(max_prims=1))
    with pytest.raises(LimitError, match="max_bytes"):
        load_scene_bytes(mesh_bytes("ply"), "a.ply", limits=ReadLimits(max_bytes=16))


def test_same_scene_through_load_scene_and_read_nff(tmp_path):
    path = tmp_path / "a.nff"
    path.write_text(NFF)
    assert load_scene(path).content_hash() == read_nff(NFF).content_hash()


def test_scenes_beyond_max_coord_are_refused_whatever_their_reader():
    """The bound holds for every scene, not only NFF text: core.scene.model.MAX_COORD."""
    from core.errors import AdagridError
    from core.scene.model import MAX_COORD, Scene

    Scene.from_arrays(spheres=[[MAX_COORD, 0, 0, 1]])  # at the bound: fine
    for kw in ({"spheres": [[0, 0, 0, 1e70]]}, {"tri_vertices": [[[0, 0, 0], [1e70, 0, 0], [0, 1, 0]]]},
               {"spheres": [[0, 0, 0, 1]], "lights": [[1e308, 0, 0, 1, 1, 1]]}):
        with pytest.raises(AdagridError, match="scale the scene down"):
            Scene.from_arrays(**kw)
