"""``GET /metrics``: Prometheus text format (service.metrics), no API key:
operator figures, summed over every tenant, naming none."""

from __future__ import annotations

import threading

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.metrics import registry
from service.schemas import ErrorPublic

router = APIRouter(tags=["metrics"])
_LOCK = threading.Lock()


def _registry(request: Request):
    state = request.app.state
    with _LOCK:  # one registry per app, made at its first scrape
        if getattr(state, "metrics_registry", None) is None:
            state.metrics_registry = registry(state.executor)
        return state.metrics_registry


@router.get("/metrics", response_class=Response, responses={
    200: {"content": {"text/plain": {}}, "description": "Prometheus text exposition format"},
    503: {"model": ErrorPublic, "description": "Redis mode: the service's Redis does not answer"}})
def metrics(request: Request) -> Response:
    """Renders by status, tiles traced and tile seconds, accel builds and
    cache hits, build seconds, queue depth, live workers and rays per second.
    In Redis mode the counts are every worker's (one hash in Redis)."""
    return Response(generate_latest(_registry(request)), media_type=CONTENT_TYPE_LATEST)
