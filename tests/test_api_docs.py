"""The API's docs: /docs and /redoc load nothing from outside the server (fastapi-offline's
assets), every wire field is described, /healthz and /metrics have their own tag, and the
examples of the schema succeed against the default scenario (chicago)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from asgi_sync import sync_client
from dispatch_calls import app_for, ok
from dispatch_harness import tiny_scenario

from services.state.memory import MemoryFleetStore

URL_ATTR = re.compile(r"""(?:src|href|url)\s*[=:]\s*['"]([^'"]+)['"]""")
ABSOLUTE = re.compile(r"""(?:https?:)?//[\w.-]+""")


@pytest.fixture(scope="module")
def api() -> Iterator[httpx.Client]:
    with sync_client(app_for(MemoryFleetStore(), tiny_scenario(6, []))) as client:
        yield client


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_the_docs_pages_load_only_the_servers_own_assets(api: httpx.Client, page: str) -> None:
    response = api.get(page)
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/html")
    html = response.text
    assert ABSOLUTE.findall(html) == []  # no http(s):// nor protocol-relative //host anywhere
    urls = set(URL_ATTR.findall(html))
    assert {"/openapi.json"} < urls  # the schema, and the assets:
    assets = urls - {"/openapi.json"}
    assert assets and all(u.startswith("/static-offline-docs/") for u in assets), urls
    for url in sorted(urls):
        asset = api.get(url)
        assert asset.status_code == 200, url
        assert len(asset.content) > 100, url


def test_the_swagger_page_loads_the_swagger_bundle(api: httpx.Client) -> None:
    html = api.get("/docs").text
    assert "/static-offline-docs/swagger-ui-bundle.js" in html
    assert "/static-offline-docs/swagger-ui.css" in html
    assert "/static-offline-docs/redoc.standalone.js" in api.get("/redoc").text


def _undescribed(schema: dict[str, Any]) -> list[str]:
    missing = []
    for name, component in schema["components"]["schemas"].items():
        if name in ("HTTPValidationError", "ValidationError"):
            continue  # FastAPI's own (our 422s have another shape, docs/SERVICES.md)
        for field, prop in component.get("properties", {}).items():
            if not prop.get("description"):
                missing.append(f"{name}.{field}")
    for path, item in schema["paths"].items():
        for method, op in item.items():
            for param in op.get("parameters", []):
                if not (param.get("description") or param.get("schema", {}).get("description")):
                    missing.append(f"{method.upper()} {path} ?{param['name']}")
    return missing


def test_every_field_and_parameter_is_described(api: httpx.Client) -> None:
    schema = ok(api.get("/openapi.json"))
    assert _undescribed(schema) == []


def test_health_and_metrics_have_their_own_tag(api: httpx.Client) -> None:
    paths = ok(api.get("/openapi.json"))["paths"]
    assert paths["/healthz"]["get"]["tags"] == ["operations"]
    assert paths["/metrics"]["get"]["tags"] == ["operations"]
    assert paths["/clock"]["post"]["tags"] == ["clock"]
    assert paths["/network/nodes"]["get"]["tags"] == ["network"]
    tagged = {t for item in paths.values() for op in item.values() for t in op["tags"]}
    assert tagged == {"requests", "vehicles", "clock", "network", "map", "operations"}


def examples(schema: dict[str, Any], name: str) -> dict[str, Any]:
    (example,) = schema["components"]["schemas"][name]["examples"]
    return example  # type: ignore[no-any-return]


@pytest.mark.slow
def test_the_examples_succeed_against_the_default_scenario() -> None:
    from services.scenario_build import ScenarioConfig, build_scenario

    app = app_for(MemoryFleetStore(), build_scenario(ScenarioConfig()), end_s=86400.0)
    with sync_client(app) as api:
        schema = ok(api.get("/openapi.json"))
        vehicle = ok(api.post("/vehicles", json=examples(schema, "VehicleCreate")), 201)
        assert (vehicle["node"], vehicle["lat"], vehicle["lon"]) == (4374, 41.882973, -87.6249881)
        request = ok(api.post("/requests", json=examples(schema, "RequestCreate")), 201)
        assert (request["origin"], request["destination"]) == (2775, 5839)
        ok(api.post("/vehicles/0/events", json=examples(schema, "VehicleEvents")))
        ok(api.post("/vehicles/events", json=examples(schema, "FleetEvents")))
        answer = ok(api.post("/clock", json=examples(schema, "ClockAdvance")))
        assert answer["batches"][-1]["assigned"] == {"0": 0}
        (bbox,) = schema["paths"]["/network/nodes"]["get"]["parameters"][0]["schema"]["examples"]
        loop = api.get("/network/nodes", params={"bbox": bbox})
        assert loop.status_code == 200 and len(loop.json()["features"]) > 10
        ok(api.get("/zones"))
        network = ok(api.get("/network"))
        assert (network["crs"], network["node_count"]) == ("EPSG:4326", 2167)
