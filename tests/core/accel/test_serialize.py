"""Accels to bytes and back: round trip, and every kind of bad data refused."""

from __future__ import annotations

import hashlib
import json
import struct

import numpy as np
import pytest

from core.accel import build_accel
from core.accel.layout import FORMAT_VERSION, AccelArrays
from core.accel.query import intersect_prims
from core.accel.serialize import MAGIC, CorruptAccel, accel_from_bytes, accel_to_bytes
from core.errors import AdagridError
from tests.core.shared import random_rays, random_scene
from tests.core.shared import ACCELS

KINDS = [("brute", {})] + ACCELS


@pytest.fixture(scope="module")
def scene():
    return random_scene(np.random.default_rng(0), 80, 40, 10, clusters=2)


@pytest.mark.parametrize("kind,params", KINDS, ids=[k for k, _ in KINDS])
def test_round_trip_is_identical(scene, kind, params):
    st = build_accel(scene, kind, **params)
    data = accel_to_bytes(st)
    assert data.startswith(MAGIC) and b"pickle" not in data[:64]
    back = accel_from_bytes(data)
    assert (back.kind, back.params, back.scene_hash, back.n_prims) == (st.kind, st.params, st.scene_hash, st.n_prims)
    assert back.stats == json.loads(json.dumps(st.stats, default=float))
    for name, a, b in zip(AccelArrays._fields, st.arrays, back.arrays):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
        assert b.flags.c_contiguous and b.flags.writeable
    o, d = random_rays(np.random.default_rng(1), scene.bounds(), 500)
    t1, p1 = intersect_prims(scene, st, o, d)
    t2, p2 = intersect_prims(scene, back, o, d)
    assert np.array_equal(t1, t2) and np.array_equal(p1, p2)
    assert accel_to_bytes(back) == data  # deterministic


def _reseal(body: bytes) -> bytes:
    """Data with a valid checksum over a modified body (what a bug, not a bit flip, would write)."""
    return body + hashlib.sha256(body).digest()


def _header(data: bytes):
    _, _, hlen = struct.unpack_from("<7sIQ", data)
    start = struct.calcsize("<7sIQ")
    return json.loads(data[start:start + hlen]), start, hlen


@pytest.fixture(scope="module")
def blob(scene):
    return accel_to_bytes(build_accel(scene, "regular"))


def test_flipped_byte_and_truncation_are_detected(blob):
    for at in (3, 20, len(blob) // 2, len(blob) - 40, len(blob) - 1):
        bad = bytearray(blob)
        bad[at] ^= 0x10
        with pytest.raises(CorruptAccel):
            accel_from_bytes(bytes(bad))
    for n in (0, 5, 30, len(blob) // 2, len(blob) - 1):
        with pytest.raises(CorruptAccel, match="truncated|checksum|magic"):
            accel_from_bytes(blob[:n])


def test_foreign_data_and_other_versions(blob):
    with pytest.raises(CorruptAccel, match="not an adagrid accel"):
        accel_from_bytes(b"\x80\x04\x95" + blob[3:])  # a pickle's opening bytes
    with pytest.raises(CorruptAccel, match="version"):
        other = struct.pack("<7sI", MAGIC, FORMAT_VERSION + 1) + blob[11:-32]
        accel_from_bytes(_reseal(other))
    assert issubclass(CorruptAccel, AdagridError)


def _rewrite(blob, edit):
    """Re-encode ``blob`` with ``edit(header, arrays)`` applied, checksum valid."""
    header, start, hlen = _header(blob)
    data_start = (start + hlen + 7) // 8 * 8
    payload = blob[data_start:-32]
    arrays = {
        f["name"]: np.frombuffer(payload[f["offset"]:f["offset"] + f["nbytes"]], dtype=f["dtype"]).reshape(f["shape"]).copy()
        for f in header["fields"]
    }
    edit(header, arrays)
    out, offset = [], 0
    for f in header["fields"]:
        a = arrays[f["name"]]
        f.update(offset=offset, nbytes=a.nbytes, shape=list(a.shape), dtype=f.get("dtype", a.dtype.str))
        out.append(a.tobytes() + b"\0" * ((-a.nbytes) % 8))
        offset += a.nbytes + (-a.nbytes) % 8
    h = json.dumps(header).encode()
    head = struct.pack("<7sIQ", MAGIC, FORMAT_VERSION, len(h)) + h
    head += b"\0" * ((-len(head)) % 8)
    return _reseal(head + b"".join(out))


def test_consistent_checksum_but_broken_arrays_are_refused(blob):
    # The rewriter itself round-trips.
    assert accel_from_bytes(_rewrite(blob, lambda h, a: None)).kind == "regular"

    def item_out_of_range(h, a):
        a["items"][0] = h["n_prims"] + 5

    def cells_past_items(h, a):
        a["cell_start"][-1] += 3

    def bad_dtype(h, a):  # the layout's int32 items stored as int64, consistently
        for f in h["fields"]:
            if f["name"] == "items":
                f["dtype"] = "<i8"
        a["items"] = a["items"].astype("<i8")

    def narrow_res(h, a):  # an int64 field stored as int32
        for f in h["fields"]:
            if f["name"] == "grid_res":
                f["dtype"] = "<i4"
        a["grid_res"] = a["grid_res"].astype("<i4")

    def missing_field(h, a):
        h["fields"] = [f for f in h["fields"] if f["name"] != "node_box"]

    def bad_kind(h, a):
        a["kind"][0] = 9

    def huge_res(h, a):
        a["grid_res"][0] = [10**6, 10**6, 10**6]

    def empty_bit_on_full_voxel(h, a):
        a["cell_bits"][0] ^= 1  # voxel 0's bit no longer says whether it lists items

    for edit, match in (
        (empty_bit_on_full_voxel, "cell_bits"),
        (item_out_of_range, "items index"),
        (cells_past_items, "cell_start"),
        (bad_dtype, "bad entry|items"),
        (missing_field, "fields"),
        (bad_kind, "kind"),
        (huge_res, "voxels run past"),
    ):
        with pytest.raises(CorruptAccel, match=match):
            accel_from_bytes(_rewrite(blob, edit))


def test_header_garbage_is_refused(blob):
    header, start, hlen = _header(blob)
    body = blob[:-32]
    broken = body[:start] + b"{" * hlen + body[start + hlen:]
    with pytest.raises(CorruptAccel, match="header"):
        accel_from_bytes(_reseal(broken))
