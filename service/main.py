"""Builds the FastAPI app: settings, the store and executor for the mode
(embedded without Redis, RQ workers with it), the routers and the error
handlers that turn every failure into JSON ``{"error", "detail"}``."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException
from starlette.routing import compile_path

from core import AdagridError, LimitError, ParamError, SceneError
from service.api.routes import batches, health, metrics, renders, scenes, accels, viewer
from service.settings import Settings, get_settings

log = logging.getLogger("adagrid.service")

_HTTP_ERRORS = {400: "bad_request", 401: "unauthorized", 404: "not_found", 405: "method_not_allowed",
                409: "conflict", 413: "payload_too_large", 415: "unsupported_media_type", 422: "invalid_request",
                429: "too_many_requests"}


def make_backend(settings: Settings):
    """(store, executor) for the settings' mode."""
    if settings.redis_url:
        from redis import Redis

        from service.queue import RQExecutor
        from service.store import RedisStore

        store = RedisStore(Redis.from_url(settings.redis_url), settings.key_prefix, settings.result_ttl_s,
                           settings.scene_ttl_s)
        return store, RQExecutor(store, settings)
    from service.executor import EmbeddedExecutor
    from service.store import MemoryStore

    store = MemoryStore(settings.scene_ttl_s, settings.result_ttl_s)
    return store, EmbeddedExecutor(store, settings)


def _error(status: int, error: str, detail, headers=None) -> JSONResponse:
    return JSONResponse({"error": error, "detail": detail}, status_code=status, headers=headers)


def _allowed(app, path: str) -> list[str]:
    """Every method the API serves at ``path``, from its OpenAPI paths.
    Starlette's 405 names the methods of the first route that matched the path
    only (GET for /v1/renders/{id}, which DELETE serves too)."""
    methods = set()
    for template, item in app.openapi()["paths"].items():
        if compile_path(template)[0].match(path):
            methods |= {m.upper() for m in item if m in ("get", "put", "post", "delete", "patch", "head", "options")}
    return sorted(methods)


def _response(description: str) -> dict:
    return {"description": description, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorPublic"}}}}


def _publish_errors(schema: dict, settings: Settings) -> None:
    """Make the OpenAPI document say what the handlers below send.  FastAPI
    publishes its own HTTPValidationError for 422, which this service never
    sends (``validation_error`` answers ErrorPublic); and the errors every
    route of a sort can send are added here rather than on every decorator:
    400 where there is a body to read; 401 (with ADAGRID_API_KEYS) and 503 (in
    Redis mode) on the routes of a tenant, those taking the X-API-Key header
    (service.api.deps.OwnerDep), which all read the store.  The key becomes a
    security scheme: a credential, not a parameter, ignored without keys."""
    for item in schema["paths"].values():
        for op in item.values():
            tenant = any(p["name"].lower() == "x-api-key" for p in op.get("parameters", []))
            responses = op.setdefault("responses", {})
            if "422" in responses:
                responses["422"] = _response("the request breaks the schema or a build parameter's range "
                                             "(detail: the fields), or names something core refuses")
            if "requestBody" in op:
                responses.setdefault("400", _response("the body cannot be read: not JSON, or a multipart "
                                                      "body without a boundary or with garbage"))
            op["parameters"] = [p for p in op.get("parameters", []) if p["name"].lower() != "x-api-key"]
            if not op["parameters"]:
                del op["parameters"]
            if settings.api_keys and tenant:
                op["security"] = [{"APIKey": []}]
                responses.setdefault("401", _response("no X-API-Key, or not one of ADAGRID_API_KEYS"))
            if settings.redis_url and tenant:
                responses.setdefault("503", _response("the service's Redis does not answer: retry shortly"))
    components = schema.setdefault("components", {})
    for name in ("HTTPValidationError", "ValidationError"):
        components.get("schemas", {}).pop(name, None)
    if settings.api_keys:
        components["securitySchemes"] = {"APIKey": {"type": "apiKey", "in": "header", "name": "X-API-Key"}}


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        app.state.executor.start()
        try:
            yield
        finally:
            app.state.executor.close()
            app.state.uploads.close()

    app = FastAPI(
        title="adagrid",
        summary="Exact ray tracing on adaptive grids, as a service: upload a scene once, render it many times.",
        version="0.1.0",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.store, app.state.executor = make_backend(settings)
    from service.scenes import UploadGate

    app.state.uploads = UploadGate(settings.max_parallel_uploads)
    for module in (scenes, renders, batches, health, metrics, accels, viewer):
        app.include_router(module.router)

    def openapi() -> dict:
        if app.openapi_schema is None:
            _publish_errors(FastAPI.openapi(app), settings)
        return app.openapi_schema

    app.openapi = openapi

    # Starlette's own exception, which FastAPI's subclasses: so the router's 404
    # and 405 and the multipart parser's 400 come out as JSON too.
    @app.exception_handler(HTTPException)
    async def http_error(request: Request, err: HTTPException):
        headers = dict(err.headers or {})
        detail = err.detail
        if err.status_code == 404 and detail == "Not Found":
            detail = f"no route {request.url.path}: the API is under /v1 (see /docs)"
        if err.status_code == 400 and detail == "There was an error parsing the body":  # FastAPI's
            detail = "the body cannot be read: send a JSON object as UTF-8 (Content-Type: application/json)"
        if err.status_code == 405:
            allowed = _allowed(app, request.url.path)
            headers["Allow"] = ", ".join(allowed)
            detail = f"{request.method} is not served at {request.url.path}; use {' or '.join(allowed)}"
        return _error(err.status_code, _HTTP_ERRORS.get(err.status_code, "error"), detail, headers or None)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, err: RequestValidationError):
        detail = [{"field": ".".join(str(p) for p in e["loc"]), "problem": e["msg"]} for e in err.errors()]
        return _error(422, "invalid_request", detail)

    @app.exception_handler(SceneError)
    async def scene_error(request: Request, err: SceneError):
        return _error(422, "scene_error", {"message": str(err), "path": err.path, "line": err.line,
                                           "entity": err.entity, "reason": err.reason})

    @app.exception_handler(LimitError)
    async def limit_error(request: Request, err: LimitError):
        setting = f"ADAGRID_{err.limit.upper()}" if err.limit in Settings.model_fields else None
        return _error(422, "limit_exceeded", {"message": str(err), "limit": err.limit, "setting": setting})

    @app.exception_handler(ParamError)
    async def param_error(request: Request, err: ParamError):
        # Shaped like validation_error's: the bounds are in the schema, core checks them.
        field = "body.accel.kind" if err.param is None else f"body.accel.params.{err.param}"
        return _error(422, "invalid_request", [{"field": field, "problem": str(err)}])

    @app.exception_handler(AdagridError)
    async def adagrid_error(request: Request, err: AdagridError):
        return _error(422, "invalid_request", str(err))

    if settings.redis_url:
        from redis.exceptions import ConnectionError as RedisConnectionError
        from redis.exceptions import TimeoutError as RedisTimeoutError

        @app.exception_handler(RedisConnectionError)
        @app.exception_handler(RedisTimeoutError)
        async def redis_down(request: Request, err: Exception):
            log.warning("Redis unavailable on %s %s: %s", request.method, request.url.path, err)
            return _error(503, "unavailable", "the service's Redis does not answer; retry shortly "
                                              "(GET /v1/health shows what is reachable)")

    @app.exception_handler(Exception)
    async def internal_error(request: Request, err: Exception):
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return _error(500, "internal_error", f"{type(err).__name__}; the service log has the details")

    return app
