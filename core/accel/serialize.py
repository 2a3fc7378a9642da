"""An Accel as bytes and back, for the accel cache (never pickle).

Format (all integers little-endian)::

    b"ADAGRID"                 7 bytes magic
    uint32  FORMAT_VERSION     (core.accel.layout; bumped with any encoding change)
    uint64  header length H
    H bytes header, UTF-8 JSON: kind, params, scene_hash, n_prims, stats,
            fields [{name, dtype, shape, offset, nbytes}], offsets relative
            to the start of the data section
    zero padding to a multiple of 8
    data    the AccelArrays' arrays, C order, little-endian, each 8-byte aligned
    32 bytes SHA-256 of everything before it

Reading checks, in order: length, magic, version, checksum, header JSON, field
table (exactly the AccelArrays' fields, each of its layout.FIELD_DTYPES dtype,
offsets inside the data), then the accel's own invariants, so a foreign, truncated, corrupt
or other-version blob raises ``CorruptAccel`` and never reaches a kernel.
"""

from __future__ import annotations

import hashlib
import json
import struct

import numpy as np

from core.accel._grid_build import check_grid_accel
from core.accel.layout import FIELD_DTYPES, FORMAT_VERSION, KIND_BRUTE, KIND_BVH, KIND_GRID, AccelArrays
from core.accel.factory import Accel
from core.errors import AdagridError

MAGIC = b"ADAGRID"
_PREFIX = struct.Struct("<7sIQ")
_DIGEST = 32


class CorruptAccel(AdagridError):
    """Bytes that are not an accel this version can read; the message says
    what was wrong.  The fix is to rebuild the accel from its scene."""


def _json_default(value):
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"cannot store {type(value).__name__} in an accel header")


def _align(n: int) -> int:
    return (n + 7) // 8 * 8


def accel_to_bytes(accel: Accel) -> bytes:
    """The bytes of ``accel`` (format in the module doc)."""
    fields = []
    blobs = []
    offset = 0
    for name, a in zip(AccelArrays._fields, accel.arrays):
        a = np.ascontiguousarray(a)
        a = a.astype(a.dtype.newbyteorder("<"), copy=False)
        fields.append({"name": name, "dtype": a.dtype.str, "shape": list(a.shape), "offset": offset, "nbytes": a.nbytes})
        blobs.append((offset, a.tobytes()))
        offset = _align(offset + a.nbytes)
    header = json.dumps(
        {
            "kind": accel.kind,
            "params": accel.params,
            "scene_hash": accel.scene_hash,
            "n_prims": int(accel.n_prims),
            "stats": accel.stats,
            "fields": fields,
        },
        default=_json_default,
        sort_keys=True,
    ).encode()
    head = _PREFIX.pack(MAGIC, FORMAT_VERSION, len(header)) + header
    head += b"\0" * (_align(len(head)) - len(head))
    data = bytearray(offset)
    for at, blob in blobs:
        data[at:at + len(blob)] = blob
    body = head + bytes(data)
    return body + hashlib.sha256(body).digest()


def accel_from_bytes(data: bytes) -> Accel:
    """The Accel stored in ``data``; CorruptAccel saying what is wrong otherwise."""
    data = bytes(data)
    if len(data) < _PREFIX.size + _DIGEST:
        raise CorruptAccel(f"accel data is truncated: {len(data)} bytes is shorter than any header")
    magic, version, hlen = _PREFIX.unpack_from(data)
    if magic != MAGIC:
        raise CorruptAccel(f"not an adagrid accel: magic {magic!r}, expected {MAGIC!r}")
    if version != FORMAT_VERSION:
        raise CorruptAccel(
            f"accel format version {version}, this adagrid reads version {FORMAT_VERSION}: rebuild the accel"
        )
    body, digest = data[:-_DIGEST], data[-_DIGEST:]
    if hashlib.sha256(body).digest() != digest:
        raise CorruptAccel("accel checksum mismatch: the data is truncated or corrupt")
    data_start = _align(_PREFIX.size + hlen)
    if data_start > len(body):
        raise CorruptAccel(f"accel header length {hlen} runs past the data")
    try:
        header = json.loads(body[_PREFIX.size:_PREFIX.size + hlen].decode())
        fields = {f["name"]: f for f in header["fields"]}
        kind, params, scene_hash = str(header["kind"]), dict(header["params"]), str(header["scene_hash"])
        n_prims, stats = int(header["n_prims"]), dict(header["stats"])
    except (ValueError, KeyError, TypeError) as err:
        raise CorruptAccel(f"accel header is not valid: {err}") from None
    if sorted(fields) != sorted(AccelArrays._fields):
        raise CorruptAccel(f"accel fields {sorted(fields)} are not this version's {sorted(AccelArrays._fields)}")
    payload = memoryview(body)[data_start:]
    arrays = {}
    for name in AccelArrays._fields:
        f = fields[name]
        dtype = FIELD_DTYPES[name].newbyteorder("<")
        try:
            if f["dtype"] != dtype.str:
                raise ValueError
            shape = tuple(int(s) for s in f["shape"])
            offset, nbytes = int(f["offset"]), int(f["nbytes"])
        except (KeyError, TypeError, ValueError):
            raise CorruptAccel(f"accel field {name!r} has a bad entry {f!r} (its dtype must be {dtype.str})") from None
        if min(shape, default=0) < 0 or nbytes != int(np.prod(shape)) * dtype.itemsize or offset < 0 or offset + nbytes > len(payload):
            raise CorruptAccel(f"accel field {name!r} ({shape}, {nbytes} bytes at {offset}) does not fit the data")
        arrays[name] = np.frombuffer(payload[offset:offset + nbytes], dtype=dtype).reshape(shape).copy()
    accel = AccelArrays(**arrays)
    _check(accel, n_prims)
    return Accel(kind, params, accel, scene_hash, n_prims, stats)


def _check(accel: AccelArrays, n_prims: int) -> None:
    """The accel's invariants, so that no kernel indexes out of bounds."""
    if accel.kind.shape != (1,) or int(accel.kind[0]) not in (KIND_BRUTE, KIND_GRID, KIND_BVH):
        raise CorruptAccel(f"accel kind code {accel.kind.tolist()} is unknown")
    shapes = {
        "grid_box": (6,), "grid_res": (3,), "grid_cell": (6,), "slot_tri": (3, 3), "node_box": (6,), "node_info": (3,),
    }
    for name, rest in shapes.items():
        a = getattr(accel, name)
        if a.ndim != 1 + len(rest) or a.shape[1:] != rest:
            raise CorruptAccel(f"accel field {name!r} has shape {a.shape}, expected {('k', *rest)}".replace("'", ""))
    for name in ("grid_cell0", "grid_level", "cell_start", "cell_bits", "items", "slot_prim", "prim_slot", "node_prims"):
        if getattr(accel, name).ndim != 1:
            raise CorruptAccel(f"accel field {name!r} must be one-dimensional")
    kind = int(accel.kind[0])
    try:
        if kind == KIND_GRID:
            check_grid_accel(accel, n_prims)
        elif kind == KIND_BVH:
            _check_bvh(accel, n_prims)
    except ValueError as err:
        raise CorruptAccel(f"accel arrays are inconsistent: {err}") from None


def _check_bvh(accel: AccelArrays, n_prims: int) -> None:
    info, prims = accel.node_info, accel.node_prims
    N = len(info)
    if len(accel.node_box) != N or N == 0 and n_prims > 0:
        raise ValueError("node_box and node_info must have one row per node")
    if len(prims) and (prims.min() < 0 or prims.max() >= n_prims):
        raise ValueError("node_prims index past the primitives")
    inner = info[:, 0] < 0
    index = np.arange(N)
    if np.any(inner & ((info[:, 1] <= index + 1) | (info[:, 1] >= N))):
        raise ValueError("an inner node's children must follow it (depth-first order) inside node_info")
    leaf = ~inner
    if np.any(leaf & ((info[:, 1] < 0) | (info[:, 0] + info[:, 1] > len(prims)))):
        raise ValueError("a leaf's primitive range runs past node_prims")
