"""``adagrid info`` and ``adagrid generate`` through core.cli.main."""

from __future__ import annotations

import json

import pytest

from core.cli import main
from core.scene import generators
from core.scene.nff import read_nff
from tests.conftest import spd_path

NFF = """v
from 0 -5 1
at 0 0 0
up 0 0 1
angle 45
hither 0.01
resolution 64 48
l 1 2 3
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
p 3
0 0 0
1 0 0
2 0 0
"""


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "small.nff"
    path.write_text(NFF)
    return path


def test_info_json_reports_everything(scene_file, capsys):
    assert main(["info", str(scene_file), "--json"]) == 0
    out, err = capsys.readouterr()
    d = json.loads(out)
    assert err == f"adagrid info: warning: {scene_file}: dropped 1 degenerate (zero-area) triangle(s)\n"
    assert d["primitives"] == {"triangles": 2, "spheres": 1, "cones": 1, "total": 4}
    assert d["source_primitives"]["total"] == 3
    assert d["source_primitives"]["polygon"] == 1 and d["source_primitives"]["triangle"] == 0
    assert d["dropped_degenerate"] == 1
    assert d["bounds"]["lo"] == [-1, -1, -1] and d["bounds"]["hi"] == [2, 2, 2]
    assert d["lights"] == [{"position": [1, 2, 3], "colour": [1, 1, 1]}]
    assert d["materials"][0]["ks"] == 0.3 and len(d["materials"]) == 1
    assert d["camera"]["resolution"] == [64, 48]
    with pytest.warns(UserWarning):
        assert d["hash"] == read_nff(scene_file).content_hash()


def test_info_text(scene_file, capsys):
    assert main(["info", str(scene_file)]) == 0
    out = capsys.readouterr().out
    with pytest.warns(UserWarning):
        assert read_nff(scene_file).content_hash() in out
    assert "sources     3: 1 polygons, 1 spheres, 1 cones" in out
    assert "dropped     1 degenerate" in out


def test_info_teapot_reports_9264_sources(capsys):
    path = spd_path("teapot.nff")
    assert main(["info", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["source_primitives"]["total"] == 9264
    assert main(["info", str(path)]) == 0
    assert "sources     9,264: 144 polygons, 9,120 patches" in capsys.readouterr().out


@pytest.mark.parametrize("text,where", [
    ("s 0 0 0 1\np 4\n0 0 0\n1 0 0\n1 1 0\n", ":2: p (polygon): the file ends after 3 of its 4 vertices"),
    ("s 0 0 0 1 2\n", ":1: s (sphere): extra numbers"),
    ("sphere 0 0 0 1\n", ":1: unknown keyword 'sphere'"),
])
def test_info_errors_are_one_line_with_exit_code_2(tmp_path, capsys, text, where):
    path = tmp_path / "bad.nff"
    path.write_text(text)
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"adagrid info: error: {path}{where}")


def test_info_missing_file(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nope.nff")]) == 2
    assert "nope.nff: no such file" in capsys.readouterr().err


def test_generate_writes_nff_that_reads_back(tmp_path, capsys):
    name = sorted(generators.GENERATORS)[0]
    out = tmp_path / "gen.nff"
    assert main(["generate", name, "--size", "1", "-o", str(out)]) == 0
    want = generators.generate(name, 1)
    assert read_nff(out).content_hash() == want.content_hash()


@pytest.mark.parametrize("name", ["tree", "rings"])
def test_generated_cones_in_either_form_read_back_to_the_same_scene(tmp_path, capsys, name):
    """``--cone-form spd`` writes each cone on its c line, as the SPD programs do;
    ``--cone-form nff`` writes the NFF document's three lines.  Both read back
    to the generator's scene."""
    want = generators.generate(name, 2)
    assert want.n_cones > 0
    texts = {}
    for form in ("spd", "nff"):
        out = tmp_path / f"{form}.nff"
        assert main(["generate", name, "--size", "2", "--cone-form", form, "-o", str(out)]) == 0
        texts[form] = out.read_text()
        assert read_nff(out).content_hash() == want.content_hash()
    one_line = [ln for ln in texts["spd"].splitlines() if ln.startswith("c ")]
    assert len(one_line) == want.n_cones and all(len(ln.split()) == 9 for ln in one_line)
    assert texts["nff"].count("\nc\n") == want.n_cones and "\nc " not in texts["nff"]


def test_generate_unknown_name_lists_the_names(tmp_path, capsys):
    assert main(["generate", "nonesuch", "-o", str(tmp_path / "x.nff")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("adagrid generate: error: unknown scene generator 'nonesuch'")
    for name in generators.GENERATORS:
        assert name in err
    assert not (tmp_path / "x.nff").exists()
