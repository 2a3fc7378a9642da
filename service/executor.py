"""The embedded executor: renders in this process, tiles on a thread pool.

Used when no Redis is configured, so ``pip install`` and ``adagrid serve`` are
all a user needs.  ``Settings.threads`` tiles trace at once, each on one
numba thread of its pool thread, so that many cores trace and never more.  A
one-thread trace runs the kernels' serial worker without entering numba's
threading layer (core.render._kernels.trace_points), so the tiles may run
concurrently under any layer (the default ``workqueue`` aborts on concurrent
parallel launches), and the kernels release the GIL.  Work units (runs of
tiles of one tile row, ``work_units``: guided, long ones first and single
tiles last) are handed to whichever pool thread is free, so a slow one
never holds the others.  One parallel region per tile instead measured 1.2x
on 2 cores, as waking a second thread for every 64 x 64 tile cost about what
the tile did; one region per row of tiles over all the threads (as the CLI
traces), with the PNG encoded beside it, measured 1.61-1.66x on the tetra
against 1.70-1.74x for these units (2026-12-18): the encode and the HTTP
requests then take CPU from the region's threads.
The coordinator encodes the PNG row of tiles by row of tiles as they
complete (core.PngWriter), so the encode overlaps the tracing.

State lives in a ``MemoryStore`` and built accels in an
``AccelCache``; both are lost when the process exits.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed

import numba
import numpy as np

from core import AdagridError, Cancelled
from service.cache import AccelCache
from service.metrics import MemoryMetrics, build_fields, tile_fields
from service.plan import RenderPlan
from service.store import MemoryStore
from worker.protocol import LIVE, LRU, Status, cache_field, camera_from_dict

log = logging.getLogger("adagrid.service")

_SCENES_KEPT = 4  #: parsed scenes kept for later renders of the same scene
#: Guided self-scheduling (Polychronopoulos & Kuck, 1987) of a render's work
#: units: each unit takes 1 / (GUIDE * threads) of the tiles still left,
#: within one tile row, so the first units are long and the last are
#: single tiles.  A unit's Python (~0.2 ms, ~0.4 ms with the interpreter
#: lock contended) then stays a small part of the render, and the last
#: units, handed to whichever thread is free, end within a tile of each
#: other.  Fixed runs of 1/(8 threads) of the image could leave one thread
#: idle for up to a unit at the end; runs of 1/(16 threads) paid the Python
#: of twice as many units.  Simulated from each SPD scene's measured 1-thread
#: tile costs at 512 x 512, with 0.4 ms a unit, 2 threads against 1
#: (``python -m service.bench --simulate``): guided 1.92-1.99x; the fixed
#: schedules it replaced, simulated the same way, 1.89-1.98x at 8 units per
#: thread and 1.84-1.99x at 16 (the tetra, 73 ms, is the low end of each).
#: Measured against ``adagrid serve`` on the tetra (one interleaved run of
#: 12 rounds), fixed runs gave 1.79x at 4 units per thread, 1.83x at 8 and
#: 1.69x at 16.
GUIDE = 3


def tile_rows(rects) -> list[list[int]]:
    """The tile indices of ``rects`` (row-major, core.tile_rects) row by row."""
    rows: list[list[int]] = []
    for i, rect in enumerate(rects):
        if not rows or rects[rows[-1][0]][1] != rect[1]:
            rows.append([])
        rows[-1].append(i)
    return rows


def work_units(rects, threads: int) -> list[list[int]]:
    """The tile indices of ``rects`` in runs of consecutive tiles of one tile
    row (``tile_rows``), each run one rectangle traced in one call: a run
    takes ceil(left / (GUIDE * threads)) tiles, ``left`` the tiles not in an
    earlier run, or the rest of its row if fewer."""
    units: list[list[int]] = []
    left = len(rects)
    share = GUIDE * max(1, int(threads))
    for row in tile_rows(rects):
        i = 0
        while i < len(row):
            units.append(row[i:i + max(1, -(-left // share))])
            i += len(units[-1])
            left -= len(units[-1])
    return units


class EmbeddedExecutor:
    """Runs renders on threads of this process.

    ``submit`` returns at once; a coordinator thread per render (at most two
    at a time; later renders stay ``queued``) builds or fetches the accel,
    fans the tiles out to the tile pool and stitches the result."""

    mode = "embedded"

    def __init__(self, store: MemoryStore, settings):
        self.store = store
        self.settings = settings
        self.cache = AccelCache(settings.accel_cache_bytes)
        # One numba thread per pool thread: the tiles themselves are the parallelism.
        self._tiles = ThreadPoolExecutor(settings.threads, thread_name_prefix="adagrid-tile",
                                         initializer=numba.set_num_threads, initargs=(1,))
        # A render thread builds accels; the adaptive build voxelizes on numba's thread count of
        # Python threads (core.accel.adaptive._flatten): as many as trace tiles.
        self._renders = ThreadPoolExecutor(2, thread_name_prefix="adagrid-render", initializer=numba.set_num_threads,
                                           initargs=(min(settings.threads, numba.config.NUMBA_NUM_THREADS),))
        self._scenes = LRU(_SCENES_KEPT)  #: scene id -> parsed Scene
        self._cancelled: set[str] = set()
        self._closing = threading.Event()
        self.metrics = MemoryMetrics()  #: what GET /metrics reports (service.metrics)
        self._waiting: dict[str, int] = {}  #: render id -> its tiles no tile thread has started
        self._waiting_lock = threading.Lock()

    # -- the executor interface (shared with service.queue.RQExecutor) ---------
    def start(self) -> None:
        pass

    def close(self) -> None:
        # Tiles still queued run and return at once (``_closing``) rather than
        # being cancelled: a cancelled future never wakes the render thread
        # waiting in as_completed, which would then block interpreter exit.
        self._closing.set()
        self._renders.shutdown(wait=False, cancel_futures=True)
        self._tiles.shutdown(wait=False)

    def submit(self, rid: str, scene_id: str, plan: RenderPlan, state: dict) -> None:
        self.store.create_render(rid, state)
        with self._waiting_lock:
            self._waiting[rid] = len(plan.rects)
        self.metrics.render("submitted")
        self._renders.submit(self._run, rid, scene_id, plan)

    def cancel(self, rid: str) -> bool:
        """Mark ``rid`` cancelled; its tiles not yet started are skipped."""
        self._cancelled.add(rid)
        ok = self.store.transition(rid, Status.CANCELLED, LIVE, finished=time.time())
        if ok:
            self.metrics.render(Status.CANCELLED)
            self._not_waiting(rid)
        return ok

    def health(self) -> dict:
        return {"kind": "threads", "reachable": True, "count": self.settings.threads}

    def waiting_tiles(self) -> int:
        """Tiles of live renders that no tile thread has started yet."""
        with self._waiting_lock:
            return sum(self._waiting.values())

    def _not_waiting(self, rid: str, tiles: int | None = None) -> None:
        """``tiles`` of ``rid`` have started (None: the render left, all of them)."""
        with self._waiting_lock:
            if tiles is None:
                self._waiting.pop(rid, None)
            elif rid in self._waiting:
                self._waiting[rid] -= tiles

    # -- one render ------------------------------------------------------------
    def _scene(self, sid: str):
        from core import ACCEPTED, load_scene_bytes

        scene = self._scenes.get(sid)
        if scene is None:
            data, filename = self.store.scene_data(sid)
            scene = load_scene_bytes(data, filename, limits=ACCEPTED)  # the upload passed its limits
            self._scenes.put(sid, scene)
        return scene

    def _run(self, rid: str, sid: str, plan: RenderPlan) -> None:
        try:
            self._render(rid, sid, plan)
        except Cancelled:  # the accel's build stopped: this render (and any other waiting) was cancelled
            pass
        except AdagridError as err:
            self._fail(rid, str(err))
        except Exception as err:  # an internal fault: log it, tell the client only its kind
            log.exception("render %s failed", rid)
            self._fail(rid, f"internal error ({type(err).__name__}) while rendering; the service log has the details")
        finally:
            self._not_waiting(rid)

    def _fail(self, rid: str, reason: str) -> None:
        if self.store.transition(rid, Status.FAILED, LIVE, error=reason, finished=time.time()):
            self.metrics.render(Status.FAILED)

    def _render(self, rid: str, sid: str, plan: RenderPlan) -> None:
        from core import PngWriter, RenderOptions, build_accel, empty_stats, merge_stats

        store = self.store
        scene = self._scene(sid)

        # Accel: from the cache, or built once for every waiting render;
        # the build stops once every render waiting for it is cancelled.
        hit = self.cache.get(plan.accel_key) is not None
        if not hit and not store.transition(rid, Status.BUILDING, (Status.QUEUED,)):
            return  # cancelled while queued
        owner = store.render_state(None, rid)["owner"]
        accel, built, build_s = self.cache.get_or_build(
            plan.accel_key, lambda cancelled: build_accel(scene, plan.kind, cancelled=cancelled, **plan.params),
            owner, wanted=lambda: rid not in self._cancelled and not self._closing.is_set(),
        )
        # The facts; service.store.render_public decides what the owner is told.
        owner_new, accel_build_s = self.cache.own(plan.accel_key, owner)
        self.metrics.add({**build_fields(build_s), cache_field("miss"): 1} if built else {cache_field("hit"): 1})
        store.update_render(rid, cache_hit=not built, build_s=build_s, owner_new=owner_new,
                            accel_build_s=accel_build_s)
        if not store.transition(rid, Status.TRACING, (Status.QUEUED, Status.BUILDING)):
            return

        # Tiles: fanned out, progress counted as each finishes.  The PNG is
        # encoded here row of tiles by row of tiles as each row completes
        # (tile_rects is row-major), and the row's statistics merged, so both
        # overlap the tracing.
        camera = camera_from_dict(plan.camera)
        options = RenderOptions.from_dict(plan.options)
        width, height = plan.camera["width"], plan.camera["height"]
        bands = tile_rows(plan.rects)  # rows of tiles not yet in the PNG
        writer = PngWriter(width, height)
        store.update_render(rid, first_start=time.time())
        futures = {
            self._tiles.submit(self._unit, rid, unit, plan.rects, scene, accel, camera, options): unit
            for unit in work_units(plan.rects, self.settings.threads)
        }
        done: set[int] = set()
        stats = empty_stats()
        for f in as_completed(futures):
            if f.result():
                done.update(futures[f])
            while bands and all(i in done for i in bands[0]):
                tiles = store.tiles(rid)
                row = bands.pop(0)
                writer.add(np.concatenate([tiles[i][1] for i in row], axis=1))  # a row spans the width
                for i in row:  # the statistics too, in index order, while the other rows trace
                    stats = merge_stats(stats, tiles[i][2])
        if rid in self._cancelled or self._closing.is_set() or not store.transition(rid, Status.STITCHING, (Status.TRACING,)):
            return

        # Stitch: what is left of the PNG.
        t0 = time.perf_counter()
        tiles = store.tiles(rid)
        missing = [i for i in range(len(plan.rects)) if i not in tiles]
        if missing or bands:
            raise RuntimeError(f"tiles {missing[:8]} have no result")
        store.put_png(rid, writer.data())
        store.drop_tiles(rid)
        store.update_render(rid, stats=stats, workers={"embedded": len(tiles)}, stitch_s=time.perf_counter() - t0)
        if store.transition(rid, Status.DONE, (Status.STITCHING,), finished=time.time()):
            self.metrics.render(Status.DONE)

    def _unit(self, rid, unit, rects, scene, accel, camera, options) -> bool:
        """Trace the tiles ``unit`` (indices into ``rects``, a run of one tile
        row: ``work_units``) in one call, and store each tile's pixels; the
        unit's statistics go with its first tile (the others get none: only
        their sum is used, and a rectangle's statistics are those of its
        tiles summed), its time is shared evenly.  False when the render no
        longer wants it."""
        from core import empty_stats, render_tile, to_8bit

        self._not_waiting(rid, len(unit))
        if rid in self._cancelled or self._closing.is_set():
            return False
        first, last = rects[unit[0]], rects[unit[-1]]
        rect = (first[0], first[1], last[2], last[3])
        for attempt in range(1, self.settings.max_attempts + 1):
            try:
                t0 = time.perf_counter()
                rgb, stats = render_tile(scene, accel, camera, *rect, options)
                break
            except AdagridError:
                raise
            except Exception:
                if attempt == self.settings.max_attempts:
                    raise
                log.warning("render %s tiles %d-%d failed (attempt %d), retrying", rid, unit[0], unit[-1], attempt,
                            exc_info=True)
        seconds = time.perf_counter() - t0
        self.store.add_trace_time(rid, seconds)
        # To 8 bits here, on the unit's thread, not on the coordinator that encodes the PNG.
        rgb = to_8bit(rgb)
        for k, i in enumerate(unit):
            x0, _, x1, _ = rects[i]
            self.store.put_tile(rid, i, rects[i], rgb[:, x0 - rect[0]:x1 - rect[0]], stats if k == 0 else empty_stats())
        self.metrics.add(tile_fields([seconds / len(unit)] * len(unit), stats["rays"]["total"]))
        return True
