"""The RQ job functions: ``trace_tiles`` and ``stitch``.

The service enqueues them by dotted path (``worker.tasks.trace_tiles``) with
JSON arguments (RQ's JSONSerializer; nothing pickled in Redis).  A job's only
argument is the render's job spec key; the spec (worker.protocol.RenderSpec,
written once by the service, checked for its version on read) holds every
Redis key name the job touches (``spec["keys"]``) and the render's camera,
options and accel.  This package derives no key names; what it shares with
the service -- statuses, the status script, key layout, spec, job options,
tile encoding, camera and metrics fields -- is worker.protocol, the one
module of worker the service imports.

A tile result is the hash ``keys["tile"] + str(i)``: ``rgb`` float32
little-endian C-order (h, w, 3) bytes, ``stats`` JSON, ``rect`` "x0,y0,x1,y1"
(worker.protocol.encode_tile).

Jobs run in the worker process itself (``adagrid worker`` uses RQ's
SimpleWorker), so the process-wide state below -- parsed specs and scenes,
and the in-memory accel LRU -- stays warm from job to job.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
from rq import Queue, Retry, get_current_job
from rq.serializers import JSONSerializer

from core import AdagridError, Cancelled
from worker.lease import LeaseKeeper
from worker.protocol import (LIVE, LRU, STITCH_FUNC, TERMINAL, TRACE_FUNC, TRANSITION_LUA, SpecError, Status,
                             build_fields, camera_from_dict, decode_tile, encode_tile, job_options, job_ttl_s,
                             render_field, spec_from_json, tile_fields, transition_args)
from worker.accels import fetch_or_build, record_owner

log = logging.getLogger("adagrid.worker")

#: One round trip per batch of tiles (BATCH_LUA, atomic): store the results of
#: the tiles just traced, count them done, and claim the next batch.
#:
#: KEYS: 1 render state hash, 2 todo, 3 running, 4 done, 5 the metrics hash (only
#: with metric arguments).
#: ARGV: 1 lease prefix, 2 tile prefix, 3 worker name, 4 lease ms, 5 result ttl s,
#: 6 now (epoch s), 7 tiles of the render, 8 tiles to claim, 9 "1" when the
#: accel is ready (a queued/building render becomes "tracing"), 10 summed
#: trace seconds of the results, 11 k, then k metric arguments (field,
#: increment pairs added to KEYS[5] with the results: ``_tile_metrics``), then
#: 4 per result: index, rect "x0,y0,x1,y1", rgb bytes, stats JSON.
#: Returns {tiles done, status, 1 if these results completed the set, claimed
#: index, ...}; {-1, ""} when the render has expired.  A claimed tile moves
#: from todo to running and gets this worker's lease (PX lease ms), so a tile is
#: always in exactly one of todo, running (leased) or done; only a queued,
#: building or tracing render gives out tiles, so a cancel stops every worker
#: at its next batch.
BATCH_LUA = """
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return {-1, ''} end
local k = tonumber(ARGV[11])
local n, added = (#ARGV - 11 - k) / 4, 0
if n > 0 then
  local idx, leases = {}, {}
  for r = 0, n - 1 do
    local b = 12 + k + 4 * r
    local key = ARGV[2] .. ARGV[b]
    redis.call('HSET', key, 'rect', ARGV[b + 1], 'rgb', ARGV[b + 2], 'stats', ARGV[b + 3], 'by', ARGV[3])
    redis.call('EXPIRE', key, ARGV[5])
    idx[r + 1] = ARGV[b]
    leases[r + 1] = ARGV[1] .. ARGV[b]
  end
  added = redis.call('SADD', KEYS[4], unpack(idx))
  redis.call('EXPIRE', KEYS[4], ARGV[5])
  redis.call('SREM', KEYS[3], unpack(idx))
  redis.call('DEL', unpack(leases))
  redis.call('HINCRBYFLOAT', KEYS[1], 'trace_s', ARGV[10])
  redis.call('HSET', KEYS[1], 'last_progress', ARGV[6])
  for j = 12, 11 + k, 2 do redis.call('HINCRBYFLOAT', KEYS[5], ARGV[j], ARGV[j + 1]) end
end
local done = redis.call('SCARD', KEYS[4])
if ARGV[9] == '1' and (status == 'queued' or status == 'building') then
  redis.call('HSET', KEYS[1], 'status', 'tracing')
  status = 'tracing'
end
local out = {done, status, (added > 0 and done == tonumber(ARGV[7])) and 1 or 0}
if status == 'queued' or status == 'building' or status == 'tracing' then
  for i = 1, tonumber(ARGV[8]) do
    local t = redis.call('LPOP', KEYS[2])
    if not t then break end
    redis.call('SADD', KEYS[3], t)
    redis.call('SET', ARGV[1] .. t, ARGV[3], 'PX', ARGV[4])
    out[#out + 1] = t
  end
  if #out > 3 then
    redis.call('EXPIRE', KEYS[3], ARGV[5])
    redis.call('HSETNX', KEYS[1], 'first_start', ARGV[6])
  end
end
return out
"""

#: Set on a warm shutdown (the worker's first SIGTERM or SIGINT): a tracing
#: slot stores the batch it traces, hands the tiles it claimed ahead back to
#: the render's todo list and claims no more, so the worker exits within a
#: batch's time (about ``batch_s``, or one long tile) and another worker takes over.
STOPPING = threading.Event()

_PIPELINE_TILES = 256  #: tile results read per round trip when stitching
MAX_BATCH = 64  #: most tiles one batch claims (bounds one BATCH_LUA call's arguments)
DEFAULT_BATCH_S = 0.02  #: trace time a batch aims at when the spec has no ``batch_s`` (Settings.tile_batch_s)


def warm_up() -> float:
    """Compile (or load from numba's cache) the render kernel and the builders
    of the default kind and the regular grid; seconds taken."""
    from core import DEFAULT_KIND, warm_up as warm_render

    return sum(warm_render(kind) for kind in dict.fromkeys((DEFAULT_KIND, "regular")))


class WorkerState:
    """What a warm worker keeps between jobs."""

    def __init__(self, accel_bytes: int):
        self.specs = LRU(64)  # spec key -> RenderSpec
        self.scenes = LRU(4)  # scene id -> Scene
        self.accels = LRU(accel_bytes, lambda s: s.nbytes)
        # Mean trace seconds per tile of the last slot, per accel and tile size,
        # so the next render of the scene starts with full batches.
        self.tile_s = LRU(256)
        self.leases = LeaseKeeper()
        # Batch results are written (and the next batch claimed) by this thread
        # while the next batch traces (the kernels release the GIL).
        self.writer = ThreadPoolExecutor(1, thread_name_prefix="adagrid-result")
        self._tracers: ThreadPoolExecutor | None = None
        self.trace_threads = 1  #: threads of the tracing pool, once made

    def tracers(self) -> ThreadPoolExecutor:
        """The pool a batch's tiles trace on: as many threads as numba has in
        the thread that first asks (``adagrid worker --threads``, default every
        core), each tracing whole tiles on one numba thread, so the tiles of a
        batch go to whichever thread is free and no more cores are busy than
        asked for.  One tile at a time on every thread measured 1.2x on 2
        cores with 64-pixel tiles (each tile's parallel region woke the second
        thread for about as long as the tile took)."""
        if self._tracers is None:
            import numba

            self.trace_threads = numba.get_num_threads()
            self._tracers = ThreadPoolExecutor(self.trace_threads, thread_name_prefix="adagrid-trace",
                                               initializer=numba.set_num_threads, initargs=(1,))
        return self._tracers

    def spec(self, redis, spec_key: str) -> dict | None:
        """The render's spec, None once it expired; SpecError when it is of
        another version (worker.protocol.spec_from_json)."""
        spec = self.specs.get(spec_key)
        if spec is None:
            raw = redis.get(spec_key)
            if raw is None:
                return None
            spec = spec_from_json(raw)
            self.specs.put(spec_key, spec)
        return spec

    def scene(self, redis, spec: dict):
        from core import ACCEPTED, load_scene_bytes

        scene = self.scenes.get(spec["scene_id"])
        if scene is None:
            data, filename = redis.hmget(spec["scene_key"], "data", "filename")
            if data is None:
                raise AdagridError(f"scene {spec['scene_id']} is no longer stored: upload it again")
            scene = load_scene_bytes(data, filename.decode(), limits=ACCEPTED)  # the upload passed its limits
            self.scenes.put(spec["scene_id"], scene)
        return scene


STATE = WorkerState(int(os.environ.get("ADAGRID_WORKER_CACHE_BYTES", 2 * 2**30)))


def _redis():
    return get_current_job().connection


def _worker_name() -> str:
    job = get_current_job()
    return (job.worker_name if job is not None else None) or f"pid-{os.getpid()}"


def _transition(redis, state_key: str, new: str, allowed, client=None, fields=None) -> bool:
    script = redis.register_script(TRANSITION_LUA)
    return bool(script(keys=[state_key], args=transition_args(new, allowed, fields), client=client))


def _fail(redis, spec: dict, reason: str) -> None:
    keys = spec["keys"]
    if _transition(redis, keys["state"], Status.FAILED, LIVE, fields={"error": reason, "finished": time.time()}):
        _count(redis, spec, {render_field(Status.FAILED): 1})
    redis.srem(keys["active"], spec["render_id"])


def _start_job(redis, spec_key: str) -> tuple[dict | None, dict | None]:
    """``(spec, None)`` for a job that starts, its RQ record given a time to
    live; ``(None, what the job returns)`` when the render expired or its
    spec is another version's (``_refuse``)."""
    try:
        spec = STATE.spec(redis, spec_key)
    except SpecError as err:
        return None, _refuse(redis, err)
    if spec is None:
        return None, {"skipped": "the render expired"}
    _own_record(redis, spec)
    return spec, None


def _refuse(redis, err: SpecError) -> dict:
    """A job whose spec this worker cannot read (another version) fails its
    render saying why, when the spec names the render's keys where this
    worker looks for them; the job itself ends (a retry cannot help)."""
    log.error("%s", err)
    try:
        _fail(redis, err.spec, str(err))
    except (KeyError, TypeError, AttributeError):
        log.error("the render of that spec cannot be marked failed: its keys are not where this worker looks")
    return {"failed": str(err)}


# -- metrics: the fields of the service's metrics hash (names: worker.protocol) ----
def _count(client, spec: dict, fields: dict) -> None:
    """Add ``fields`` to the metrics hash on ``client`` (a pipeline, or Redis);
    nothing for a spec without ``metrics`` (counting is the service's choice)."""
    if "metrics" in spec:
        for field, inc in fields.items():
            client.hincrbyfloat(spec["keys"]["metrics"], field, inc)


def _tile_metrics(spec: dict, results: list) -> list:
    """BATCH_LUA's metric arguments for ``results``: tiles, rays (the stats'
    ``rays.total``), and their trace seconds' sum and buckets (the spec's bounds)."""
    if "metrics" not in spec or not results:
        return []
    fields = tile_fields([seconds for *_, seconds in results],
                         sum(int(stats["rays"]["total"]) for _, _, _, stats, _ in results),
                         spec["metrics"]["tile_buckets"])
    return [x for pair in fields.items() for x in pair]


def _build_metrics(spec: dict, seconds: float) -> dict:
    return build_fields(seconds, spec["metrics"]["build_buckets"]) if "metrics" in spec else {}


def _own_record(redis, spec: dict) -> None:
    """Give the running job's RQ record a time to live (worker.protocol.job_ttl_s)."""
    job = get_current_job()
    if job is not None:
        redis.expire(job.key, job_ttl_s(spec))


def _final_attempt() -> bool:
    job = get_current_job()
    return job is None or not job.retries_left


def _enqueue(redis, spec: dict, unit: str, func: str, args: list) -> None:
    """Enqueue one of our own jobs with the options the service gives its jobs."""
    queue = Queue(spec["queue"], connection=redis, serializer=JSONSerializer)
    queue.enqueue_call(func, args=args, **job_options(spec, unit, Retry))


def _start_units(redis, spec: dict, units: list[str]) -> None:
    """List ``units`` as running, each under a fresh lease, atomically."""
    keys = spec["keys"]
    name, px = _worker_name(), max(1, int(spec["lease_s"] * 1000))
    pipe = redis.pipeline(transaction=True)
    pipe.sadd(keys["running"], *units)
    pipe.expire(keys["running"], int(spec["result_ttl_s"]))
    for unit in units:
        pipe.set(f"{keys['lease']}{unit}", name, px=px)
    pipe.hsetnx(keys["state"], "first_start", time.time())
    pipe.execute()


def _end_units(pipe, spec: dict, units: list[str]) -> None:
    keys = spec["keys"]
    if units:
        pipe.srem(keys["running"], *units)
        pipe.delete(*(f"{keys['lease']}{u}" for u in units))


def _end_units_now(redis, spec: dict, units: list[str]) -> None:
    pipe = redis.pipeline(transaction=True)
    _end_units(pipe, spec, units)
    pipe.execute()


# -- jobs ------------------------------------------------------------------------
def batch_size(traced_s: float, traced_n: int, target_s: float) -> int:
    """Tiles to claim next: as many as trace in about ``target_s`` at the mean
    trace time of the tiles this slot has traced so far (1 before the first),
    between 1 and MAX_BATCH.  Long tiles go one at a time, so a render of slow
    tiles still spreads over every worker; short tiles share a round trip."""
    if traced_n == 0:
        return 1
    if traced_s <= 0:
        return MAX_BATCH
    return max(1, min(MAX_BATCH, int(target_s * traced_n / traced_s)))


class TileResult(NamedTuple):
    """One traced tile, as a batch stores it."""

    index: int
    rect: tuple  #: (x0, y0, x1, y1)
    rgb: np.ndarray  #: float32 (y1 - y0, x1 - x0, 3)
    stats: dict  #: core.render.stats
    seconds: float  #: its trace time


class Batch(NamedTuple):
    """What one BATCH_LUA round trip answers."""

    done: int  #: tiles of the render done
    status: str | None  #: the render's status; None once the render expired
    completed: bool  #: the results stored completed the set: the stitch is this slot's to enqueue
    claimed: list[int]  #: the tiles claimed for this slot


def _batch(script, spec: dict, name: str, results: list, claim: int, ready: bool) -> Batch:
    """Run BATCH_LUA: store ``results`` (TileResult) and claim ``claim`` tiles,
    in one round trip.  The claimed tiles' leases are renewed from here on,
    the stored tiles' no longer."""
    keys = spec["keys"]
    args = [keys["lease"], keys["tile"], name, max(1, int(spec["lease_s"] * 1000)), int(spec["result_ttl_s"]),
            time.time(), int(spec["tiles"]), int(claim), "1" if ready else "0", sum(r[4] for r in results)]
    counts = _tile_metrics(spec, results)
    args += [len(counts), *counts]
    for index, rect, rgb, stats, _ in results:
        args += [index, *encode_tile(rect, rgb), json.dumps(stats)]
    names = [keys["state"], keys["todo"], keys["running"], keys["done"]] + ([keys["metrics"]] if counts else [])
    out = script(keys=names, args=args)
    for index, *_ in results:
        STATE.leases.release(f"{keys['lease']}{index}")
    claimed = [int(t) for t in out[3:]]
    for t in claimed:
        STATE.leases.hold_forever(script.registered_client, f"{keys['lease']}{t}", spec["lease_s"])
    if int(out[0]) < 0:
        return Batch(0, None, False, [])
    return Batch(int(out[0]), out[1].decode(), bool(out[2]), claimed)


class _Slot:
    """One tracing slot of a render (``trace_tiles``), step by step:
    ``claim_first`` the first batch, ``prepare`` the scene and accel,
    ``run`` batch after batch (``step``), ``give_back`` what an error leaves
    claimed, ``close``.

    A slot holds the batch it traces (``current``) and the write of the
    previous batch's results, which also claims the next batch (``ahead``, a
    future on the worker's result thread)."""

    def __init__(self, redis, spec: dict):
        self.redis, self.spec = redis, spec
        self.keys = spec["keys"]
        self.name = _worker_name()
        self.script = redis.register_script(BATCH_LUA)
        self.pool = STATE.tracers()
        # A batch's tiles trace on the pool's threads at once: about batch_s of
        # wall time is batch_s of trace time on each.
        self.target_s = float(spec.get("batch_s", DEFAULT_BATCH_S)) * STATE.trace_threads
        self.seen = f"{self.keys['accel']}:{spec['tile_size']}"  #: STATE.tile_s's key
        self.traced: list[int] = []
        self.traced_s = 0.0
        self.status: str | None = None  #: the render's, as the last batch write read it
        self.current: list[int] = []
        self.ahead = None
        self.stitch_now = False
        self._first = 1

    def claim_first(self) -> str | None:
        """Claim the first batch (sized from the tile time this worker measured on
        the same accel and tile size, else 1 tile); why the slot has nothing
        to do, or None."""
        mean = STATE.tile_s.get(self.seen)
        self._first = batch_size(mean or 0.0, 0 if mean is None else 1, self.target_s)
        first = _batch(self.script, self.spec, self.name, [], self._first, False)
        self.status, self.current = first.status, first.claimed
        if first.status is None or first.status in TERMINAL:
            return "render finished"
        return None if first.claimed else "no tiles left"

    def prepare(self) -> None:
        """The scene and accel (this worker's memory, else Redis, else built
        once under the lock), camera, options and tiles; then the first
        look-ahead claim, which also moves the render to "tracing"."""
        from core import RenderOptions, render_tile, tile_rects

        self._render_tile = render_tile
        redis, spec, keys = self.redis, self.spec, self.keys
        self.scene = STATE.scene(redis, spec)
        self.accel, built, _ = fetch_or_build(
            redis, spec, self.scene, STATE.accels, STATE.leases,
            on_build=lambda: _transition(redis, keys["state"], Status.BUILDING, (Status.QUEUED,)),
            live=LIVE,  # a cancel (or a failure elsewhere) stops the build: nothing stored
            stopping=STOPPING,  # and so does a warm shutdown (SIGTERM): another worker builds
            on_store=lambda pipe, seconds: (record_owner(redis, spec, seconds, client=pipe),
                                            _count(pipe, spec, _build_metrics(spec, seconds))),
        )
        if not built:  # a build recorded its render's cache facts as it stored the accel
            record_owner(redis, spec)
        self.camera, self.options = camera_from_dict(spec["camera"]), RenderOptions.from_dict(spec["options"])
        self.rects = tile_rects(int(spec["width"]), int(spec["height"]), int(spec["tile_size"]))
        self.ahead = STATE.writer.submit(_batch, self.script, spec, self.name, [], self._first, True)

    def trace_one(self, index: int, ahead=None) -> TileResult | None:
        """Tile ``index``; None when the write ``ahead`` reports the render
        cancelled or failed meanwhile (trace no more of this batch)."""
        if _stopped(ahead):
            return None
        x0, y0, x1, y1 = self.rects[index]
        t0 = time.perf_counter()
        rgb, stats = self._render_tile(self.scene, self.accel, self.camera, x0, y0, x1, y1, self.options)
        return TileResult(index, self.rects[index], rgb, stats, time.perf_counter() - t0)

    def run(self) -> None:
        while self.current or self.ahead is not None:
            self.step()

    def step(self) -> None:
        """Trace the current batch while the previous one's write runs; then
        write this one's results (claiming the next batch) on the result thread."""
        redis, spec, current, ahead = self.redis, self.spec, self.current, self.ahead
        if STATE.trace_threads == 1:  # no hand-over to a pool thread per tile (~0.1 ms)
            done = [self.trace_one(i, ahead) for i in current]
        else:
            done = [f.result() for f in [self.pool.submit(self.trace_one, i, ahead) for i in current]]
        results = [r for r in done if r is not None]
        for r in results:
            self.traced.append(r.index)
            self.traced_s += r.seconds
        untraced, nxt = [i for i, r in zip(current, done) if r is None], []
        if ahead is not None:  # the previous batch's write: done while this batch traced
            written = ahead.result()
            self.ahead = None
            self.status, nxt = written.status, written.claimed
            self.stitch_now |= written.completed
        if untraced:
            _end_units_now(redis, spec, [str(t) for t in untraced])
        if results:
            live = self.status in LIVE and not STOPPING.is_set()
            claim = batch_size(self.traced_s, len(self.traced), self.target_s) if live else 0
            self.ahead = STATE.writer.submit(_batch, self.script, spec, self.name, results, claim, True)
        if STOPPING.is_set() and nxt:  # a warm shutdown: the claimed-ahead batch goes back
            _settle(self.ahead)  # (once the results in flight are stored: only unstored tiles go back)
            _abandon(redis, spec, nxt)
            nxt = []
        self.current = nxt

    def give_back(self) -> None:
        """After an error: wait for the write in flight, then give the claimed,
        unstored tiles back to ``todo``."""
        _settle(self.ahead)
        _abandon(self.redis, self.spec, self.current)

    def close(self) -> None:
        STATE.leases.release_prefix(self.keys["lease"])
        if self.traced:
            STATE.tile_s.put(self.seen, self.traced_s / len(self.traced))


def trace_tiles(spec_key: str) -> dict:
    """A tracing slot of a render: claim tiles from its ``todo`` list in
    batches, trace them, store their results, until the list is empty.

    One BATCH_LUA round trip per batch stores the batch's results (tile
    hashes, ``done``, progress, trace time, leases dropped) and claims the
    next batch.  It runs on the result thread while the next batch traces
    (the kernels release the GIL), so a slot holds the batch it traces plus
    the one claimed ahead, each tile under its own lease.  Batches are sized
    by ``batch_size`` to about ``spec["batch_s"]`` of trace time (the first
    ones from the tile time this worker measured on the same accel and
    tile size, else 1 tile), so progress and cancellation are seen every
    batch.  The worker whose batch completes the set enqueues the stitch."""
    redis = _redis()
    spec, ended = _start_job(redis, spec_key)
    if spec is None:
        return ended
    slot = _Slot(redis, spec)
    skipped = slot.claim_first()
    if skipped:
        return {"skipped": skipped}
    try:
        slot.prepare()
        slot.run()
    except BaseException as err:
        slot.give_back()
        outcome = _slot_stopped(redis, spec, err)
        if outcome is None:
            raise
        return outcome
    finally:
        slot.close()
    if slot.stitch_now:
        _enqueue(redis, spec, "stitch", STITCH_FUNC, [spec_key])
    return {"tiles": slot.traced}


def _slot_stopped(redis, spec: dict, err: BaseException) -> dict | None:
    """What a slot stopped by ``err`` returns, its claimed tiles given back:
    the render no longer wanting the accel (Cancelled) is a stop, not a
    failure; the user's input (AdagridError) fails the render, as retrying
    cannot help; anything else fails it on the job's last attempt and is
    raised again (None) for RQ to retry."""
    if isinstance(err, Cancelled):
        log.info("render %s: %s", spec["render_id"], err)
        return {"skipped": str(err)}
    if isinstance(err, AdagridError):
        _fail(redis, spec, str(err))
        return {"failed": str(err)}
    if _final_attempt() and not isinstance(err, (KeyboardInterrupt, SystemExit)):
        _fail(redis, spec, f"tracing failed on its last attempt: {type(err).__name__}: {err}")
    return None


def _stopped(future) -> bool:
    """A finished batch write reports the render cancelled, failed or expired."""
    if future is None or not future.done() or future.exception() is not None:
        return False
    return future.result().status not in LIVE


def _settle(future) -> None:
    """Wait for a batch write in flight (its claims must be known before they
    are given back); its own failure changes nothing."""
    if future is not None:
        try:
            future.result()
        except BaseException:
            pass


def _abandon(redis, spec: dict, tiles) -> None:
    """Give claimed but unstored tiles back to ``todo`` (on an error, so a
    retry finds them): ``tiles`` and every running tile leased by this worker."""
    keys = spec["keys"]
    running = [u for u in redis.smembers(keys["running"]) if u != b"stitch"]
    pipe = redis.pipeline(transaction=False)
    for u in running:
        pipe.get(f"{keys['lease']}{u.decode()}")
    me = _worker_name().encode()
    mine = [int(u) for u, holder in zip(running, pipe.execute()) if holder == me]
    tiles = sorted(set(tiles) | set(mine))
    if tiles:
        pipe = redis.pipeline(transaction=True)
        pipe.lpush(keys["todo"], *tiles)
        _end_units(pipe, spec, [str(t) for t in tiles])
        pipe.execute()


class _StoredTiles:
    """The stored results of a render's ``n`` tiles, read ``_PIPELINE_TILES``
    per round trip.  Iterating yields ``(rect, rgb)`` for stitch_tiles while
    it sums the tiles' statistics (``stats``, in tile order), counts tiles per
    worker (``by``) and notes the tiles without a result (``missing``)."""

    def __init__(self, redis, keys: dict, n: int):
        self.redis, self.keys, self.n = redis, keys, n
        self.stats, self.missing, self.by = None, [], {}

    def __iter__(self):
        from core import merge_stats

        for start in range(0, self.n, _PIPELINE_TILES):
            pipe = self.redis.pipeline(transaction=False)
            for i in range(start, min(self.n, start + _PIPELINE_TILES)):
                pipe.hmget(f"{self.keys['tile']}{i}", "rect", "rgb", "stats", "by")
            for i, (rect, rgb, tile_stats, who) in enumerate(pipe.execute(), start):
                if rect is None or rgb is None or tile_stats is None:
                    self.missing.append(i)
                    continue
                who = who.decode() if who else "?"
                self.by[who] = self.by.get(who, 0) + 1
                tile_stats = json.loads(tile_stats)
                self.stats = tile_stats if self.stats is None else merge_stats(self.stats, tile_stats)
                yield decode_tile(rect, rgb)


def stitch(spec_key: str) -> dict:
    """Assemble the PNG and the summed statistics once every tile has a result.

    A tile whose result is missing (expired, evicted) is marked not done and
    enqueued again; its completion enqueues the stitch anew."""
    from core import png_bytes, stitch_tiles

    redis = _redis()
    spec, ended = _start_job(redis, spec_key)
    if spec is None:
        return ended
    keys, rid = spec["keys"], spec["render_id"]
    if not _transition(redis, keys["state"], Status.STITCHING,
                       (Status.TRACING, Status.QUEUED, Status.BUILDING, Status.STITCHING)):
        return {"skipped": "render finished"}
    _start_units(redis, spec, ["stitch"])
    try:
        with STATE.leases.hold(redis, f"{keys['lease']}stitch", spec["lease_s"]):
            t0 = time.perf_counter()
            n = int(spec["tiles"])
            stored = _StoredTiles(redis, keys, n)
            image = stitch_tiles(int(spec["width"]), int(spec["height"]), stored)
            missing = stored.missing
            if missing:
                log.warning("render %s: tiles %s have no result; re-running them", rid, missing[:16])
                redis.srem(keys["done"], *missing)
                _transition(redis, keys["state"], Status.TRACING, (Status.STITCHING,))
                redis.rpush(keys["todo"], *missing)
                _enqueue(redis, spec, "slot", TRACE_FUNC, [spec_key])
                _end_units_now(redis, spec, ["stitch"])
                return {"missing": missing}
            png = png_bytes(image)
            stitch_s = time.perf_counter() - t0
            ttl = int(spec["result_ttl_s"])
            pipe = redis.pipeline(transaction=True)
            pipe.set(keys["png"], png, ex=ttl)
            pipe.hset(keys["state"], mapping={"stats": json.dumps(stored.stats), "workers": json.dumps(stored.by),
                                              "stitch_s": stitch_s, "finished": time.time()})
            _transition(redis, keys["state"], Status.DONE, (Status.STITCHING,), client=pipe)
            for start in range(0, n, 1000):
                pipe.delete(*(f"{keys['tile']}{i}" for i in range(start, min(n, start + 1000))))
            pipe.srem(keys["active"], rid)
            _end_units(pipe, spec, ["stitch"])
            if pipe.execute()[2]:  # this stitch made it done (not a cancel meanwhile, nor a twin stitch)
                _count(redis, spec, {render_field(Status.DONE): 1})
    except BaseException as err:
        _end_units_now(redis, spec, ["stitch"])
        if _final_attempt() and not isinstance(err, (KeyboardInterrupt, SystemExit)):
            _fail(redis, spec, f"stitching failed on its last attempt: {type(err).__name__}: {err}")
        raise
    return {"stitched": n, "stitch_s": stitch_s}
