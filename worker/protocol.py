"""The job protocol: what the service and its workers must agree on, in one
module both import (as RQ shares ``JobStatus`` between its sides).

The service may import this module and nothing else of ``worker``; it
imports nothing of the service, RQ, Redis or FastAPI (a test proves both),
and core only inside the functions that build core objects.  It holds:

- ``Status``, ``LIVE`` and ``TERMINAL``: a render's statuses;
- ``TRANSITION_LUA``: the one atomic status change both sides run;
- ``RedisKeys``: every Redis key name (the layout below).  The service
  derives them; a worker never does: every name it needs travels in the
  render's job spec (``spec["keys"]``);
- ``RenderSpec``: the job spec, versioned (``SPEC_VERSION``) and checked on
  read (``spec_from_json``);
- the job options (``job_options``: id, timeout, time to live, retries) and
  the dotted paths the service enqueues (``TRACE_FUNC``, ``STITCH_FUNC``);
- a tile result's encoding in its hash (``encode_tile``, ``decode_tile``);
- the camera conversion between the API's ``from`` and core's ``eye``;
- the field names of the metrics hash (``render_field``, ``tile_fields``, ...);
- ``LRU``, the one least-recently-used cache of both sides.

Redis key layout (``P`` = ``Settings.key_prefix``, default ``adagrid:``):

- ``P scene:{sid}``             hash: ``data`` (the uploaded bytes), ``filename`` (the first upload's:
  it tells the format), ``meta:{owner}`` (JSON ScenePublic of that owner's upload: its file name; a
  scene is visible to the owners that uploaded it) and ``until:{owner}`` (epoch s: that owner's
  upload expires ``scene_ttl_s`` after the owner's last upload or render request of it, whatever
  other owners do); the hash expires with its last owner's upload, or when its last owner deletes it
- ``P render:{rid}``            hash, the render state: ``owner scene_id status tiles_total width height
  tile_size accel camera`` (JSON), ``created first_start last_progress finished`` (epoch s),
  ``cache_hit`` ("1"/"0": the accel came from the cache or was built for this render; absent until
  known), ``owner_new`` ("1" when this render was its owner's first to have the accel) and
  ``accel_build_s`` (then: the seconds the accel's build took), ``build_s trace_s stitch_s``
  (float s), ``error``, ``stats`` and ``workers`` (JSON: worker name -> tiles).  What a client is told
  of the cache is ``service.store.render_public``'s to decide
- ``P render:{rid}:spec``       JSON job spec (``RenderSpec``), written once
- ``P render:{rid}:todo``       list of tile indices waiting for a worker (claimed by LPOP)
- ``P render:{rid}:done``       set of finished tile indices (SADD is idempotent: a tile run twice counts once)
- ``P render:{rid}:running``    set of units being run (tile index, or ``stitch``), each with a lease
- ``P render:{rid}:lease:{u}``  a worker's lease on unit u (value: its name), expires ``lease_s`` after its last renewal
- ``P render:{rid}:attempts``   hash unit -> times the watchdog found it lost and ran it again
- ``P render:{rid}:tile:{i}``   hash: ``rgb`` float32 little-endian C-order (h, w, 3) bytes, ``stats`` JSON,
  ``rect`` "x0,y0,x1,y1", ``by`` the worker's name (``encode_tile``)
- ``P render:{rid}:png``        the stitched PNG
- ``P batch:{bid}``             JSON batch record (owner, scene_id, renders: the frames' render ids, fps,
  created); expires ``result_ttl_s`` after it was last read
- ``P renders:active``          set of render ids the watchdog looks after
- ``P watchdog``                the lock of the one API process scanning at a time
- ``P metrics``                 hash of the operator counters (fields below, meaning in service.metrics),
  never expires
- ``P struct:{key}`` / ``P struct:{key}:lock``  the accel cache (service.cache.accel_key) and its build lock
- ``P struct:{key}:build_s``    seconds the accel's build took; ``P struct:{key}:owners`` set of the owners
  whose renders have had it (reset to the builder's when it is built).  Both expire with the accel
"""

from __future__ import annotations

import bisect
import json
import secrets
import threading
from collections import OrderedDict
from enum import StrEnum
from typing import NotRequired, TypedDict


# -- statuses ---------------------------------------------------------------------
class Status(StrEnum):
    """A render's status (field ``status`` of its state).  Members are strings,
    so they compare equal to, and are stored as, their values."""

    QUEUED = "queued"
    BUILDING = "building"  #: its accel is being built
    TRACING = "tracing"
    STITCHING = "stitching"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


#: Every status, in the order a render goes through them (the API's RenderStatus).
STATUSES = tuple(s.value for s in Status)
#: Statuses a render still works in: it may be cancelled or failed from these.
LIVE = (Status.QUEUED.value, Status.BUILDING.value, Status.TRACING.value, Status.STITCHING.value)
#: Statuses a render ends in.
TERMINAL = (Status.DONE.value, Status.FAILED.value, Status.CANCELLED.value)

#: Atomic status change: KEYS[1] render state hash; ARGV (``transition_args``):
#: the new status, the count k of statuses it may change from, those k, then
#: field / value pairs written with the status.  Returns 1 when it changed.
#: The fields go in the same step, so no reader sees a render ``failed``
#: without its ``error``.
TRANSITION_LUA = """
local cur = redis.call('HGET', KEYS[1], 'status')
local k = tonumber(ARGV[2])
for i = 3, 2 + k do
  if cur == ARGV[i] then
    redis.call('HSET', KEYS[1], 'status', ARGV[1])
    for j = 3 + k, #ARGV - 1, 2 do
      redis.call('HSET', KEYS[1], ARGV[j], ARGV[j + 1])
    end
    return 1
  end
end
return 0
"""


def transition_args(new: str, allowed, fields: dict | None = None) -> list:
    """ARGV of ``TRANSITION_LUA``: to ``new`` from any of ``allowed``, writing
    ``fields`` (name -> str, bytes or number) with it."""
    allowed = list(allowed)
    args = [new, len(allowed), *allowed]
    for name, value in (fields or {}).items():
        args += [name, value]
    return args


# -- key names --------------------------------------------------------------------
class RenderKeys(TypedDict):
    """Every key one render's jobs touch (the spec's ``keys``).  ``lease`` and
    ``tile`` are prefixes: the unit or tile index is appended."""

    state: str
    spec: str
    todo: str
    done: str
    running: str
    lease: str
    attempts: str
    tile: str
    png: str
    active: str
    metrics: str
    accel: str
    accel_lock: str
    accel_build_s: str
    accel_owners: str


class RedisKeys:
    """The key names of the layout in this module's docstring, under ``prefix``."""

    def __init__(self, prefix: str = "adagrid:"):
        self.prefix = prefix

    def scene(self, sid: str) -> str:
        return f"{self.prefix}scene:{sid}"

    def render(self, rid: str) -> dict[str, str]:
        """Every key of one render (RenderKeys less the accel's)."""
        base = f"{self.prefix}render:{rid}"
        return {
            "state": base,
            "spec": f"{base}:spec",
            "todo": f"{base}:todo",
            "done": f"{base}:done",
            "running": f"{base}:running",
            "lease": f"{base}:lease:",
            "attempts": f"{base}:attempts",
            "tile": f"{base}:tile:",
            "png": f"{base}:png",
            "active": self.active(),
            "metrics": self.metrics(),
        }

    def accel(self, key: str) -> dict[str, str]:
        """The keys of cached accel ``key`` (service.cache.accel_key)."""
        base = f"{self.prefix}struct:{key}"
        return {"accel": base, "accel_lock": f"{base}:lock", "accel_build_s": f"{base}:build_s",
                "accel_owners": f"{base}:owners"}

    def active(self) -> str:
        return f"{self.prefix}renders:active"

    def metrics(self) -> str:
        return f"{self.prefix}metrics"

    def batch(self, bid: str) -> str:
        return f"{self.prefix}batch:{bid}"

    def watchdog(self) -> str:
        return f"{self.prefix}watchdog"


# -- the job spec -------------------------------------------------------------------
#: The version of ``RenderSpec`` this code writes and reads.  Change it with
#: any change of the spec's fields or of their meaning.
SPEC_VERSION = 2


class RenderSpec(TypedDict):
    """The job spec of one render, written once by the service
    (service.queue.RQExecutor.submit) at ``keys["spec"]``; every job's only
    argument is its key, so a job stays small however many tiles a render has."""

    version: int  #: SPEC_VERSION
    render_id: str
    scene_id: str  #: the upload
    content_hash: str  #: its scene's: a stored accel must be of it
    scene_key: str  #: hash with the uploaded file ("data", "filename")
    camera: dict  #: core Camera fields (``camera_fields``)
    options: dict  #: RenderOptions.to_dict()
    kind: str
    params: dict  #: every build parameter of ``kind``
    width: int
    height: int
    tiles: int  #: count; tile i is core.render.tiles.tile_rects(width, height, tile_size)[i]
    tile_size: int
    keys: RenderKeys
    queue: str
    job_prefix: str  #: the start of every job id of the render (``job_id``)
    lease_s: float
    batch_s: float  #: trace time a batch of tiles aims at
    max_attempts: int
    result_ttl_s: int
    accel_ttl_s: int
    job_timeout_s: int
    #: the bucket bounds of the counters a worker adds to keys["metrics"]
    #: (service.metrics.spec_block); without it a worker counts nothing
    metrics: NotRequired[dict]


class SpecError(ValueError):
    """A job spec this code cannot read: another version, or fields missing.
    ``spec`` is what could be decoded (a dict, perhaps partial), so a worker
    can still fail the render it names."""

    def __init__(self, message: str, spec: dict | None = None):
        super().__init__(message)
        self.spec = spec if isinstance(spec, dict) else {}


_REQUIRED = tuple(k for k in RenderSpec.__annotations__ if k != "metrics")


def spec_to_json(spec: RenderSpec) -> str:
    return json.dumps(spec)


def spec_from_json(raw: str | bytes) -> RenderSpec:
    """The spec stored as ``raw``; SpecError when it is of another version
    than SPEC_VERSION or lacks fields."""
    spec = json.loads(raw)
    version = spec.get("version") if isinstance(spec, dict) else None
    if version != SPEC_VERSION:
        raise SpecError(f"the render's job spec is version {version}, and this worker reads version "
                        f"{SPEC_VERSION}: the API and the worker run different versions of adagrid; "
                        "upgrade one of them so that both are the same version, then render again", spec)
    missing = [k for k in _REQUIRED if k not in spec]
    if missing:
        raise SpecError(f"the render's job spec (version {version}) lacks {', '.join(missing)}: it was not "
                        "written by this version of the API; run the same adagrid version on both sides", spec)
    return spec


# -- jobs --------------------------------------------------------------------------
#: The job functions, enqueued by dotted path (the service never imports worker code).
TRACE_FUNC = "worker.tasks.trace_tiles"
STITCH_FUNC = "worker.tasks.stitch"


def job_id(spec: RenderSpec, unit: str) -> str:
    """``job_prefix + unit + "-" + suffix``, unit ``slot`` or ``stitch``, so the
    watchdog can tell what a queued job is (``job_unit``)."""
    return f"{spec['job_prefix']}{unit}-{secrets.token_hex(4)}"


def job_unit(job: str) -> tuple[str, str] | None:
    """``(render id, unit)`` of a ``job_id``; None for a job that is not one."""
    parts = job.split("-")
    return (parts[0], parts[1]) if len(parts) == 3 else None


def job_ttl_s(spec: RenderSpec) -> int:
    """Time to live of a job record: a job runs at most ``job_timeout_s``,
    and its record may stay ``result_ttl_s`` after that.  RQ persists a job's
    record when a worker starts it and expires it only when the job ends, so
    the record of a job whose worker was killed would live for ever without
    the EXPIRE a worker sets at the job's start (worker.tasks._own_record)."""
    return int(spec["job_timeout_s"]) + int(spec["result_ttl_s"])


def job_options(spec: RenderSpec, unit: str, retry) -> dict:
    """RQ's enqueue keyword arguments for job ``unit`` of the render of ``spec``.
    ``retry`` is ``rq.Retry`` (this module imports no RQ)."""
    attempts = int(spec["max_attempts"])
    return {
        "job_id": job_id(spec, unit),
        "timeout": int(spec["job_timeout_s"]),
        "result_ttl": 0,  # the result lives in our keys; finished jobs need not stay
        "failure_ttl": int(spec["result_ttl_s"]),
        "ttl": job_ttl_s(spec),  # a record never outlives its use
        "retry": retry(max=attempts - 1) if attempts > 1 else None,
        "description": f"adagrid render {spec['render_id']} {unit}",
    }


# -- tile results ------------------------------------------------------------------
def encode_tile(rect, rgb) -> tuple[str, bytes]:
    """A tile hash's ``rect`` and ``rgb`` fields for pixels ``rect`` (x0, y0,
    x1, y1) of ``rgb`` (h, w, 3)."""
    import numpy as np

    return "{},{},{},{}".format(*rect), np.ascontiguousarray(rgb, dtype="<f4").tobytes()


def decode_tile(rect: bytes, rgb: bytes) -> tuple[tuple[int, int, int, int], object]:
    """``(rect, rgb float32 (h, w, 3))`` of a tile hash's fields (a read-only view of ``rgb``)."""
    import numpy as np

    x0, y0, x1, y1 = (int(v) for v in rect.decode().split(","))
    return (x0, y0, x1, y1), np.frombuffer(rgb, "<f4").reshape(y1 - y0, x1 - x0, 3)


# -- the camera ----------------------------------------------------------------------
def camera_fields(camera: dict) -> dict:
    """core Camera's fields (``eye`` ...), typed, from a whole camera dict that
    names the eye ``eye`` (as core and the spec do) or ``from`` (as NFF and the API do)."""
    eye = camera["eye"] if "eye" in camera else camera["from"]
    return {"eye": tuple(eye), "at": tuple(camera["at"]), "up": tuple(camera["up"]),
            "angle": float(camera["angle"]), "hither": float(camera["hither"]), "width": int(camera["width"]),
            "height": int(camera["height"])}


def camera_public(camera: dict) -> dict:
    """The API's JSON camera (``from`` ...) of core Camera's fields."""
    return {"from": list(camera["eye"]), "at": list(camera["at"]), "up": list(camera["up"]),
            "angle": camera["angle"], "hither": camera["hither"], "width": camera["width"],
            "height": camera["height"]}


def camera_from_dict(camera: dict):
    """The core Camera of a camera dict (``camera_fields``)."""
    from core import Camera

    return Camera(**camera_fields(camera))


# -- the metrics hash's fields (what they count: service.metrics) ---------------------
TILES = "tiles"  #: tiles traced
RAYS = "rays"  #: their rays
BUILDS = "builds"  #: accel builds stored
TILE_S = "tile_s"  #: histogram of tile trace seconds
BUILD_S = "build_s"  #: histogram of build seconds


def render_field(status: str) -> str:
    """Renders that were submitted (``"submitted"``) or reached ``status``."""
    return f"renders:{status}"


def cache_field(result: str) -> str:
    """Renders whose accel came from the cache (``"hit"``) or not (``"miss"``)."""
    return f"cache:{result}"


def bucket_field(histogram: str, i: int) -> str:
    """Observations of ``histogram`` in bucket ``i`` (``bucket``)."""
    return f"{histogram}:{i}"


def sum_field(histogram: str) -> str:
    return f"{histogram}:sum"


def bucket(bounds, seconds: float) -> int:
    """Index of the bucket ``seconds`` falls in: the first bound >= it
    (Prometheus's ``le``); ``len(bounds)`` is +Inf."""
    return bisect.bisect_left(bounds, seconds)


def tile_fields(seconds, rays: int, bounds) -> dict:
    """The field increments of tiles traced in ``seconds`` (one per tile),
    with ``rays`` rays in all, over the bucket ``bounds``."""
    fields = {TILES: len(seconds), RAYS: int(rays), sum_field(TILE_S): float(sum(seconds))}
    for s in seconds:
        key = bucket_field(TILE_S, bucket(bounds, s))
        fields[key] = fields.get(key, 0) + 1
    return fields


def build_fields(seconds: float, bounds) -> dict:
    """The field increments of one accel build of ``seconds``."""
    return {BUILDS: 1, sum_field(BUILD_S): float(seconds), bucket_field(BUILD_S, bucket(bounds, seconds)): 1}


# -- the LRU --------------------------------------------------------------------------
class LRU:
    """Least recently used cache of at most ``capacity`` in all, each value
    counting ``size_of(value)`` (default 1: ``capacity`` entries); it always
    keeps the newest entry, even when that alone is over.  Thread-safe."""

    def __init__(self, capacity: int, size_of=lambda value: 1):
        self.capacity = int(capacity)
        self.size_of = size_of
        self._lock = threading.Lock()
        self._entries: OrderedDict = OrderedDict()

    def get(self, key):
        """The value of ``key`` (now the most recently used), or None."""
        with self._lock:
            value = self._entries.get(key)
            if value is not None:
                self._entries.move_to_end(key)
            return value

    def peek(self, key):
        """The value of ``key`` or None, leaving the order as it is."""
        with self._lock:
            return self._entries.get(key)

    def put(self, key, value) -> list[tuple]:
        """Keep ``value`` as the most recently used; returns the ``(key, value)``
        pairs dropped to stay within ``capacity``, oldest first."""
        with self._lock:
            self._entries[key] = value
            self._entries.move_to_end(key)
            total = sum(self.size_of(v) for v in self._entries.values())
            dropped = []
            while total > self.capacity and len(self._entries) > 1:
                old = self._entries.popitem(last=False)
                dropped.append(old)
                total -= self.size_of(old[1])
            return dropped

    def __contains__(self, key) -> bool:
        return key in self._entries

    def __len__(self) -> int:
        return len(self._entries)
