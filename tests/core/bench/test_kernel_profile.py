"""core.bench.kernel_profile: real perf sampling runs of the eye-ray kernel and of a render,
mapped through the DWARF line table to the kernels' functions and blocks."""

from __future__ import annotations

import re
from pathlib import Path

from core.bench import kernel_profile

TRAVERSE = Path(kernel_profile.__file__).resolve().parents[1] / "accel" / "_traverse.py"


def _table(out: str, header: str) -> dict:
    """{label: share %} of the report's table headed ``| share | header |``."""
    section = out.split(f"| share | {header} |", 1)[1].split("\n\n", 1)[0]
    return {label: float(share) for share, label in re.findall(r"^\| ([\d.]+)% \| ([^|`]+?) \|$", section, re.M)}


def test_lines_get_their_function_and_labelled_block():
    blocks = kernel_profile._Blocks(TRAVERSE.parent)
    lines = TRAVERSE.read_text().splitlines()
    step = next(i for i, l in enumerate(lines, 1) if "nx -= 1" in l)
    child = next(i for i, l in enumerate(lines, 1) if "ok, c0, c1 = slab(" in l)
    setup = next(i for i, l in enumerate(lines, 1) if "int((p - lo) * inv_cs)" in l)
    assert blocks.label("_traverse.py", step) == "grid_walk: Voxel done"
    assert blocks.label("_traverse.py", child) == "grid_walk: A child grid"
    assert blocks.label("_traverse.py", setup) == "_axis_setup"
    assert blocks.source("_traverse.py", step) == "nx -= 1"


def test_a_profile_of_eye_rays_lands_in_the_traversal_and_the_triangle_test(capsys):
    assert kernel_profile.main(["tetra:3", "--size", "128", "--seconds", "2", "--top", "10"]) == 0
    out = capsys.readouterr().out
    samples, outside = re.search(r"(\d+) samples, ([\d.]+)% outside the kernel", out).groups()
    # 2 s at 4 kHz, nearly all in the kernel (16k rays a call: at 4k, a call's
    # Python set-up took 28 % of the samples on a loaded machine).
    assert int(samples) > 1000 and float(outside) < 20
    blocks = _table(out, "function: block")
    assert blocks["hit_triangle_pre"] > 2 and blocks["grid_walk: Voxel done"] > 2
    assert 80 < sum(blocks.values()) <= 100.05
    assert 80 < sum(_table(out, "part").values()) <= 100.05
    listed = re.findall(r"^\| [\d.]+% \| (\w+\.py):(\d+) \|", out, re.M)
    assert len(listed) == 10 and all(int(line) > 0 for _, line in listed)


def test_a_profile_of_a_render_splits_into_traversal_tests_and_the_rest(capsys):
    assert kernel_profile.main(["tetra:3", "--query", "render", "--size", "96", "--seconds", "2", "--top", "5"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"render: \d+ calls of \d+ rays", out)
    outside = float(re.search(r"samples, ([\d.]+)% outside the kernel", out).group(1))
    assert outside < 50  # a render call's Python set-up is outside
    parts = _table(out, "part")
    assert set(parts) == {"traversal", "primitive tests", kernel_profile.OTHER_PART}
    assert all(share > 1 for share in parts.values())  # a render traverses, tests and shades
    assert abs(sum(parts.values()) + outside - 100) < 0.2  # every sample once (rows rounded to 0.1)
    blocks = _table(out, "function: block")
    assert abs(sum(blocks.values()) + outside - 100) < 0.05 * len(blocks) + 0.1
    assert any(label.startswith("_trace_tree") for label in blocks)  # the ray tree's own lines are found


def test_a_profile_of_the_adaptive_build_lands_in_its_binning(capsys):
    assert kernel_profile.main(["teapot:6", "--query", "build", "--seconds", "2", "--top", "5"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"adaptive, build: \d+ calls of \d+ primitives", out)
    parts = _table(out, "part")
    assert parts["grid build"] > 5  # a small scene's build is mostly Python and the merge, outside
    blocks = _table(out, "function: block")
    # The binning's own samples are found (2.0 % of them on a loaded machine, where Python took more).
    assert blocks.get("_count_pass", 0) + blocks.get("_tri_cell", 0) + blocks.get("_tri_row", 0) > 0.5
    assert "voxelize_family" in blocks and "_fill_pass" in blocks
