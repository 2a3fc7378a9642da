"""The service's one settings object (pydantic-settings, env prefix ``ADAGRID_``).

Every field can be set in the environment, e.g. ``ADAGRID_REDIS_URL=redis://redis:6379/0``
or ``ADAGRID_MAX_PIXELS=1048576``; ``adagrid serve --redis URL`` overrides
``redis_url``.  With no Redis URL the service runs everything in-process.
"""

from __future__ import annotations

import os
from functools import lru_cache
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="ADAGRID_", extra="ignore")

    # -- deployment ----------------------------------------------------------
    redis_url: str | None = None
    """Redis for the scene/render state and the RQ tile queue.  None: the
    embedded in-process executor and in-memory stores (state is lost on exit)."""
    queue: str = "adagrid"
    """RQ queue the tile jobs go to; ``adagrid worker`` listens on the same name."""
    key_prefix: str = "adagrid:"
    """Prefix of every Redis key the service writes (RQ's own keys start ``rq:``)."""
    api_keys: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """Comma-separated API keys.  Empty: no authentication.  Set: every endpoint
    but health needs ``X-API-Key``, and each key sees only its own scenes and renders."""
    threads: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=1)
    """Embedded executor: tiles traced at once (numba kernels release the GIL)."""

    # -- limits, enforced before any work starts ------------------------------
    max_upload_bytes: int = Field(64 * 2**20, ge=1)
    """Largest scene upload (413 above it)."""
    max_prims: int = Field(5_000_000, ge=1)
    """Most primitives a scene may have after triangulation (422 above it)."""
    max_parallel_uploads: int = Field(default_factory=lambda: max(2, os.cpu_count() or 1), ge=1)
    """Uploads read and parsed at once, on a pool of their own (429 with
    Retry-After beyond: a flood of uploads never holds health or status)."""
    max_polygon_vertices: int = Field(4096, ge=3)
    """Most vertices of one polygon of a scene (422 above it): triangulating a
    non-convex polygon takes time ~k^2, on the request's thread."""
    max_pixels: int = Field(4096 * 4096, ge=1)
    """Largest width x height of a render (422)."""
    max_samples: int = Field(64, ge=1)
    """Most samples per pixel a render may ask for (422)."""
    max_batch_frames: int = Field(360, ge=1)
    """Most views one batch may render (422 above it)."""
    max_tiles: int = Field(16384, ge=1)
    """Most tiles one render may be split into (422): raise the tile size instead."""

    # -- caches ----------------------------------------------------------------
    accel_cache_bytes: int = Field(2 * 2**30, ge=0)
    """Embedded: bytes of built accels kept in memory (least recently used dropped)."""
    accel_ttl_s: int = Field(7 * 86400, ge=1)
    """Redis: how long a cached accel lives after it was last written."""
    result_ttl_s: int = Field(86400, ge=1)
    """How long a finished render's state, tiles and PNG are kept (a live
    render's keys never expire under it)."""
    scene_ttl_s: int = Field(7 * 86400, ge=1)
    """How long an uploaded scene is kept after its last upload or render
    request (``DELETE /v1/scenes/{id}`` drops it at once)."""

    # -- dead-worker detection (Redis mode) -----------------------------------
    lease_s: float = Field(10.0, gt=0)
    """A worker holds a lease on each tile it has claimed (the batch it traces and
    the one claimed ahead) and renews them every lease_s/3;
    a tile whose lease has expired is re-enqueued.  A tile whose worker was
    killed is re-run at most lease_s + watchdog_interval_s after the kill."""
    watchdog_interval_s: float = Field(2.0, gt=0)
    """How often the service's watchdog checks the leases of running tiles."""
    max_attempts: int = Field(3, ge=1)
    """Times a tile may be started (failures and lost workers together) before
    the render fails with the reason."""
    worker_fresh_s: float = Field(15.0, gt=0)
    """Redis: GET /v1/health counts a worker as alive while its last heartbeat
    is younger than this.  ``adagrid worker`` beats every 5 s, during jobs too
    (``--heartbeat`` / ADAGRID_WORKER_HEARTBEAT_S: keep it well under this), so
    a killed worker drops out of the count within this bound, not after RQ's
    registry expiry (worker_ttl + 60 s, 8 minutes by default)."""
    no_worker_timeout_s: float = Field(300.0, gt=0)
    """Redis: a live render fails, saying why, once no worker has been alive
    (GET /v1/health's count 0) for this long; until then it waits, queued,
    and health answers 503.  Workers that come back within it pick it up."""
    slots_per_render: int = Field(32, ge=1)
    """Redis: tracing-slot jobs enqueued per render; each pulls tiles until none are
    left, so this caps how many workers share one render."""
    tile_batch_s: float = Field(0.02, gt=0, le=1.0)
    """Redis: trace time a worker aims at per batch of tiles.  A tracing slot
    claims as many tiles as trace in this long at its measured mean tile time
    (1 to 64; long tiles go one at a time), stores their results in one round
    trip while the next batch traces, and sees progress and cancellation
    once per batch."""
    job_timeout_s: int = Field(86400, ge=1)
    """RQ job timeout of one tracing slot, which runs until its render's todo list
    is empty (the accel build happens inside one).  Dead workers are found by
    their leases, not by this."""

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value):
        if isinstance(value, str):
            return [k.strip() for k in value.split(",") if k.strip()]
        return value

    @field_validator("redis_url", mode="before")
    @classmethod
    def _empty_is_none(cls, value):
        return value or None


@lru_cache
def get_settings() -> Settings:
    """The process's settings, read once from the environment."""
    return Settings()
