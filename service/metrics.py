"""Operator metrics: ``GET /metrics`` in Prometheus text format.

The same names come out in both modes.  The counts are one flat mapping of
fields (below); the embedded executor adds to a ``MemoryMetrics`` of them in
this process, and in Redis mode every party adds to one hash, ``P metrics``
(``RedisStore.metrics_key``; its name travels in the job spec as
``keys["metrics"]``, like every other key), so a scrape of any API process
covers every worker.  The field names are worker.protocol's (``render_field``,
``tile_fields``, ...), the one home both sides write them from:

- ``renders:{status}``   renders submitted (``submitted``: the API process), and
  reaching ``done`` (the stitching worker), ``failed`` (a worker, or the
  watchdog) and ``cancelled`` (the API).  Each is counted by whoever won
  the atomic status change, so a render is counted at most once per status
- ``tiles``, ``rays``    tiles traced and their rays (every kind: the tile
  stats' ``rays.total``); a tile traced again after its worker was lost counts again
- ``tile_s:sum``, ``tile_s:{i}``  trace seconds of those tiles: their sum, and
  how many fell in bucket ``i`` of ``TILE_BUCKETS`` (the first bound >= the
  seconds; ``i = len(TILE_BUCKETS)`` is +Inf).  Not cumulative: the scrape sums
- ``builds``, ``build_s:sum``, ``build_s:{i}``  accel builds stored, and
  their seconds over ``BUILD_BUCKETS`` the same way
- ``cache:hit``, ``cache:miss``  per render: did its accel come from the cache

The worker writes the tile fields inside its per-batch BATCH_LUA call, a
build's fields in the transaction that stores the accel, and receives
the bucket bounds in the spec (``spec["metrics"]``, from ``spec_block``):
this module owns them and worker code may not import it.  The counters live
as long as the hash (no expiry): a Redis that loses it starts them from 0,
which Prometheus reads as a counter reset.

Gauges are read at scrape time from the executor: ``adagrid_queue_depth``
(tiles of live renders not yet taken by a tracer) and ``adagrid_workers_live``.
"""

from __future__ import annotations

import threading

from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily
from prometheus_client.registry import Collector, CollectorRegistry

from worker import protocol
from worker.protocol import BUILD_S, BUILDS, RAYS, TILE_S, TILES, bucket_field, cache_field, render_field, sum_field

#: Upper bounds (seconds) of the tile-trace histogram: a 64 x 64 tile of a
#: small scene traces in well under a millisecond, a sampled tile of a big one in seconds.
TILE_BUCKETS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
#: Upper bounds (seconds) of the build histogram: milliseconds (a few spheres) to minutes (millions of triangles).
BUILD_BUCKETS = (0.001, 0.005, 0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0)
#: The ``status`` label values of adagrid_renders_total.
STATUSES = ("submitted", "done", "failed", "cancelled")


def tile_fields(seconds, rays: int) -> dict:
    """The field increments of tiles traced in ``seconds`` (one per tile), with ``rays`` rays in all."""
    return protocol.tile_fields(seconds, rays, TILE_BUCKETS)


def build_fields(seconds: float) -> dict:
    """The field increments of one accel build of ``seconds``."""
    return protocol.build_fields(seconds, BUILD_BUCKETS)


def spec_block() -> dict:
    """What a worker needs to count into the hash (the job spec's ``metrics``)."""
    return {"tile_buckets": list(TILE_BUCKETS), "build_buckets": list(BUILD_BUCKETS)}


class MemoryMetrics:
    """Embedded mode: the fields in this process."""

    def __init__(self):
        self._lock = threading.Lock()
        self._fields: dict[str, float] = {}

    def add(self, fields: dict) -> None:
        with self._lock:
            for k, v in fields.items():
                self._fields[k] = self._fields.get(k, 0) + v

    def render(self, status: str) -> None:
        self.add({render_field(status): 1})

    def fields(self) -> dict[str, float]:
        with self._lock:
            return dict(self._fields)


class RedisMetrics:
    """Redis mode: the hash ``key`` every worker and API process adds to."""

    def __init__(self, redis, key: str):
        self.redis, self.key = redis, key

    def render(self, status: str) -> None:
        self.redis.hincrby(self.key, render_field(status), 1)

    def fields(self) -> dict[str, float]:
        return {k.decode(): float(v) for k, v in self.redis.hgetall(self.key).items()}


def _histogram(name: str, doc: str, fields: dict, prefix: str, bounds) -> HistogramMetricFamily:
    counts = [int(fields.get(bucket_field(prefix, i), 0)) for i in range(len(bounds) + 1)]
    cumulative, buckets = 0, []
    for le, n in zip([repr(float(b)) for b in bounds] + ["+Inf"], counts):
        cumulative += n
        buckets.append((le, cumulative))
    return HistogramMetricFamily(name, doc, buckets=buckets, sum_value=fields.get(sum_field(prefix), 0.0))


class AdagridCollector(Collector):
    """The metrics of one app, from its executor's ``metrics.fields()``,
    ``waiting_tiles()`` and ``health()``, read at every scrape."""

    def __init__(self, executor):
        self.executor = executor

    def collect(self):
        f = self.executor.metrics.fields()
        renders = CounterMetricFamily("adagrid_renders", "Renders submitted (status=submitted) and renders reaching "
                                      "each terminal status (done, failed, cancelled).", labels=["status"])
        for status in STATUSES:
            renders.add_metric([status], int(f.get(render_field(status), 0)))
        yield renders
        yield CounterMetricFamily("adagrid_tiles_traced", "Tiles traced (a tile re-run after its worker was lost "
                                  "counts again).", value=int(f.get(TILES, 0)))
        yield _histogram("adagrid_tile_seconds", "Trace seconds per tile.", f, TILE_S, TILE_BUCKETS)
        yield CounterMetricFamily("adagrid_rays_traced", "Rays traced: eye, shadow, reflected and refracted "
                                  "(the tiles' stats rays.total).", value=int(f.get(RAYS, 0)))
        tile_s = f.get(sum_field(TILE_S), 0.0)
        yield GaugeMetricFamily("adagrid_rays_per_second", "Rays traced per second of tile tracing: "
                                "adagrid_rays_traced_total / adagrid_tile_seconds_sum (0 before the first tile).",
                                value=f.get(RAYS, 0) / tile_s if tile_s > 0 else 0.0)
        yield CounterMetricFamily("adagrid_accel_builds", "Accels (acceleration structures) built and stored.",
                                  value=int(f.get(BUILDS, 0)))
        yield _histogram("adagrid_build_seconds", "Seconds per accel build.", f, BUILD_S, BUILD_BUCKETS)
        cache = CounterMetricFamily("adagrid_accel_cache", "Renders whose accel came from the cache "
                                    "(result=hit) or was built for them (result=miss).", labels=["result"])
        for result in ("hit", "miss"):
            cache.add_metric([result], int(f.get(cache_field(result), 0)))
        yield cache
        yield GaugeMetricFamily("adagrid_queue_depth", "Tiles waiting for a tracer, summed over the live renders "
                                "(submitted, not yet started by a tile thread or claimed by a worker).",
                                value=self.executor.waiting_tiles())
        yield GaugeMetricFamily("adagrid_workers_live", "Tracers alive: the embedded executor's tile threads, or "
                                "the workers with a fresh heartbeat (as GET /v1/health counts them).",
                                value=self.executor.health().get("count", 0))


def registry(executor) -> CollectorRegistry:
    """A registry of its own for one app (never the process-wide default:
    several apps may live in one process)."""
    reg = CollectorRegistry(auto_describe=False)
    reg.register(AdagridCollector(executor))
    return reg
