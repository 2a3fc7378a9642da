"""``Annotated`` dependency aliases the routes take as parameters."""

from __future__ import annotations

import hashlib
import hmac
from typing import Annotated, Protocol

from fastapi import Depends, Header, HTTPException, Request

from service.plan import RenderPlan
from service.settings import Settings


class Store(Protocol):
    """What the routes ask of a store (service.store.MemoryStore, RedisStore)."""

    def add_scene(self, owner: str, sid: str, data: bytes, filename: str, meta: dict) -> bool: ...
    def scene_meta(self, owner: str, sid: str, touch: bool = False) -> dict | None: ...
    def delete_scene(self, owner: str, sid: str) -> bool: ...
    def render_state(self, owner: str | None, rid: str) -> dict | None: ...
    def png(self, rid: str) -> bytes | None: ...
    def partial_tiles(self, rid: str) -> list[tuple]: ...
    def create_batch(self, bid: str, record: dict) -> None: ...
    def batch(self, owner: str, bid: str) -> dict | None: ...
    def ping(self) -> dict: ...


class Executor(Protocol):
    """What the app and routes ask of an executor (service.executor.EmbeddedExecutor,
    service.queue.RQExecutor)."""

    mode: str  #: "embedded" or "redis"
    metrics: object  #: service.metrics.MemoryMetrics or RedisMetrics

    def start(self) -> None: ...
    def close(self) -> None: ...
    def submit(self, rid: str, scene_id: str, plan: RenderPlan, state: dict) -> None: ...
    def cancel(self, rid: str) -> bool: ...
    def health(self) -> dict: ...
    def waiting_tiles(self) -> int: ...


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> Store:
    return request.app.state.store


def get_executor(request: Request) -> Executor:
    return request.app.state.executor


def get_owner(settings: Annotated[Settings, Depends(get_settings)],
              x_api_key: Annotated[str | None, Header()] = None) -> str:
    """The caller's owner tag: ``"-"`` without API keys, else a hash of the
    key (keys themselves are never stored).  401 without a valid key."""
    if not settings.api_keys:
        return "-"
    if not x_api_key:
        raise HTTPException(401, "this service needs an API key: send it in the X-API-Key header")
    if not any(hmac.compare_digest(x_api_key.encode(), k.encode()) for k in settings.api_keys):
        raise HTTPException(401, "the X-API-Key is not one of this service's keys (ADAGRID_API_KEYS)")
    return hashlib.sha256(x_api_key.encode()).hexdigest()[:24]


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
ExecutorDep = Annotated[Executor, Depends(get_executor)]
OwnerDep = Annotated[str, Depends(get_owner)]
