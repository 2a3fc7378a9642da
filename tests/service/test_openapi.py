"""The API contract: the OpenAPI document publishes every bound that is
checked (build parameters from core's specs, the render options, the camera),
every error a route sends has the shape published for it, and schemathesis
(all checks) finds nothing against the embedded app, with and without API keys."""

from __future__ import annotations

import json
import math
import sys
import tomllib
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import CHECKS, load_all_checks
from schemathesis.config import SchemathesisConfig
from schemathesis.specs.openapi.checks import positive_data_acceptance

from core.accel.params import Choice, Flag, Number, Whole
from core.accel.factory import BUILDERS, accel_params, param_specs, params_schema, resolve_params
from core.errors import ParamError
from core.render.options import MAX_DEPTH_LIMIT, MAX_SAMPLES, MAX_SPACING
from service.main import create_app
from service.schemas import MAX_COUNT, ErrorPublic
from service.settings import Settings
from tests.service.conftest import SCENE, make_client

ROOT = Path(__file__).resolve().parents[2]


def upload(client, data=SCENE, filename="scene.nff", headers=None):
    return client.post(f"/v1/scenes?filename={filename}", content=data, headers=headers)


def beyond(spec) -> list:
    """Values just outside what ``spec`` accepts, and of the wrong type."""
    if isinstance(spec, Number):
        out = ["2"]  # a string is not a number, even when it reads as one
        out += [spec.gt] if spec.gt is not None else []
        out += [spec.ge - abs(spec.ge) * 1e-9 - 1e-9] if spec.ge is not None else []
        out += [spec.lt] if spec.lt is not None else []
        out += [spec.le + abs(spec.le) * 1e-9 + 1e-9] if spec.le is not None else []
        return out
    if isinstance(spec, Whole):
        return [spec.lo - 1, spec.hi + 1, spec.lo + 0.5, "1"]
    if isinstance(spec, Flag):
        return [2, "yes", 0.5]
    if isinstance(spec, Choice):
        return ["no-such-" + spec.choices[0], 1]
    raise AssertionError(f"a new kind of spec, {type(spec).__name__}: teach beyond() its edges")


def edges(spec) -> list:
    """The values at the edges of what ``spec`` accepts."""
    if isinstance(spec, Number):
        return [v for v in (spec.ge, spec.le) if v is not None] + [
            spec.gt + max(abs(spec.gt) * 1e-9, 1e-9) if spec.gt is not None else None,
            spec.lt - max(abs(spec.lt) * 1e-9, 1e-9) if spec.lt is not None else None]
    if isinstance(spec, Whole):
        return [spec.lo, spec.hi, float(spec.lo)]
    if isinstance(spec, Flag):
        return [True, False, 0, 1]
    if isinstance(spec, Choice):
        return list(spec.choices)
    raise AssertionError(f"a new kind of spec, {type(spec).__name__}: teach edges() its edges")


#: (kind, parameter name, spec) for every build parameter of every kind.
PARAMS = [(kind, name, spec) for kind in sorted(BUILDERS) for name, spec in param_specs(kind).items()]


def test_every_build_parameter_has_a_spec_and_a_published_range():
    for kind in BUILDERS:
        assert set(param_specs(kind)) == set(accel_params(kind))
    assert {kind for kind, _, _ in PARAMS} == set(BUILDERS) - {"brute"}  # brute takes nothing
    with make_client() as c:
        published = c.get("/openapi.json").json()["components"]["schemas"]["AccelCreate"]["anyOf"]
    by_kind = {v["properties"]["kind"].get("const"): v["properties"]["params"] for v in published}
    assert set(by_kind) == set(BUILDERS) | {None}  # one variant per kind, and one for the default kind
    for kind in BUILDERS:
        assert by_kind[kind] == params_schema(kind) and by_kind[kind]["additionalProperties"] is False
        for name, default in accel_params(kind).items():
            prop = by_kind[kind]["properties"][name]
            assert prop["default"] == default, (kind, name)
            spec = param_specs(kind)[name]
            if isinstance(spec, Number):
                assert {"minimum", "exclusiveMinimum"} & set(prop), (kind, name)  # every number is bounded below
            if isinstance(spec, Whole):
                assert (prop["minimum"], prop["maximum"]) == (spec.lo, spec.hi)


@pytest.mark.parametrize("kind,name,spec", PARAMS, ids=[f"{k}.{n}" for k, n, _ in PARAMS])
def test_the_edges_of_each_published_range_are_accepted(kind, name, spec):
    for value in edges(spec):
        if value is not None:
            resolve_params(kind, {name: value})
    for value in beyond(spec):
        with pytest.raises(ParamError) as err:
            resolve_params(kind, {name: value})
        assert err.value.param == name and name in str(err.value)


def test_every_build_parameter_out_of_range_is_422_naming_the_field(client):
    sid = upload(client).json()["scene_id"]
    cases = [(kind, name, value) for kind, name, spec in PARAMS for value in beyond(spec) + [math.nan]]
    cases += [(kind, "no_such_param", 1) for kind in BUILDERS]
    for kind, name, value in cases:
        body = json.dumps({"accel": {"kind": kind, "params": {name: value}}})  # NaN too, as Python's json writes it
        resp = client.post(f"/v1/scenes/{sid}/renders", content=body, headers={"content-type": "application/json"})
        assert resp.status_code == 422, (kind, name, value, resp.text)
        body = ErrorPublic.model_validate(resp.json())
        assert body.error == "invalid_request"
        [problem] = body.detail
        assert problem.field == f"body.accel.params.{name}", (kind, name, value, problem)
        assert name in problem.problem
    resp = client.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": "octree"}})
    assert resp.status_code == 422
    [problem] = ErrorPublic.model_validate(resp.json()).detail
    assert problem.field == "body.accel.kind" and "choose one of" in problem.problem
    assert client.app.state.store._renders == {}  # nothing was queued


def test_render_request_fields_publish_their_bounds(client):
    schemas = client.get("/openapi.json").json()["components"]["schemas"]

    def bounds(model, field):
        prop = schemas[model]["properties"][field]
        prop = next((p for p in prop.get("anyOf", [prop]) if p.get("type") != "null"), prop)
        return {k: prop.get(k) for k in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")}

    assert bounds("RenderCreate", "tile_size") == {"minimum": 8, "maximum": 1024, "exclusiveMinimum": None,
                                                    "exclusiveMaximum": None}
    for model in ("RenderCreate", "OptionsCreate"):
        assert bounds(model, "samples")["maximum"] == MAX_SAMPLES and bounds(model, "samples")["minimum"] == 1
        assert bounds(model, "spacing")["maximum"] == MAX_SPACING
        assert bounds(model, "threshold")["minimum"] == 0
    assert bounds("OptionsCreate", "max_depth") == {"minimum": 1, "maximum": MAX_DEPTH_LIMIT,
                                                     "exclusiveMinimum": None, "exclusiveMaximum": None}
    assert bounds("OptionsCreate", "ambient")["minimum"] == 0
    assert schemas["OptionsCreate"]["additionalProperties"] is False
    assert bounds("CameraCreate", "angle") == {"minimum": None, "maximum": None, "exclusiveMinimum": 0,
                                               "exclusiveMaximum": 180}
    for field in ("width", "height"):
        assert bounds("CameraCreate", field)["minimum"] == 1
        assert bounds("CameraCreate", field)["maximum"] == MAX_COUNT  # so no schema-valid edge overflows the parse
    assert schemas["OrbitCreate"]["properties"]["frames"]["maximum"] == MAX_COUNT
    eye = schemas["CameraCreate"]["properties"]["from"]["anyOf"][0]["prefixItems"][0]
    assert eye["minimum"] < 0 < eye["maximum"]  # finite and within the scenes' bound


def test_render_options_out_of_range_are_422_naming_the_field(client):
    sid = upload(client).json()["scene_id"]
    for body, field in [({"options": {"max_depth": MAX_DEPTH_LIMIT + 1}}, "body.options.max_depth"),
                        ({"options": {"ambient": -1}}, "body.options.ambient"),
                        ({"options": {"colour": 1}}, "body.options.colour"),
                        ({"samples": MAX_SAMPLES + 1}, "body.samples"),
                        ({"camera": {"from": [1e300, 0, 0]}}, "body.camera.from.0"),
                        ({"camera": {"width": 1e300}}, "body.camera.width"),
                        ({"camera": {"height": MAX_COUNT + 1}}, "body.camera.height")]:
        resp = client.post(f"/v1/scenes/{sid}/renders", json=body)
        assert resp.status_code == 422, (body, resp.text)
        fields = [p.field for p in ErrorPublic.model_validate(resp.json()).detail]
        assert field in fields, (body, fields)


def test_422_and_every_error_are_published_as_sent():
    """FastAPI publishes HTTPValidationError for 422; the service sends
    ErrorPublic, so that is what the document says, everywhere."""
    with make_client(api_keys=["k1"]) as c:
        doc = c.get("/openapi.json").json()
    assert not {"HTTPValidationError", "ValidationError"} & set(doc["components"]["schemas"])
    assert doc["components"]["securitySchemes"]["APIKey"] == {"type": "apiKey", "in": "header", "name": "X-API-Key"}
    error = {"$ref": "#/components/schemas/ErrorPublic"}
    ops = {f"{m.upper()} {p}": op for p, item in doc["paths"].items() for m, op in item.items()}
    for label, op in ops.items():
        for status, resp in op["responses"].items():
            if status.startswith("4"):
                assert resp["content"]["application/json"]["schema"] == error, (label, status)
        assert all(p["name"].lower() != "x-api-key" for p in op.get("parameters", [])), label
    tenant = {label for label, op in ops.items() if "security" in op}
    assert tenant == set(ops) - {"GET /v1/health", "GET /v1/live", "GET /metrics"}
    for label in tenant:
        assert "401" in ops[label]["responses"], label
    for label in ("POST /v1/scenes", "POST /v1/scenes/{scene_id}/renders"):
        assert "400" in ops[label]["responses"] and "422" in ops[label]["responses"]
    assert {"413", "429"} <= set(ops["POST /v1/scenes"]["responses"])
    assert "409" in ops["DELETE /v1/renders/{render_id}"]["responses"]


def test_redis_mode_documents_503_on_every_tenant_route():
    """The document only: building the app opens no connection to Redis."""
    from tests.worker.conftest import REDIS_URL, RUN_PREFIX

    app = create_app(Settings(redis_url=REDIS_URL, key_prefix=RUN_PREFIX))
    doc = app.openapi()
    for path, item in doc["paths"].items():
        for method, op in item.items():
            if path not in ("/v1/health", "/v1/live"):
                assert "503" in op["responses"], (method, path)
    assert "503" in doc["paths"]["/v1/health"]["get"]["responses"]  # degraded: HealthPublic


# -- mesh text that is not UTF-8 ------------------------------------------------------------
#: An OFF file with a latin-1 comment (0xe9, 'é'): trimesh decodes it with charset_normalizer.
LATIN1_OFF = b"OFF\n# caf\xe9\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
LATIN1_STL = (b"solid t\n# caf\xe9\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
              b"vertex 0 1 0\nendloop\nendfacet\nendsolid t\n")
LATIN1_PLY = (b"ply\nformat ascii 1.0\ncomment caf\xe9\nelement vertex 3\nproperty float x\nproperty float y\n"
              b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
              b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")


def test_non_utf8_meshes_are_read_and_the_decoder_is_a_declared_dependency(client):
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert any(d.startswith("charset-normalizer") for d in deps)
    for name, data in (("x.off", LATIN1_OFF), ("x.stl", LATIN1_STL)):
        resp = upload(client, data, name)
        assert resp.status_code in (200, 201), resp.text
        assert resp.json()["n_triangles"] == 1
    # PLY headers are read as UTF-8 only: a clear 422 naming the file and the byte
    resp = upload(client, LATIN1_PLY, "x.ply")
    assert resp.status_code == 422 and resp.json()["error"] == "scene_error", resp.text
    assert resp.json()["detail"]["path"] == "x.ply" and "not UTF-8 (byte 0xe9" in resp.json()["detail"]["message"]


def test_a_missing_decoder_is_a_422_naming_the_file_not_a_500(client, monkeypatch):
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)  # what an install without it does
    resp = upload(client, LATIN1_OFF, "x.off")
    assert resp.status_code == 422, resp.text
    detail = resp.json()["detail"]
    assert resp.json()["error"] == "scene_error" and detail["path"] == "x.off"
    assert "'charset_normalizer'" in detail["message"] and "install" in detail["message"]


# -- schemathesis ------------------------------------------------------------------------------
load_all_checks()
#: ``--checks all``: every check schemathesis has.
ALL_CHECKS = list(CHECKS.get_all())
KEY = "schemathesis-key"


def _served(config: dict | None = None, **overrides):
    """An embedded app for schemathesis, and its schema.  Its lifespan is
    answered here and never reaches the app: schemathesis ends an ASGI app's
    lifespan after each operation's test and starts it again for the next,
    and the app's pools, closed at the end of its lifespan, do not start
    twice (a server runs one lifespan per app).  ``_close_served`` closes them."""
    app = create_app(Settings(**{"redis_url": None, "threads": 1, **overrides}))

    async def asgi(scope, receive, send):
        if scope["type"] == "lifespan":
            while (message := await receive())["type"] != "lifespan.shutdown":
                await send({"type": "lifespan.startup.complete"})
            await send({"type": "lifespan.shutdown.complete"})
            return
        await app(scope, receive, send)

    SERVED.append(app)
    config = SchemathesisConfig.from_dict(config or {})
    return schemathesis.openapi.from_asgi("/openapi.json", asgi, config=config)


SERVED: list = []


@pytest.fixture(scope="module", autouse=True)
def _close_served():
    yield
    for app in SERVED:
        app.state.executor.close()
        app.state.uploads.close()


def _scene_file_positive_data_acceptance(ctx, response, case):
    """positive_data_acceptance, except that a scene upload may be refused as
    not a scene: the request body is published as any bytes (format: binary),
    which is all a JSON Schema can say of an NFF, OBJ or mesh file, so bytes
    the schema allows can still be no scene (422 scene_error, or
    limit_exceeded for a polygon over the vertex limit).  Every other status
    is still checked; every other operation gets the check unchanged."""
    if case.operation.label == "POST /v1/scenes" and response.status_code == 422 and \
            response.json().get("error") in ("scene_error", "limit_exceeded"):
        return None
    return positive_data_acceptance(ctx, response, case)


CHECKS_RUN = [c for c in ALL_CHECKS if c is not positive_data_acceptance] + [_scene_file_positive_data_acceptance]
#: Bounded and repeatable: a fixed number of examples per operation, derandomized, no example database.
BOUNDED = settings(max_examples=25, derandomize=True, deadline=None, database=None,
                   suppress_health_check=list(HealthCheck))


@_served().parametrize()
@BOUNDED
def test_schemathesis_finds_nothing(case):
    case.call_and_validate(checks=CHECKS_RUN)


# The key through the published security scheme, so schemathesis knows it
# for what it is (negative cases drop it; ignored_auth tries without it).
@_served({"auth": {"openapi": {"APIKey": {"api_key": KEY}}}}, api_keys=[KEY, "another-key"]).parametrize()
@BOUNDED
def test_schemathesis_finds_nothing_with_api_keys(case):
    response = case.call_and_validate(checks=CHECKS_RUN)
    if response.request.headers.get("X-API-Key") == KEY:  # the key reached the service, and was taken
        assert response.status_code != 401, response.text

