"""Calls of the dispatcher API tests: the app on a tiny scenario, bodies, answer checks."""

from __future__ import annotations

import httpx
from dispatch_harness import PARAMS

from dispatcher.api.app import create_app
from dispatcher.api.settings import DispatcherSettings
from services.state.protocol import FleetStore

END_S = 3600.0
DIRECT_S = 300.0  # node 101 -> 104: three 100 s links
MAX_RIDE_S = DIRECT_S * (1.0 + PARAMS.max_detour)


def app_for(store: FleetStore, sc, **settings):
    opts = {"end_s": END_S, "repositioning": False, **settings}
    return create_app(DispatcherSettings(**opts), store=store, scenario=sc)


def ok(response: httpx.Response, status: int = 200) -> dict:
    assert response.status_code == status, response.text
    return response.json()


def refused(response: httpx.Response, status: int) -> str:
    assert response.status_code == status, response.text
    detail = response.json()["detail"]
    assert isinstance(detail, str)
    return detail


def trip(**kw) -> dict:
    return {"client_request_id": "trip-1", "origin": 101, "destination": 104, "time_s": 30.0, **kw}


def step(api: httpx.Client, now_s: float) -> dict:
    return ok(api.post("/clock", json={"now_s": now_s}))


def position(node: int, time_s: float) -> dict:
    return {"kind": "position", "node": node, "time_s": time_s}


def assigned_trip(api: httpx.Client) -> dict:
    """Vehicle 0 at node 100; request 0 (101 -> 104, 30 s) assigned in the batch at 60 s."""
    ok(api.post("/vehicles", json={"vehicle_id": 0, "node": 100}), 201)
    ok(api.post("/requests", json=trip()), 201)
    first = step(api, 0.0)
    assert first == {
        "now_s": 0.0,
        "batches": [
            {"batch_no": 0, "now_s": 0.0, "assigned": {}, "rejected": [], "reassigned": {},
             "duration_s": first["batches"][0]["duration_s"], "repositioning_s": None,
             "solver": {"assignment_ilps": 0, "assignment_time_limit": 0,
                        "assignment_feasible": 0, "assignment_unknown": 0,
                        "bundle_cap_vehicles": 0, "candidate_cap_vehicles": 0}},
        ],
        "schedules": {},
        "orders": [],
        "requests": None,
    }  # fmt: skip
    ok(api.post("/vehicles/0/events", json={"events": [position(100, 60.0)]}))
    return step(api, 60.0)
