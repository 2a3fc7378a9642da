from __future__ import annotations

from fastapi import APIRouter, Response

from service.api.deps import ExecutorDep, StoreDep
from service.schemas import HealthPublic, LivePublic

router = APIRouter(prefix="/v1", tags=["health"])


@router.get("/health", response_model=HealthPublic,
            responses={503: {"model": HealthPublic, "description": "degraded: Redis or every worker is out of reach, "
                                                                    "so no render can finish now"}})
def health(response: Response, store: StoreDep, executor: ExecutorDep) -> HealthPublic:
    """Readiness: Redis and the workers reachable, i.e. a render asked for now
    can finish (no API key needed).  503 with the same body when degraded, so
    a load balancer or compose healthcheck sees it; ``/v1/live`` answers
    whether the process itself is up."""
    redis = store.ping()
    workers = executor.health() if redis.get("reachable", True) else {"reachable": False}
    ok = redis.get("reachable", True) and workers.get("reachable", False)
    if not ok:
        response.status_code = 503
    return HealthPublic(status="ok" if ok else "degraded", mode=executor.mode, redis=redis, workers=workers)


@router.get("/live", response_model=LivePublic)
def live() -> LivePublic:
    """Liveness: 200 while this process serves requests, whatever Redis and
    the workers do (no API key needed)."""
    return LivePublic(status="alive")
