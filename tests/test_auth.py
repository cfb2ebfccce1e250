"""Authentication and roles (dispatcher/api/auth.py): the 401/403 matrix per role and endpoint,
the object rules (a vehicle's own id, a rider's own requests), query tokens, revocation, the
OpenAPI scheme, --no-auth. On the memory store and a real Redis store."""

from __future__ import annotations

import re
from collections.abc import Iterator

import httpx
import pytest
from asgi_sync import sync_client
from auth_helpers import bearer, token_for
from dispatch_calls import app_for, ok, position, refused, trip
from dispatch_harness import tiny_scenario

from dispatcher.api.auth import BAD_TOKEN, NO_TOKEN, POLICY
from services.state.protocol import FleetStore
from services.state.tokens import Role, authenticate


@pytest.fixture
def sc():
    return tiny_scenario(6, [])


@pytest.fixture
def app(store: FleetStore, sc):
    return app_for(store, sc)


@pytest.fixture
def anon(app) -> Iterator[httpx.Client]:
    with sync_client(app, token=None) as client:
        yield client


@pytest.fixture
def operator(app) -> Iterator[httpx.Client]:
    with sync_client(app) as client:
        ok(client.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
        ok(client.post("/vehicles", json={"vehicle_id": 1, "node": 102}), 201)
        yield client


def client_of(app, role: str, vehicle_id: int | None = None) -> httpx.Client:
    return sync_client(app, token=token_for(app, role, vehicle_id=vehicle_id))


def api_routes(app) -> list[tuple[str, str]]:
    """Every (method, path template) the app serves, from its OpenAPI schema."""
    paths = app.openapi()["paths"]
    return sorted((method.upper(), path) for path, ops in paths.items() for method in ops)


def concrete(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "0", path)


def call(client: httpx.Client, method: str, path: str) -> httpx.Response:
    body = None if method in ("GET", "DELETE") else {}
    return client.request(method, concrete(path), json=body)


# -- every endpoint needs a token (default-deny) --------------------------------------------------


def test_every_route_but_healthz_refuses_a_missing_or_bad_token(app, anon) -> None:
    routes = api_routes(app)
    assert ("GET", "/healthz") in routes and len(routes) >= 12
    for method, path in routes:
        if (method, path) == ("GET", "/healthz"):
            assert anon.get("/healthz").status_code == 200
            continue
        r = call(anon, method, path)
        assert r.status_code == 401, (method, path, r.text)
        assert r.json() == {"detail": NO_TOKEN} and r.headers["www-authenticate"] == "Bearer"
        r = anon.request(method, concrete(path), headers=bearer("not-a-token"))
        assert (r.status_code, r.json()) == (401, {"detail": BAD_TOKEN}), (method, path)
        r = anon.request(method, concrete(path), headers={"Authorization": "Basic b3A6cGFzcw=="})
        assert r.status_code == 401, (method, path)


def test_every_route_the_policy_names_exists(app) -> None:
    """A policy entry for a route the app does not have is a promise nobody keeps (a vehicle
    token was allowed a `GET /vehicles/{vehicle_id}/schedule` that answered 404)."""
    assert set(POLICY) <= set(api_routes(app)), set(POLICY) - set(api_routes(app))


@pytest.mark.parametrize("role", ["vehicle", "rider"])
def test_a_route_no_policy_names_is_the_operators_alone(app, operator, role) -> None:
    with client_of(app, role, 0 if role == "vehicle" else None) as client:
        for method, path in api_routes(app):
            allowed = Role(role) in POLICY.get((method, path), frozenset())
            if (method, path) == ("GET", "/healthz") or allowed:
                continue
            r = call(client, method, path)
            assert r.status_code == 403, (method, path, r.text)
            expected = f"a {role} token may not call {method} {concrete(path)}"
            assert r.json() == {"detail": expected}


# -- vehicles ---------------------------------------------------------------------------------


def test_a_vehicle_token_reads_and_reports_only_its_own_vehicle(app, operator) -> None:
    mine = "a vehicle token may use only its own vehicle"
    with client_of(app, "vehicle", 0) as car:
        assert ok(car.get("/vehicles/0"))["vehicle_id"] == 0
        assert refused(car.get("/vehicles/1"), 403) == mine
        assert refused(car.get("/vehicles/7"), 403) == mine  # unknown: the same answer
        events = {"events": [position(100, 30.0)]}
        assert ok(car.post("/vehicles/0/events", json=events))["vehicle_id"] == 0
        assert refused(car.post("/vehicles/1/events", json=events), 403) == mine
        fleet = {"vehicles": [{"vehicle_id": 0, "events": [position(100, 40.0)]}]}
        assert ok(car.post("/vehicles/events", json=fleet)) == {"vehicles": 1, "events": 1}
        fleet["vehicles"].append({"vehicle_id": 1, "events": [position(102, 40.0)]})
        assert refused(car.post("/vehicles/events", json=fleet), 403) == mine
        assert ok(car.get("/clock"))["mode"] == "replay"
        assert refused(car.get("/vehicles"), 403) == "a vehicle token may not call GET /vehicles"
        assert car.post("/requests", json=trip()).status_code == 403
    # the refused fleet report stored nothing: vehicle 1 is where it was registered
    assert ok(operator.get("/vehicles/1"))["node"] == 102


# -- riders -----------------------------------------------------------------------------------


def test_a_rider_reads_and_cancels_only_the_requests_it_posted(app, operator) -> None:
    theirs = "this token may use only the requests it created"
    with client_of(app, "rider") as alice, client_of(app, "rider") as bob:
        a = ok(alice.post("/requests", json=trip(client_request_id="a-1")), 201)
        b = ok(bob.post("/requests", json=trip(client_request_id="b-1")), 201)
        assert ok(alice.get(f"/requests/{a['id']}"))["id"] == a["id"]
        assert refused(alice.get(f"/requests/{b['id']}"), 403) == theirs
        assert refused(alice.get("/requests/999"), 403) == theirs  # unknown: no difference
        assert refused(alice.delete(f"/requests/{b['id']}"), 403) == theirs
        assert ok(bob.get(f"/requests/{b['id']}"))["status"] == "pending"  # not cancelled
        assert ok(alice.delete(f"/requests/{a['id']}"))["status"] == "cancelled"
        # a client id is per token: another's is refused without showing its request
        again = alice.post("/requests", json=trip(client_request_id="b-1"))
        assert refused(again, 409) == (
            "client_request_id='b-1': taken by another client; choose another (a UUID)"
        )
        assert ok(alice.post("/requests", json=trip(client_request_id="a-1")))["id"] == a["id"]
        bulk = ok(alice.post("/requests/bulk", json={"requests": [trip(client_request_id="a-2")]}))
        c = bulk["results"][0]["request"]["id"]
        assert refused(bob.get(f"/requests/{c}"), 403) == theirs
        assert ok(alice.get(f"/requests/{c}"))["client_request_id"] == "a-2"
        assert ok(alice.get("/clock"))["batch_no"] is None
        assert alice.get("/vehicles/0").status_code == 403
        assert alice.post("/clock", json={"now_s": 0.0}).status_code == 403
    # the operator sees everything, and a 404 for what does not exist
    assert ok(operator.get(f"/requests/{b['id']}"))["id"] == b["id"]
    assert refused(operator.get("/requests/999"), 404) == "request_id=999: unknown request"


# -- how tokens are given and taken back ------------------------------------------------------


def test_get_takes_the_token_as_a_query_parameter_other_methods_do_not(app, anon) -> None:
    token = token_for(app, "operator")
    assert anon.get("/vehicles", params={"access_token": token}).status_code == 200
    r = anon.post("/vehicles", params={"access_token": token}, json={"vehicle_id": 5, "node": 100})
    assert r.status_code == 401


def test_a_revoked_token_is_refused_at_once(app, store: FleetStore, anon) -> None:
    token = token_for(app, "operator")
    assert anon.get("/clock", headers=bearer(token)).status_code == 200
    record = authenticate(store.tokens, token)
    assert record is not None and store.tokens.revoke_token(record.token_id)
    assert refused(anon.get("/clock", headers=bearer(token)), 401) == BAD_TOKEN


def test_the_openapi_schema_shows_the_bearer_scheme(anon) -> None:
    schema = ok(anon.get("/openapi.json"))
    assert schema["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    assert schema["paths"]["/requests"]["post"]["security"] == [{"HTTPBearer": []}]
    assert "security" not in schema["paths"]["/healthz"]["get"]


def test_without_auth_every_caller_is_an_operator(store: FleetStore, sc) -> None:
    with sync_client(app_for(store, sc, auth=False), token=None) as client:
        assert ok(client.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
        assert ok(client.get("/vehicles/0"))["vehicle_id"] == 0


@pytest.mark.parametrize("host", ["0.0.0.0", "10.1.2.3", "::", "example.org"])
def test_no_auth_is_refused_off_loopback_in_one_line(host, capsys) -> None:
    from simulator_client.cli.main import main

    argv = ["dispatcher", "--scenario", "fleetpy-example", "--host", host, "--no-auth"]
    assert main(argv) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"ridepool: error: --no-auth with --host {host}: serving without tokens is allowed only "
        "on a loopback address (127.0.0.1, ::1, localhost)"
    ]


def test_loopback_hosts() -> None:
    from dispatcher.api.cli import is_loopback

    assert all(is_loopback(h) for h in ("127.0.0.1", "127.9.9.9", "::1", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "::", "192.168.1.2", "host.lan"))
