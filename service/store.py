"""Scene and render state: in memory for the embedded executor, in Redis otherwise.

Both stores answer the same questions for the routes; ``owner`` is the tag of
the caller's API key (``"-"`` without keys), and a scene or render of another
owner is reported missing, so the routes answer 404.

Redis key layout: ``worker.protocol`` (RedisKeys), the one home of every key
name; a worker never derives one itself: every name it needs travels in the
render's job spec (``spec["keys"]``, see ``service.queue``).
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from service.schemas import CameraPublic, RenderPublic, Timings
from worker.protocol import TRANSITION_LUA, RedisKeys, Status, decode_tile, spec_to_json, transition_args

_JSON_FIELDS = ("accel", "camera", "stats", "workers")
_FLOAT_FIELDS = ("created", "first_start", "last_progress", "finished", "build_s", "trace_s", "stitch_s",
                 "accel_build_s")
_INT_FIELDS = ("tiles_total", "width", "height", "tile_size")


def _flat(fields: dict) -> dict:
    """Render state fields as the Redis hash holds them (JSON where structured)."""
    return {k: json.dumps(v) if k in _JSON_FIELDS else v for k, v in fields.items()}


def _cache_view(state: dict) -> tuple[bool | None, float]:
    """``(cache_hit, build_s)`` as the render's owner is told them.

    Accels are shared across tenants (the point of the cache), but what
    a tenant reads must not depend on another tenant's activity (issue 16,
    item 5).  So an accel from the cache is a hit only for an owner that
    has had it before; to its first render of an owner new to it, the render
    reports the build that owner would have waited for (cache_hit False,
    build_s the seconds the accel's build took), as if it had built it.
    The stores record the facts (``cache_hit``, ``owner_new``,
    ``accel_build_s``); this is the one place they are combined."""
    hit = state.get("cache_hit")
    if hit and state.get("owner_new"):
        return False, state.get("accel_build_s", 0.0)
    return hit, state.get("build_s", 0.0)


def render_public(rid: str, state: dict, now: float | None = None) -> RenderPublic:
    """The public view of a render state dict (as the stores return it)."""
    now = time.time() if now is None else now
    created = state["created"]
    first = state.get("first_start")
    finished = state.get("finished")
    cache_hit, build_s = _cache_view(state)
    timings = Timings(
        queue_wait_s=None if first is None else max(0.0, first - created),
        build_s=build_s,
        trace_s=state.get("trace_s", 0.0),
        stitch_s=state.get("stitch_s", 0.0),
        total_s=(finished if finished is not None else now) - created,
    )
    return RenderPublic(
        render_id=rid,
        scene_id=state["scene_id"],
        status=state["status"],
        tiles_done=state.get("tiles_done", 0),
        tiles_total=state["tiles_total"],
        cache_hit=cache_hit,
        width=state["width"],
        height=state["height"],
        tile_size=state["tile_size"],
        accel=state["accel"],
        camera=CameraPublic.model_validate(state["camera"]),
        timings=timings,
        stats=state.get("stats"),
        workers=state.get("workers"),
        error=state.get("error"),
    )


#: Drop one owner's (ARGV[1]) record of a scene, given the time ARGV[2]; the
#: scene goes with its last owner whose upload has not expired.  1 when the
#: owner had a live record, else 0.
DELETE_SCENE_LUA = """
local expiry = redis.call('HGET', KEYS[1], 'until:' .. ARGV[1])
redis.call('HDEL', KEYS[1], 'meta:' .. ARGV[1], 'until:' .. ARGV[1])
if not expiry or tonumber(expiry) <= tonumber(ARGV[2]) then return 0 end
for _, field in ipairs(redis.call('HKEYS', KEYS[1])) do  -- (not HGETALL: it would copy the scene's bytes)
  if string.sub(field, 1, 6) == 'until:' and tonumber(redis.call('HGET', KEYS[1], field)) > tonumber(ARGV[2]) then
    return 1
  end
end
redis.call('DEL', KEYS[1])
return 1
"""

# -- in memory ------------------------------------------------------------------
class MemoryStore:
    """Embedded mode: everything in this process, guarded by one lock."""

    def __init__(self, scene_ttl_s: float = 7 * 86400, result_ttl_s: float = 86400):
        self._lock = threading.Lock()
        self._scenes: dict[str, dict] = {}
        self._renders: dict[str, dict] = {}
        self._batches: dict[str, dict] = {}
        self.scene_ttl_s = float(scene_ttl_s)
        self.result_ttl_s = float(result_ttl_s)

    # scenes
    def _expire_scenes(self, now: float) -> None:  # under the lock
        for sid in [s for s, e in self._scenes.items() if e["expires"] <= now]:
            del self._scenes[sid]

    def add_scene(self, owner: str, sid: str, data: bytes, filename: str, meta: dict) -> bool:
        """Store a scene once; True when it is new to ``owner`` (or ``owner``'s
        upload of it had expired)."""
        now = time.time()
        with self._lock:
            self._expire_scenes(now)
            entry = self._scenes.setdefault(sid, {"data": data, "filename": filename, "meta": {}, "until": {}})
            new = entry["until"].get(owner, 0.0) <= now
            if new:
                entry["meta"][owner] = meta
            entry["until"][owner] = entry["expires"] = now + self.scene_ttl_s
            return new

    def scene_meta(self, owner: str, sid: str, touch: bool = False) -> dict | None:
        """``owner``'s record of the scene, None when it has none (or the scene
        expired); ``touch`` restarts the scene's time to live."""
        now = time.time()
        with self._lock:
            entry = self._scenes.get(sid)
            if entry is None or entry["expires"] <= now:
                self._scenes.pop(sid, None)
                return None
            if entry["until"].get(owner, 0.0) <= now:  # each owner's upload lives by its own use
                return None
            if touch:
                entry["until"][owner] = entry["expires"] = now + self.scene_ttl_s
            return entry["meta"].get(owner)

    def delete_scene(self, owner: str, sid: str) -> bool:
        """Forget ``owner``'s upload of the scene, and the scene with its last
        owner; False when ``owner`` had none."""
        with self._lock:
            entry = self._scenes.get(sid)
            now = time.time()
            if entry is None or entry["until"].pop(owner, 0.0) <= now:
                return False
            entry["meta"].pop(owner, None)
            if not any(until > now for until in entry["until"].values()):
                del self._scenes[sid]
            return True

    def scene_data(self, sid: str) -> tuple[bytes, str] | None:
        entry = self._scenes.get(sid)
        return (entry["data"], entry["filename"]) if entry else None

    # renders
    def create_render(self, rid: str, state: dict, spec: dict | None = None) -> None:
        now = time.time()
        with self._lock:
            # Finished renders go result_ttl_s after they finished, as in Redis; live ones stay.
            for old in [k for k, r in self._renders.items()
                        if r["state"].get("finished") is not None and now - r["state"]["finished"] > self.result_ttl_s]:
                del self._renders[old]
            self._renders[rid] = {"state": dict(state), "done": set(), "tiles": {}, "png": None}

    def render_state(self, owner: str | None, rid: str) -> dict | None:
        """The state of ``rid`` (with ``tiles_done``), None when missing or not ``owner``'s.
        ``owner=None`` skips the owner check (the executor's own use)."""
        with self._lock:
            r = self._renders.get(rid)
            if r is None or (owner is not None and r["state"]["owner"] != owner):
                return None
            return dict(r["state"], tiles_done=len(r["done"]))

    def transition(self, rid: str, new: str, allowed, **fields) -> bool:
        with self._lock:
            state = self._renders[rid]["state"]
            if state["status"] in allowed:
                state["status"] = new
                state.update(fields)
                return True
            return False

    def update_render(self, rid: str, **fields) -> None:
        with self._lock:
            self._renders[rid]["state"].update(fields)

    def add_trace_time(self, rid: str, seconds: float) -> None:
        with self._lock:
            state = self._renders[rid]["state"]
            state["trace_s"] = state.get("trace_s", 0.0) + seconds

    def put_tile(self, rid: str, index: int, rect, rgb: np.ndarray, stats: dict) -> int:
        """Record a finished tile; returns the number of distinct tiles done."""
        with self._lock:
            r = self._renders[rid]
            r["tiles"][index] = (tuple(rect), rgb, stats)
            r["done"].add(index)
            return len(r["done"])

    def tiles(self, rid: str) -> dict[int, tuple]:
        """index -> (rect, rgb, stats) of the finished tiles: rgb uint8 (h, w, 3),
        the tile's core.to_8bit (the executor converts it on the tile's thread)."""
        with self._lock:
            return dict(self._renders[rid]["tiles"])

    def drop_tiles(self, rid: str) -> None:
        with self._lock:
            self._renders[rid]["tiles"].clear()

    def put_png(self, rid: str, png: bytes) -> None:
        with self._lock:
            self._renders[rid]["png"] = png

    def png(self, rid: str) -> bytes | None:
        return self._renders[rid]["png"]

    def partial_tiles(self, rid: str) -> list[tuple]:
        return [(rect, rgb) for rect, rgb, _ in self.tiles(rid).values()]

    # batches
    def create_batch(self, bid: str, record: dict) -> None:
        with self._lock:
            self._batches[bid] = dict(record)

    def batch(self, owner: str, bid: str) -> dict | None:
        """The batch record (owner, scene_id, renders, fps, created), None when
        missing or not ``owner``'s; it goes when its last frame's render has."""
        with self._lock:
            record = self._batches.get(bid)
            if record is not None and not any(r in self._renders for r in record["renders"]):
                del self._batches[bid]
                return None
        return None if record is None or record["owner"] != owner else record

    def ping(self) -> dict:
        return {"configured": False}


# -- in Redis ---------------------------------------------------------------------
class RedisStore:
    """Redis mode: the key layout in this module's docstring."""

    def __init__(self, redis, prefix: str, result_ttl_s: int, scene_ttl_s: int = 7 * 86400):
        self.redis = redis
        self.prefix = prefix
        self.keys = RedisKeys(prefix)  #: every key name (worker.protocol)
        self.ttl = int(result_ttl_s)
        self.scene_ttl = int(scene_ttl_s)
        self._transition = redis.register_script(TRANSITION_LUA)
        self._delete_scene = redis.register_script(DELETE_SCENE_LUA)
        self._accepted = _Accepted()

    # key names (worker.protocol.RedisKeys)
    def scene_key(self, sid: str) -> str:
        return self.keys.scene(sid)

    def render_key(self, rid: str) -> str:
        return self.keys.render(rid)["state"]

    def keep_alive(self, rid: str) -> bool:
        """Restart the time to live of every key of a live render once half of
        it is gone, so a render that runs longer than ``result_ttl_s`` never
        loses its state, spec or tiles under it (the watchdog calls this for
        every active render).  True when it extended them."""
        keys = self.render_keys(rid)
        left = self.redis.ttl(keys["state"])
        if left < 0 or left > self.ttl // 2:
            return False
        pipe = self.redis.pipeline(transaction=False)
        for name in ("state", "spec", "todo", "done", "running", "attempts"):
            pipe.expire(keys[name], self.ttl)
        for tile in self.redis.scan_iter(match=f"{keys['tile']}*", count=1000):
            pipe.expire(tile, self.ttl)
        pipe.execute()
        return True

    def render_keys(self, rid: str) -> dict[str, str]:
        """Every key of one render, as the job spec hands them to workers."""
        return self.keys.render(rid)

    def metrics_key(self) -> str:
        """The hash of counters every worker and API process adds to (service.metrics)."""
        return self.keys.metrics()

    def accel_keys(self, key: str) -> dict[str, str]:
        return self.keys.accel(key)

    # scenes
    def add_scene(self, owner: str, sid: str, data: bytes, filename: str, meta: dict) -> bool:
        key = self.scene_key(sid)
        pipe = self.redis.pipeline(transaction=True)
        now = time.time()
        pipe = self.redis.pipeline(transaction=True)
        pipe.hget(key, f"until:{owner}")
        pipe.hsetnx(key, "data", data)
        pipe.hsetnx(key, "filename", filename)
        pipe.hset(key, mapping={f"meta:{owner}": json.dumps(meta), f"until:{owner}": now + self.scene_ttl})
        pipe.expire(key, self.scene_ttl)
        until = pipe.execute()[0]
        return until is None or float(until) <= now

    def scene_meta(self, owner: str, sid: str, touch: bool = False) -> dict | None:
        key = self.scene_key(sid)
        now = time.time()
        meta, until = self.redis.hmget(key, f"meta:{owner}", f"until:{owner}")
        if meta is None or until is None or float(until) <= now:  # each owner's upload lives by its own use
            return None
        if touch:
            pipe = self.redis.pipeline(transaction=True)
            pipe.hset(key, f"until:{owner}", now + self.scene_ttl)
            pipe.expire(key, self.scene_ttl)
            pipe.execute()
        return json.loads(meta)

    def delete_scene(self, owner: str, sid: str) -> bool:
        return bool(self._delete_scene(keys=[self.scene_key(sid)], args=[owner, time.time()]))

    def scene_data(self, sid: str) -> tuple[bytes, str] | None:
        data, filename = self.redis.hmget(self.scene_key(sid), "data", "filename")
        return None if data is None else (data, filename.decode())

    # renders
    def create_render(self, rid: str, state: dict, spec: dict) -> None:
        keys = self.render_keys(rid)
        flat = _flat({k: v for k, v in state.items() if v is not None})
        pipe = self.redis.pipeline(transaction=True)
        pipe.hset(keys["state"], mapping=flat)
        pipe.expire(keys["state"], self.ttl)
        pipe.set(keys["spec"], spec_to_json(spec), ex=self.ttl)
        pipe.sadd(keys["active"], rid)
        pipe.execute()
        self._accepted.add(rid, state, time.time() + self.ttl)

    def render_state(self, owner: str | None, rid: str) -> dict | None:
        """The state of ``rid`` (with ``tiles_done``), None when missing or not
        ``owner``'s.  A render this process accepted whose state Redis lost
        before it could expire (a restart without persistence, an eviction)
        reads as failed, saying so, rather than missing."""
        keys = self.render_keys(rid)
        pipe = self.redis.pipeline(transaction=False)
        pipe.hgetall(keys["state"])
        pipe.scard(keys["done"])
        pipe.ttl(keys["state"])
        raw, n_done, ttl = pipe.execute()
        if not raw:
            state = self._accepted.lost(rid)
            return None if state is None or (owner is not None and state.get("owner") != owner) else state
        state = _decode_state(raw)
        self._accepted.seen(rid, time.time() + ttl if ttl > 0 else None)
        if owner is not None and state.get("owner") != owner:
            return None
        state["tiles_done"] = int(n_done)
        return state

    def transition(self, rid: str, new: str, allowed, **fields) -> bool:
        return bool(self._transition(keys=[self.render_key(rid)], args=transition_args(new, allowed, _flat(fields))))

    def update_render(self, rid: str, **fields) -> None:
        self.redis.hset(self.render_key(rid), mapping=_flat(fields))

    def partial_tiles(self, rid: str) -> list[tuple]:
        keys = self.render_keys(rid)
        done = sorted(int(i) for i in self.redis.smembers(keys["done"]))
        out = []
        for start in range(0, len(done), 256):  # pipelines of bounded size
            pipe = self.redis.pipeline(transaction=False)
            for i in done[start:start + 256]:
                pipe.hmget(f"{keys['tile']}{i}", "rect", "rgb")
            for rect, rgb in pipe.execute():
                if rect is None or rgb is None:
                    continue
                out.append(decode_tile(rect, rgb))
        return out

    def png(self, rid: str) -> bytes | None:
        return self.redis.get(self.render_keys(rid)["png"])

    # batches
    def batch_key(self, bid: str) -> str:
        return self.keys.batch(bid)

    def create_batch(self, bid: str, record: dict) -> None:
        self.redis.set(self.batch_key(bid), json.dumps(record), ex=self.ttl)

    def batch(self, owner: str, bid: str) -> dict | None:
        """The batch record, None when missing or not ``owner``'s.  Reading it
        restarts its time to live, so it lasts as long as its renders are read."""
        key = self.batch_key(bid)
        pipe = self.redis.pipeline(transaction=False)
        pipe.get(key)
        pipe.expire(key, self.ttl)
        raw, _ = pipe.execute()
        record = json.loads(raw) if raw else None
        return None if record is None or record["owner"] != owner else record

    def ping(self) -> dict:
        t0 = time.perf_counter()
        try:
            self.redis.ping()
        except Exception as err:  # any failure to answer is "unreachable"
            return {"configured": True, "reachable": False, "error": type(err).__name__}
        return {"configured": True, "reachable": True, "latency_ms": round(1e3 * (time.perf_counter() - t0), 3)}


class _Accepted:
    """The renders this API process accepted, until their state's time to
    live in Redis runs out: a render missing from Redis before then was lost
    by Redis (restarted without persistence, or evicting), and reads as
    failed with the reason, not as a 404.  Another API process's renders are
    not known here; they read as missing.  At most ``MAX`` renders are
    remembered (the oldest forgotten first), a few hundred bytes each."""

    MAX = 20_000

    def __init__(self):
        from collections import OrderedDict

        self._lock = threading.Lock()
        self._renders: OrderedDict[str, tuple[dict, float]] = OrderedDict()  # rid -> (state, expires)

    def add(self, rid: str, state: dict, expires: float) -> None:
        with self._lock:
            self._renders[rid] = (dict(state), expires)
            while len(self._renders) > self.MAX:
                self._renders.popitem(last=False)

    def seen(self, rid: str, expires: float | None) -> None:
        """Redis has the state and keeps it until ``expires`` (None: no expiry)."""
        with self._lock:
            entry = self._renders.get(rid)
            if entry is not None:
                self._renders[rid] = (entry[0], float("inf") if expires is None else expires)

    def lost(self, rid: str) -> dict | None:
        """The state to report for an accepted render Redis no longer has: failed,
        saying why; None when it was not accepted here or may have expired."""
        now = time.time()
        with self._lock:
            entry = self._renders.get(rid)
            if entry is None or now >= entry[1]:
                self._renders.pop(rid, None)
                return None
        state, _ = entry
        return dict(state, status=Status.FAILED, tiles_done=0, finished=state.get("finished") or now,
                    error="Redis lost this render's state before it expired (a Redis restart without "
                          "persistence, or an eviction under maxmemory): render again, after uploading the "
                          "scene again if it is gone too; run Redis with appendonly yes and maxmemory-policy "
                          "noeviction to keep renders across restarts")


def _decode_state(raw: dict) -> dict:
    state = {k.decode(): v.decode() for k, v in raw.items()}
    for k in _JSON_FIELDS:
        if k in state:
            state[k] = json.loads(state[k])
    for k in _FLOAT_FIELDS:
        if k in state:
            state[k] = float(state[k])
    for k in _INT_FIELDS:
        if k in state:
            state[k] = int(state[k])
    for k in ("cache_hit", "owner_new"):
        if k in state:
            state[k] = state[k] == "1"
    return state
