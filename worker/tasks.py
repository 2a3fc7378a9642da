"""The RQ job functions: ``trace_tiles`` and ``stitch``.

The service enqueues them by dotted path (``worker.tasks.trace_tiles``) with
JSON arguments (RQ's JSONSerializer; nothing pickled in Redis).  A job's only
argument is the render's job spec key; the spec, written once by the
service, holds every Redis key name the job touches (``spec["keys"]``) and
the render's camera, options and accel.  This package derives no key names:
the layout is the service's (documented in service/store.py and
service/queue.py), so the two packages share no code.

A tile result is the hash ``keys["tile"] + str(i)``: ``rgb`` float32
little-endian C-order (h, w, 3) bytes, ``stats`` JSON, ``rect`` "x0,y0,x1,y1".

Jobs run in the worker process itself (``adagrid worker`` uses RQ's
SimpleWorker), so the process-wide state below -- parsed specs and scenes,
and the in-memory structure LRU -- stays warm from job to job.
"""

from __future__ import annotations

import bisect
import json
import logging
import os
import secrets
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from rq import Queue, Retry, get_current_job
from rq.serializers import JSONSerializer

from core.errors import AdagridError, Cancelled
from worker.lease import LeaseKeeper
from worker.structures import ByteLRU, fetch_or_build, record_owner

log = logging.getLogger("adagrid.worker")

TERMINAL = ("done", "failed", "cancelled")
LIVE = ("queued", "building", "tracing", "stitching")

#: One round trip per batch of tiles (BATCH_LUA, atomic): store the results of
#: the tiles just traced, count them done, and claim the next batch.
#:
#: KEYS: 1 render state hash, 2 todo, 3 running, 4 done, 5 the metrics hash (only
#: with metric arguments).
#: ARGV: 1 lease prefix, 2 tile prefix, 3 worker name, 4 lease ms, 5 result ttl s,
#: 6 now (epoch s), 7 tiles of the render, 8 tiles to claim, 9 "1" when the
#: structure is ready (a queued/building render becomes "tracing"), 10 summed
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

#: Atomic status change, the same script as service.store.TRANSITION_LUA:
#: KEYS[1] render hash, ARGV[1] new status, ARGV[2:] statuses it may change from.
TRANSITION_LUA = """
local cur = redis.call('HGET', KEYS[1], 'status')
for i = 2, #ARGV do
  if cur == ARGV[i] then
    redis.call('HSET', KEYS[1], 'status', ARGV[1])
    return 1
  end
end
return 0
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
    from core.accel.structure import DEFAULT_KIND
    from core.render.tiles import warm_up as warm_render

    return sum(warm_render(kind) for kind in dict.fromkeys((DEFAULT_KIND, "regular")))


class WorkerState:
    """What a warm worker keeps between jobs."""

    def __init__(self, structure_bytes: int):
        self.specs = ByteLRU(64)  # spec key -> spec dict
        self.scenes = ByteLRU(4)  # scene id -> Scene
        self.structures = ByteLRU(structure_bytes, lambda s: s.nbytes)
        # Mean trace seconds per tile of the last slot, per structure and tile size,
        # so the next render of the scene starts with full batches.
        self.tile_s = ByteLRU(256)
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
        spec = self.specs.get(spec_key)
        if spec is None:
            raw = redis.get(spec_key)
            if raw is None:
                return None
            spec = json.loads(raw)
            self.specs.put(spec_key, spec)
        return spec

    def scene(self, redis, spec: dict):
        from core.scene.io import load_scene_bytes
        from core.scene.nff import ACCEPTED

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


def _transition(redis, state_key: str, new: str, allowed, client=None) -> bool:
    script = redis.register_script(TRANSITION_LUA)
    return bool(script(keys=[state_key], args=[new, *allowed], client=client))


def _fail(redis, spec: dict, reason: str) -> None:
    keys = spec["keys"]
    if _transition(redis, keys["state"], "failed", LIVE):
        pipe = redis.pipeline(transaction=True)
        pipe.hset(keys["state"], mapping={"error": reason, "finished": time.time()})
        _count(pipe, spec, {"renders:failed": 1})
        pipe.execute()
    redis.srem(keys["active"], spec["render_id"])


# -- metrics: the fields of the service's metrics hash (layout: service/metrics.py) --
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
    bounds = spec["metrics"]["tile_buckets"]
    fields = {"tiles": len(results), "rays": sum(int(r[3]["rays"]["total"]) for r in results),
              "tile_s:sum": sum(r[4] for r in results)}
    for *_, seconds in results:
        key = f"tile_s:{bisect.bisect_left(bounds, seconds)}"
        fields[key] = fields.get(key, 0) + 1
    return [x for pair in fields.items() for x in pair]


def _build_metrics(spec: dict, seconds: float) -> dict:
    if "metrics" not in spec:
        return {}
    return {"builds": 1, "build_s:sum": seconds,
            f"build_s:{bisect.bisect_left(spec['metrics']['build_buckets'], seconds)}": 1}


def job_ttl_s(spec: dict) -> int:
    """Time to live of a job record: a job runs at most ``job_timeout_s``,
    and its record may stay ``result_ttl_s`` after that.  RQ persists a job's
    record when a worker starts it and expires it only when the job ends, so
    the record of a job whose worker was killed would live for ever without
    the EXPIRE that ``_own_record`` sets at the job's start."""
    return int(spec["job_timeout_s"]) + int(spec["result_ttl_s"])


def _own_record(redis, spec: dict) -> None:
    """Give the running job's RQ record a time to live (see ``job_ttl_s``)."""
    job = get_current_job()
    if job is not None:
        redis.expire(job.key, job_ttl_s(spec))


def _final_attempt() -> bool:
    job = get_current_job()
    return job is None or not job.retries_left


def _enqueue(redis, spec: dict, unit: str, func: str, args: list) -> None:
    """Enqueue one of our own jobs with the options the service gives its jobs."""
    attempts = int(spec["max_attempts"])
    queue = Queue(spec["queue"], connection=redis, serializer=JSONSerializer)
    queue.enqueue_call(
        func, args=args,
        job_id=f"{spec['job_prefix']}{unit}-{secrets.token_hex(4)}",
        timeout=int(spec["job_timeout_s"]), result_ttl=0, failure_ttl=int(spec["result_ttl_s"]), ttl=job_ttl_s(spec),
        retry=Retry(max=attempts - 1) if attempts > 1 else None,
        description=f"adagrid render {spec['render_id']} {unit}",
    )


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
def _camera(spec: dict):
    from core.scene.model import Camera

    c = spec["camera"]
    return Camera(eye=tuple(c["eye"]), at=tuple(c["at"]), up=tuple(c["up"]), angle=float(c["angle"]),
                  hither=float(c["hither"]), width=int(c["width"]), height=int(c["height"]))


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


def _batch(script, spec: dict, name: str, results: list, claim: int, ready: bool) -> tuple:
    """Run BATCH_LUA: store ``results`` [(index, rect, rgb, stats, trace_s), ...]
    and claim ``claim`` tiles, in one round trip.  Returns (tiles done,
    status or None when the render expired, these results completed the set,
    [claimed tile, ...]).  The claimed tiles' leases are renewed from here on,
    the stored tiles' no longer."""
    keys = spec["keys"]
    args = [keys["lease"], keys["tile"], name, max(1, int(spec["lease_s"] * 1000)), int(spec["result_ttl_s"]),
            time.time(), int(spec["tiles"]), int(claim), "1" if ready else "0", sum(r[4] for r in results)]
    counts = _tile_metrics(spec, results)
    args += [len(counts), *counts]
    for index, rect, rgb, stats, _ in results:
        args += [index, "{},{},{},{}".format(*rect), np.ascontiguousarray(rgb, dtype="<f4").tobytes(),
                 json.dumps(stats)]
    names = [keys["state"], keys["todo"], keys["running"], keys["done"]] + ([keys["metrics"]] if counts else [])
    out = script(keys=names, args=args)
    for index, *_ in results:
        STATE.leases.release(f"{keys['lease']}{index}")
    claimed = [int(t) for t in out[3:]]
    for t in claimed:
        STATE.leases.hold_forever(script.registered_client, f"{keys['lease']}{t}", spec["lease_s"])
    if int(out[0]) < 0:
        return 0, None, False, []
    return int(out[0]), out[1].decode(), bool(out[2]), claimed


def trace_tiles(spec_key: str) -> dict:
    """A tracing slot of a render: claim tiles from its ``todo`` list in
    batches, trace them, store their results, until the list is empty.

    One BATCH_LUA round trip per batch stores the batch's results (tile
    hashes, ``done``, progress, trace time, leases dropped) and claims the
    next batch.  It runs on the result thread while the next batch traces
    (the kernels release the GIL), so a slot holds the batch it traces plus
    the one claimed ahead, each tile under its own lease.  Batches are sized
    by ``batch_size`` to about ``spec["batch_s"]`` of trace time (the first
    ones from the tile time this worker measured on the same structure and
    tile size, else 1 tile), so progress and cancellation are seen every
    batch.  The worker whose batch completes the set enqueues the stitch."""
    from core.render.options import RenderOptions
    from core.render.tiles import render_tile as trace_tile
    from core.render.tiles import tile_rects

    redis = _redis()
    spec = STATE.spec(redis, spec_key)
    if spec is None:
        return {"skipped": "the render expired"}
    _own_record(redis, spec)
    keys = spec["keys"]
    name = _worker_name()
    script = redis.register_script(BATCH_LUA)
    pool = STATE.tracers()
    # A batch's tiles trace on the pool's threads at once: about batch_s of
    # wall time is batch_s of trace time on each.
    target_s = float(spec.get("batch_s", DEFAULT_BATCH_S)) * STATE.trace_threads
    seen = f"{keys['structure']}:{spec['tile_size']}"
    mean = STATE.tile_s.get(seen)
    first = batch_size(mean or 0.0, 0 if mean is None else 1, target_s)
    _, status, _, current = _batch(script, spec, name, [], first, False)
    if status is None or status in TERMINAL:
        return {"skipped": "render finished"}
    if not current:
        return {"skipped": "no tiles left"}
    traced, traced_s, stitch_now, ahead = [], 0.0, False, None
    try:
        # Structure: this worker's memory, else Redis, else built once under the lock.
        scene = STATE.scene(redis, spec)
        structure, built, build_s = fetch_or_build(
            redis, spec, scene, STATE.structures, STATE.leases,
            on_build=lambda: _transition(redis, keys["state"], "building", ("queued",)),
            live=LIVE,  # a cancel (or a failure elsewhere) stops the build: nothing stored
            stopping=STOPPING,  # and so does a warm shutdown (SIGTERM): another worker builds
            on_store=lambda pipe, seconds: (record_owner(redis, spec, seconds, client=pipe),
                                            _count(pipe, spec, _build_metrics(spec, seconds))),
        )
        if not built:  # a build recorded its render's cache facts as it stored the structure
            record_owner(redis, spec)
        camera, options = _camera(spec), RenderOptions.from_dict(spec["options"])
        rects = tile_rects(int(spec["width"]), int(spec["height"]), int(spec["tile_size"]))
        # The first look-ahead claim also moves the render to "tracing".
        ahead = STATE.writer.submit(_batch, script, spec, name, [], first, True)

        def trace_one(index: int, ahead=None):
            if _stopped(ahead):  # cancelled or failed meanwhile: trace no more of this batch
                return None
            x0, y0, x1, y1 = rects[index]
            t0 = time.perf_counter()
            rgb, stats = trace_tile(scene, structure, camera, x0, y0, x1, y1, options)
            return index, rects[index], rgb, stats, time.perf_counter() - t0

        while current or ahead is not None:
            if STATE.trace_threads == 1:  # no hand-over to a pool thread per tile (~0.1 ms)
                done = [trace_one(i, ahead) for i in current]
            else:
                done = [f.result() for f in [pool.submit(trace_one, i, ahead) for i in current]]
            results = [r for r in done if r is not None]
            for r in results:
                traced.append(r[0])
                traced_s += r[4]
            untraced, nxt = [i for i, r in zip(current, done) if r is None], []
            if ahead is not None:  # the previous batch's write: done while this batch traced
                _, status, completed, nxt = ahead.result()
                ahead = None
                stitch_now |= completed
            if untraced:
                _end_units_now(redis, spec, [str(t) for t in untraced])
            if results:
                claim = batch_size(traced_s, len(traced), target_s) if status in LIVE and not STOPPING.is_set() else 0
                ahead = STATE.writer.submit(_batch, script, spec, name, results, claim, True)
            if STOPPING.is_set() and nxt:  # a warm shutdown: the claimed-ahead batch goes back
                _settle(ahead)  # (once the results in flight are stored: only unstored tiles go back)
                _abandon(redis, spec, nxt)
                nxt = []
            current = nxt
    except Cancelled as err:  # the render stopped wanting the structure: stop, not a failure
        _settle(ahead)
        _abandon(redis, spec, current)
        log.info("render %s: %s", spec["render_id"], err)
        return {"skipped": str(err)}
    except AdagridError as err:  # the user's input: retrying cannot help
        _settle(ahead)
        _abandon(redis, spec, current)
        _fail(redis, spec, str(err))
        return {"failed": str(err)}
    except BaseException as err:
        _settle(ahead)
        _abandon(redis, spec, current)
        if _final_attempt() and not isinstance(err, (KeyboardInterrupt, SystemExit)):
            _fail(redis, spec, f"tracing failed on its last attempt: {type(err).__name__}: {err}")
        raise
    finally:
        STATE.leases.release_prefix(keys["lease"])
        if traced:
            STATE.tile_s.put(seen, traced_s / len(traced))
    if stitch_now:
        _enqueue(redis, spec, "stitch", "worker.tasks.stitch", [spec_key])
    return {"tiles": traced}


def _stopped(future) -> bool:
    """A finished batch write reports the render cancelled, failed or expired."""
    if future is None or not future.done() or future.exception() is not None:
        return False
    return future.result()[1] not in LIVE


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


def stitch(spec_key: str) -> dict:
    """Assemble the PNG and the summed statistics once every tile has a result.

    A tile whose result is missing (expired, evicted) is marked not done and
    enqueued again; its completion enqueues the stitch anew."""
    from core.render.image import png_bytes
    from core.render.stats import merge_stats

    redis = _redis()
    spec = STATE.spec(redis, spec_key)
    if spec is None:
        return {"skipped": "the render expired"}
    _own_record(redis, spec)
    keys, rid = spec["keys"], spec["render_id"]
    if not _transition(redis, keys["state"], "stitching", ("tracing", "queued", "building", "stitching")):
        return {"skipped": "render finished"}
    _start_units(redis, spec, ["stitch"])
    try:
        with STATE.leases.hold(redis, f"{keys['lease']}stitch", spec["lease_s"]):
            t0 = time.perf_counter()
            n = int(spec["tiles"])
            image = np.zeros((int(spec["height"]), int(spec["width"]), 3), np.float32)
            stats, missing, by = None, [], {}
            for start in range(0, n, _PIPELINE_TILES):
                pipe = redis.pipeline(transaction=False)
                for i in range(start, min(n, start + _PIPELINE_TILES)):
                    pipe.hmget(f"{keys['tile']}{i}", "rect", "rgb", "stats", "by")
                for i, (rect, rgb, tile_stats, who) in enumerate(pipe.execute(), start):
                    if rect is None or rgb is None or tile_stats is None:
                        missing.append(i)
                        continue
                    x0, y0, x1, y1 = (int(v) for v in rect.decode().split(","))
                    image[y0:y1, x0:x1] = np.frombuffer(rgb, "<f4").reshape(y1 - y0, x1 - x0, 3)
                    who = who.decode() if who else "?"
                    by[who] = by.get(who, 0) + 1
                    tile_stats = json.loads(tile_stats)
                    stats = tile_stats if stats is None else merge_stats(stats, tile_stats)
            if missing:
                log.warning("render %s: tiles %s have no result; re-running them", rid, missing[:16])
                redis.srem(keys["done"], *missing)
                _transition(redis, keys["state"], "tracing", ("stitching",))
                redis.rpush(keys["todo"], *missing)
                _enqueue(redis, spec, "slot", "worker.tasks.trace_tiles", [spec_key])
                _end_units_now(redis, spec, ["stitch"])
                return {"missing": missing}
            png = png_bytes(image)
            stitch_s = time.perf_counter() - t0
            ttl = int(spec["result_ttl_s"])
            pipe = redis.pipeline(transaction=True)
            pipe.set(keys["png"], png, ex=ttl)
            pipe.hset(keys["state"], mapping={"stats": json.dumps(stats), "workers": json.dumps(by), "stitch_s": stitch_s,
                                              "finished": time.time()})
            _transition(redis, keys["state"], "done", ("stitching",), client=pipe)
            for start in range(0, n, 1000):
                pipe.delete(*(f"{keys['tile']}{i}" for i in range(start, min(n, start + 1000))))
            pipe.srem(keys["active"], rid)
            _end_units(pipe, spec, ["stitch"])
            if pipe.execute()[2]:  # this stitch made it done (not a cancel meanwhile, nor a twin stitch)
                _count(redis, spec, {"renders:done": 1})
    except BaseException as err:
        _end_units_now(redis, spec, ["stitch"])
        if _final_attempt() and not isinstance(err, (KeyboardInterrupt, SystemExit)):
            _fail(redis, spec, f"stitching failed on its last attempt: {type(err).__name__}: {err}")
        raise
    return {"stitched": n, "stitch_s": stitch_s}

