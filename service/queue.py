"""Redis mode: a render becomes RQ jobs run by ``adagrid worker`` processes,
and a watchdog re-runs the tiles of workers that died.

The service enqueues by dotted path (``worker.tasks.trace_tiles``) and
imports no worker code but the protocol both sides share (``worker.protocol``).  What a worker needs is in the render's job spec, a JSON
document written once per render at ``keys["spec"]``; every job's only
argument is the spec key, so a job stays small however many tiles a render
has.  The spec is ``worker.protocol.RenderSpec`` (versioned: a worker of
another version fails the render saying so), its keys ``RedisKeys``'.

Tiles are pulled, not pushed.  The tile indices wait in the list
``keys["todo"]`` (tile i is core.render.tiles.tile_rects(...)[i]); the
service enqueues ``Settings.slots_per_render`` tracing-slot jobs
(``trace_tiles``), and each slot claims tiles in batches -- pop from
``todo``, add to ``running`` and take a lease per tile, in one Lua step --
until the list is empty.  So a tile is always in exactly one of todo, running
(leased) or done; RQ's per-job bookkeeping is paid once per slot, not per
tile; and workers share a render batch by batch, however many there are.  A
batch holds as many tiles as trace in about ``batch_s`` (Settings.tile_batch_s,
20 ms) at the slot's measured tile time, 1 to 64, so slow tiles still go one
at a time to whichever worker is free.

Completion is linear in the number of tiles: one Lua call per batch writes
the batch's results, SADDs their indices to ``done``, reads SCARD and claims
the next batch; the worker whose SADD completed the set enqueues the stitch.
No RQ ``depends_on`` (which re-checks every parent on every finish).
Progress (``tiles_done``) moves batch by batch; a cancel is seen by each
slot at its next batch write, which claims nothing once the render is no
longer queued, building or tracing.

Job ids are ``job_prefix + unit + "-" + suffix`` with unit ``slot`` or
``stitch`` (``worker.protocol.job_id``), so the watchdog can tell what a
queued job is.

Dead workers.  A worker's lease on a tile (a key with a TTL of ``lease_s``,
renewed every ``lease_s / 3`` by a thread) lapses when the worker dies.
Every ``watchdog_interval_s`` the watchdog looks at the running tiles of each
active render; a tile without a live lease goes back to the front of
``todo`` and a slot job is enqueued for it.  So a SIGKILLed or OOM-killed
worker's tile runs again at most ``lease_s + watchdog_interval_s`` after the
kill (defaults 10 s + 2 s; plus the wait for a free worker).  When a render
makes no progress for ``lease_s`` with nothing running, the watchdog also
checks the rest: tiles left in ``todo`` but no slot queued (a slot job lost
between RQ's dequeue and its start), tiles in none of the three sets, or all
tiles done but no stitch; each gets its job again.  A tile (or the stitch)
lost more than ``max_attempts`` times fails the render with the reason.
Re-running a tile is harmless: its result is deterministic and ``done`` is a set.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from datetime import datetime, timezone

from redis.exceptions import RedisError
from rq import Queue, Retry, Worker
from rq.serializers import JSONSerializer

from service.metrics import RedisMetrics, spec_block
from service.plan import RenderPlan
from service.store import RedisStore
from worker.protocol import (LIVE, SPEC_VERSION, STITCH_FUNC, TERMINAL, TRACE_FUNC, RenderSpec, SpecError, Status,
                             job_options, job_unit, spec_from_json)

log = logging.getLogger("adagrid.service")


class RQExecutor:
    """Enqueues tile jobs and runs the dead-worker watchdog thread."""

    mode = "redis"

    def __init__(self, store: RedisStore, settings):
        self.store = store
        self.redis = store.redis
        self.settings = settings
        self.queue = Queue(settings.queue, connection=self.redis, serializer=JSONSerializer)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._token = secrets.token_hex(8)
        self._workerless_since: float | None = None  #: when the watchdog last saw no live worker come
        self.metrics = RedisMetrics(self.redis, store.metrics_key())  #: what GET /metrics reports

    # -- the executor interface ----------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._watch, name="adagrid-watchdog", daemon=True)
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def submit(self, rid: str, scene_id: str, plan: RenderPlan, state: dict) -> None:
        s = self.settings
        keys = {**self.store.render_keys(rid), **self.store.accel_keys(plan.accel_key)}
        spec = RenderSpec(
            version=SPEC_VERSION,
            render_id=rid,
            scene_id=scene_id,
            content_hash=plan.content_hash,
            scene_key=self.store.scene_key(scene_id),
            camera=plan.camera,
            options=plan.options,
            kind=plan.kind,
            params=plan.params,
            width=plan.camera["width"],
            height=plan.camera["height"],
            tiles=len(plan.rects),
            tile_size=plan.tile_size,
            keys=keys,
            queue=s.queue,
            job_prefix=f"{rid}-",
            lease_s=s.lease_s,
            batch_s=s.tile_batch_s,
            max_attempts=s.max_attempts,
            result_ttl_s=s.result_ttl_s,
            accel_ttl_s=s.accel_ttl_s,
            job_timeout_s=s.job_timeout_s,
            metrics=spec_block(),
        )
        n = len(plan.rects)
        pipe = self.redis.pipeline(transaction=True)
        for start in range(0, n, 4096):  # bounded commands
            pipe.rpush(keys["todo"], *range(start, min(n, start + 4096)))
        pipe.expire(keys["todo"], s.result_ttl_s)
        pipe.execute()
        # The tiles must wait in todo before a slot can start, and the state before either.
        self.store.create_render(rid, dict(state, last_progress=state["created"]), spec)
        self.metrics.render("submitted")
        slots = min(n, s.slots_per_render)
        self.queue.enqueue_many([self._job_data(spec, "slot", TRACE_FUNC, [keys["spec"]]) for _ in range(slots)])

    def cancel(self, rid: str) -> bool:
        """Mark ``rid`` cancelled and empty its todo list; its slots stop after
        the tile they are tracing, queued slots return at once."""
        ok = self.store.transition(rid, Status.CANCELLED, LIVE, finished=time.time())
        if ok:
            keys = self.store.render_keys(rid)
            self.redis.delete(keys["todo"])
            self.redis.srem(keys["active"], rid)
            self.metrics.render("cancelled")
        return ok

    def waiting_tiles(self) -> int:
        """Tiles waiting in the todo lists of the active renders (not yet
        claimed by a worker): one SMEMBERS and one pipeline of LLENs."""
        renders = self.redis.smembers(self.store.keys.active())
        pipe = self.redis.pipeline(transaction=False)
        for rid in renders:
            pipe.llen(self.store.render_keys(rid.decode())["todo"])
        return sum(pipe.execute()) if renders else 0

    def health(self) -> dict:
        """Workers of the queue whose heartbeat is fresh (``count``, ``names``),
        and those RQ still lists but that have not beaten for
        ``Settings.worker_fresh_s`` (``stale``: dead, or not ``adagrid worker``)."""
        try:
            workers = Worker.all(queue=self.queue)
            now = datetime.now(timezone.utc)
            fresh, stale = [], []
            for w in workers:
                beat = w.last_heartbeat
                ok = beat is not None and (now - beat).total_seconds() <= self.settings.worker_fresh_s
                (fresh if ok else stale).append(w.name)
            return {"kind": "rq", "queue": self.queue.name, "count": len(fresh), "names": sorted(fresh),
                    "stale": sorted(stale), "reachable": bool(fresh), "queued_jobs": self.queue.count}
        except RedisError as err:
            return {"kind": "rq", "queue": self.queue.name, "reachable": False, "error": type(err).__name__}

    # -- jobs ---------------------------------------------------------------------
    def _job_data(self, spec: RenderSpec, unit: str, func: str, args: list):
        return Queue.prepare_data(func, args=args, **job_options(spec, unit, Retry))

    def _requeue(self, rid: str, spec: RenderSpec, unit: str, why: str, slot: bool = True) -> bool:
        """Run ``unit`` (a tile index or "stitch") again, or fail the render when
        it was lost too often."""
        keys = spec["keys"]
        lost = self.redis.hincrby(keys["attempts"], unit, 1)
        self.redis.expire(keys["attempts"], self.settings.result_ttl_s)
        name = "the stitch" if unit == "stitch" else f"tile {unit}"
        if lost > self.settings.max_attempts:
            reason = (f"{name} was lost {lost} times ({why}): the workers running it died, "
                      "killed or out of memory; check the workers' logs and memory, then render again")
            if self.store.transition(rid, Status.FAILED, LIVE, error=reason, finished=time.time()):
                self.metrics.render("failed")
            self.redis.srem(keys["active"], rid)
            return False
        log.warning("render %s: re-enqueueing %s (%s)", rid, name, why)
        if unit == "stitch":
            job = self._job_data(spec, "stitch", STITCH_FUNC, [keys["spec"]])
        else:
            self.redis.lpush(keys["todo"], int(unit))  # to the front: it is the oldest work
            if not slot:
                return True
            job = self._job_data(spec, "slot", TRACE_FUNC, [keys["spec"]])
        self.queue.enqueue_many([job])
        return True

    # -- the watchdog ----------------------------------------------------------------
    def _watch(self) -> None:
        while not self._stop.wait(self.settings.watchdog_interval_s):
            try:
                self.scan()
            except RedisError as err:
                log.warning("watchdog: Redis error %s; retrying", err)
            except Exception:  # never let the watchdog thread die
                log.exception("watchdog scan failed")

    def scan(self, now: float | None = None) -> int:
        """One watchdog pass over the active renders; returns units re-enqueued.

        Only one service process scans at a time (a lock that expires before
        the next pass)."""
        now = time.time() if now is None else now
        lock = self.store.keys.watchdog()
        ttl_ms = max(1, int(900 * self.settings.watchdog_interval_s))
        if not self.redis.set(lock, self._token, nx=True, px=ttl_ms):
            return 0
        requeued = 0
        queued = None  # unit names of queued jobs, read once per pass when needed
        active = self.store.keys.active()
        renders = self.redis.smembers(active)
        stranded = self._stranded(now) if renders else None
        for raw in renders:
            rid = raw.decode()
            if stranded and self.store.transition(rid, Status.FAILED, LIVE, error=stranded, finished=now):
                self.metrics.render("failed")
                self.redis.srem(active, rid)
                continue
            spec_raw = self.redis.get(self.store.render_keys(rid)["spec"])
            status, last = self.redis.hmget(self.store.render_key(rid), "status", "last_progress")
            if spec_raw is None or status is None or status.decode() in TERMINAL:
                self.redis.srem(active, rid)
                continue
            try:
                spec = spec_from_json(spec_raw)
            except SpecError as err:  # another version's render: its own API's watchdog looks after it
                log.warning("watchdog: render %s: %s", rid, err)
                continue
            keys = spec["keys"]
            self.store.keep_alive(rid)  # a render longer than result_ttl_s keeps its keys

            # Running units whose lease expired: their worker is gone.
            running = sorted(u.decode() for u in self.redis.smembers(keys["running"]))
            pipe = self.redis.pipeline(transaction=False)
            for u in running:
                pipe.exists(f"{keys['lease']}{u}")
            alive = 0
            for u, has_lease in zip(running, pipe.execute()):
                if has_lease:
                    alive += 1
                elif self.redis.srem(keys["running"], u):  # one watchdog wins the unit
                    requeued += self._requeue(rid, spec, u, "its worker stopped renewing its lease")

            # Stalled with nothing running: whatever has no job gets one.
            if alive or now - float(last or 0) <= spec["lease_s"]:
                continue
            if queued is None:
                queued = self._queued_units()
            mine = queued.get(rid, set())
            done = {int(i) for i in self.redis.smembers(keys["done"])}
            todo = {int(i) for i in self.redis.lrange(keys["todo"], 0, -1)}
            if len(done) >= spec["tiles"]:
                if "stitch" not in mine:
                    requeued += self._requeue(rid, spec, "stitch", "all tiles are done but no stitch is queued")
            else:
                for i in range(spec["tiles"]):
                    if i not in done and i not in todo and self._requeue(
                            rid, spec, str(i), "it was neither done, running nor waiting", slot=False):
                        todo.add(i)
                        requeued += 1
                if todo and "slot" not in mine and self.store.render_state(None, rid)["status"] in LIVE:
                    log.warning("render %s: %d tiles wait but no slot is queued; enqueueing one", rid, len(todo))
                    self.queue.enqueue_many([self._job_data(spec, "slot", TRACE_FUNC, [keys["spec"]])])
                    requeued += 1
            self.redis.hset(self.store.render_key(rid), "last_progress", now)
        return requeued

    def _stranded(self, now: float) -> str | None:
        """Why every live render must fail now -- no worker has been alive for
        ``Settings.no_worker_timeout_s`` -- or None while one is, or was lately."""
        if self.health().get("count", 0) > 0:
            self._workerless_since = None
            return None
        if self._workerless_since is None:
            self._workerless_since = now
        waited = now - self._workerless_since
        if waited < self.settings.no_worker_timeout_s:
            return None
        return (f"no worker has been alive on queue {self.queue.name!r} for {waited:.0f} s "
                f"(ADAGRID_NO_WORKER_TIMEOUT_S = {self.settings.no_worker_timeout_s:g}): start one with "
                f"`adagrid worker --redis URL --queue {self.queue.name}`, then render again")

    def _queued_units(self) -> dict[str, set[str]]:
        """render id -> kinds of its jobs waiting in the queue ("slot", "stitch")."""
        out: dict[str, set[str]] = {}
        for job in self.queue.get_job_ids():
            unit = job_unit(job)
            if unit is not None:
                out.setdefault(unit[0], set()).add(unit[1])
        return out

