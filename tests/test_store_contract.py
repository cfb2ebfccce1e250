"""The FleetStore contract, part 1: requests, vehicles and batches; run against the memory store
and a Redis store on a real server (part 2: test_store_contract_control.py)."""

from __future__ import annotations

from dataclasses import replace

import pytest
from conftest import StoreCase
from fleet_records import (
    AWKWARD_S,
    S,
    add,
    assign,
    new_record,
    store_state,
    to,
    two_vehicles_three_requests,
    vehicle,
    with_schedule,
)

from services.ids import NodeId, RequestId, VehicleId
from services.state.memory import MemoryFleetStore
from services.state.protocol import (
    DuplicateRequest,
    FleetStore,
    IllegalTransition,
    StaleWrite,
    UnknownRequest,
    UnknownVehicle,
)
from services.state.records import (
    RequestRecord,
    StatusUpdate,
)

# -- requests ------------------------------------------------------------------------------------


def test_add_request_is_idempotent_on_client_request_id(store: FleetStore) -> None:
    first = add(store, "trip-17")
    again, created = store.add_request(new_record(store.next_request_id(), "trip-17", 999.0))
    assert (again, created) == (first, False)
    assert store.requests(S.PENDING) == [first]
    with pytest.raises(UnknownRequest, match="unknown request_id=1"):
        store.get_request(RequestId(1))
    # the first answer stands even after the request moved on
    store.upsert_vehicle(vehicle(0))
    assigned = store.set_request_status(assign(0, 0))
    assert store.add_request(new_record(store.next_request_id(), "trip-17")) == (assigned, False)


def test_add_request_refuses_a_stored_id_and_non_pending(store: FleetStore) -> None:
    add(store, "a")
    with pytest.raises(DuplicateRequest, match="request_id=0 is already stored"):
        store.add_request(new_record(0, "b"))
    with pytest.raises(ValueError, match="status='assigned', a new request must be 'pending'"):
        store.add_request(replace(new_record(5, "c"), status=S.ASSIGNED))
    with pytest.raises(ValueError, match="client_request_id=''"):
        store.add_request(new_record(6, ""))
    assert [r.client_request_id for r in store.requests(S.PENDING)] == ["a"]


def test_request_ids_are_monotone_across_a_restart(case: StoreCase) -> None:
    ids = [case.store.next_request_id() for _ in range(3)]
    ids += [case.reopen().next_request_id() for _ in range(2)]
    assert ids == [0, 1, 2, 3, 4]


def test_next_request_ids_reserves_consecutive_ids(case: StoreCase) -> None:
    store = case.store
    assert store.next_request_ids(3) == [0, 1, 2]
    assert store.next_request_id() == 3
    assert store.next_request_ids(0) == []
    assert store.next_request_ids(1) == [4]
    with pytest.raises(ValueError, match="count=-1: must be an int >= 0"):
        store.next_request_ids(-1)
    assert case.reopen().next_request_ids(2) == [5, 6]
    assert store.next_request_id() == 7


def test_get_requests_in_the_order_given(store: FleetStore) -> None:
    r0, r1, r2 = (add(store, f"c{i}", time_s=100.0 + i) for i in range(3))
    store.upsert_vehicle(vehicle(0))
    r1 = store.set_request_status(assign(1, 0))
    ids = [RequestId(i) for i in (2, 0, 2, 1)]
    assert store.get_requests(ids) == [r2, r0, r2, r1]
    assert store.get_requests([]) == []
    with pytest.raises(UnknownRequest, match="get_requests: unknown request_id=7") as err:
        store.get_requests([RequestId(1), RequestId(7), RequestId(9)])
    assert err.value.request_id == 7
    with pytest.raises(KeyError):
        store.get_requests([RequestId(9)])


def _bulk(ids: list[RequestId], client_ids: list[str]) -> list[RequestRecord]:
    return [
        new_record(rid, cid, time_s=100.0 + i)
        for i, (rid, cid) in enumerate(zip(ids, client_ids, strict=True))
    ]


def test_add_requests_in_order_and_idempotent_within_and_across_calls(store: FleetStore) -> None:
    records = _bulk(store.next_request_ids(4), ["a", "b", "a", "c"])
    (a, a_new), (b, b_new), (a2, a2_new), (c, c_new) = store.add_requests(records)
    assert (a_new, b_new, a2_new, c_new) == (True, True, False, True)
    assert (a, b, c) == (records[0], records[1], records[3])
    assert a2 == a  # the second "a" gets the first one's record, as a second add_request would
    assert store.requests(S.PENDING) == [a, b, c]
    with pytest.raises(UnknownRequest, match="unknown request_id=2"):  # nothing written for it
        store.get_request(RequestId(2))
    # the same call again creates nothing; a stored client id answers in its current status
    assert store.add_requests(records) == [(a, False), (b, False), (a, False), (c, False)]
    store.upsert_vehicle(vehicle(0))
    b = store.set_request_status(assign(1, 0))
    d, e = _bulk(store.next_request_ids(2), ["d", "b"])
    assert store.add_requests([d, e]) == [(d, True), (b, False)]
    assert store.find_request("d") == d
    assert store.add_requests([]) == []
    assert [r.id for r in store.requests(S.PENDING)] == [0, 3, 4]


def test_add_requests_equals_sequential_add_request(store: FleetStore) -> None:
    """Mixed items (new, repeats within the call and of stored requests) against the memory
    store taking them one `add_request` at a time."""
    sequential = MemoryFleetStore()
    for s in (store, sequential):
        s.upsert_vehicle(vehicle(0))
        for cid in ("old-0", "old-1"):
            add(s, cid)
        s.set_request_status(assign(1, 0))
    ids = store.next_request_ids(6)
    assert sequential.next_request_ids(6) == ids
    records = _bulk(ids, ["n0", "old-1", "n1", "n0", "old-0", "n2"])
    bulk = store.add_requests(records)
    assert bulk == [sequential.add_request(r) for r in records]
    assert [created for _, created in bulk] == [True, False, True, False, False, True]
    assert store_state(store) == store_state(sequential)
    for cid in ("n0", "n1", "n2", "old-0", "old-1"):
        assert store.find_request(cid) == sequential.find_request(cid)


@pytest.mark.parametrize(
    ("bad", "error", "message"),
    [
        (replace(new_record(7, "bad"), status=S.ASSIGNED), ValueError, "status='assigned'"),
        (new_record(7, ""), ValueError, "client_request_id=''"),
        (new_record(7, "bad", time_s=float("inf")), ValueError, "time_s=inf"),
        (new_record(0, "bad"), DuplicateRequest, "request_id=0 is already stored"),
        (new_record(5, "bad"), DuplicateRequest, "request_id=5 is already stored"),
    ],
)
def test_a_refused_add_requests_writes_nothing(
    store: FleetStore, bad: RequestRecord, error: type[Exception], message: str
) -> None:
    """One refused item refuses the whole call: the good items before and after it too.
    (Id 0 is stored under another client id; id 5 is the first good item's, in this call.)"""
    add(store, "stored")
    before = store_state(store)
    good = _bulk([RequestId(5), RequestId(6)], ["good-5", "good-6"])
    with pytest.raises(error, match=message):
        store.add_requests([good[0], bad, good[1]])
    assert store_state(store) == before
    assert store.find_request("good-5") is store.find_request("bad") is None
    assert [created for _, created in store.add_requests(good)] == [True, True]


def test_lifecycle_history_and_status_index(store: FleetStore) -> None:
    store.upsert_vehicle(vehicle(0))
    r0, r1, r2 = (add(store, f"c{i}", time_s=100.0 + i) for i in range(3))
    assert [r.id for r in store.requests(S.PENDING)] == [0, 1, 2]
    a = store.set_request_status(assign(1, 0, at_s=120.0, eta_s=AWKWARD_S))
    assert (a.status, a.vehicle_id, a.pickup_eta_s) == (S.ASSIGNED, 0, AWKWARD_S)
    store.set_request_status(to(2, S.REJECTED, 120.0))
    store.set_request_status(to(1, S.PICKED_UP, 180.5))
    done = store.set_request_status(to(1, S.DELIVERED, 400.25))
    assert done.history == (
        (S.PENDING, 101.0),
        (S.ASSIGNED, 120.0),
        (S.PICKED_UP, 180.5),
        (S.DELIVERED, 400.25),
    )
    assert (done.entered_s(S.PICKED_UP), done.vehicle_id) == (180.5, 0)
    assert store.get_request(RequestId(1)) == done
    assert [r.id for r in store.requests(S.PENDING)] == [0]
    assert [r.id for r in store.requests(S.DELIVERED)] == [1]
    assert [r.id for r in store.requests(S.REJECTED)] == [2]
    assert store.requests(S.ASSIGNED) == []


@pytest.mark.parametrize(
    ("path", "bad", "message"),
    [
        (
            [assign(0, 0), to(0, S.PICKED_UP, 150.0)],
            to(0, S.CANCELLED, 160.0),
            "request 0: illegal transition picked_up -> cancelled",
        ),
        (
            [to(0, S.REJECTED, 120.0)],
            assign(0, 0),
            "request 0: illegal transition rejected -> assigned",
        ),
        ([], to(0, S.PICKED_UP, 150.0), "request 0: illegal transition pending -> picked_up"),
        (
            [assign(0, 0), to(0, S.PICKED_UP, 150.0), to(0, S.DELIVERED, 300.0)],
            to(0, S.CANCELLED, 310.0),
            "request 0: illegal transition delivered -> cancelled",
        ),
        (
            [assign(0, 0)],
            StatusUpdate(RequestId(0), S.PICKED_UP, 150.0, VehicleId(1)),
            "assigned -> picked_up: vehicle_id=1, the request is with vehicle 0",
        ),
    ],
)
def test_illegal_transitions_are_refused_by_name(
    store: FleetStore, path: list[StatusUpdate], bad: StatusUpdate, message: str
) -> None:
    store.upsert_vehicle(vehicle(0))
    store.upsert_vehicle(vehicle(1))
    add(store, "c0")
    for update in path:
        store.set_request_status(update)
    before = store.get_request(RequestId(0))
    with pytest.raises(IllegalTransition, match=message) as err:
        store.set_request_status(bad)
    assert (err.value.request_id, err.value.to_status) == (0, bad.status)
    assert store.get_request(RequestId(0)) == before


def test_a_repeated_update_is_a_no_op_and_reassignment_is_allowed(store: FleetStore) -> None:
    store.upsert_vehicle(vehicle(0))
    store.upsert_vehicle(vehicle(1))
    add(store, "c0")
    first = store.set_request_status(assign(0, 0, at_s=120.0))
    assert store.set_request_status(assign(0, 0, at_s=180.0)) == first
    moved = store.set_request_status(assign(0, 1, at_s=180.0, eta_s=240.0))
    assert (moved.vehicle_id, moved.pickup_eta_s, moved.history[-1]) == (
        1,
        240.0,
        (S.ASSIGNED, 180.0),
    )


def test_unknown_ids(store: FleetStore) -> None:
    add(store, "c0")
    with pytest.raises(UnknownVehicle, match="request 0 assigned to unknown vehicle_id=7"):
        store.set_request_status(assign(0, 7))
    with pytest.raises(UnknownRequest, match="unknown request_id=9"):
        store.set_request_status(to(9, S.CANCELLED, 1.0))
    with pytest.raises(UnknownVehicle, match="unknown vehicle_id=3"):
        store.get_vehicle(VehicleId(3))
    with pytest.raises(KeyError):  # both are KeyErrors too
        store.get_request(RequestId(9))
    assert store.get_request(RequestId(0)).status is S.PENDING


# -- vehicles ------------------------------------------------------------------------------------


def test_vehicles_by_revision_in_id_order(store: FleetStore) -> None:
    for vid in (2, 0, 1):
        assert store.upsert_vehicle(vehicle(vid)).revision == 1
    assert [v.id for v in store.vehicles()] == [0, 1, 2]
    with pytest.raises(
        StaleWrite, match="vehicle 1: revision=0 is stale, the store holds revision 1"
    ):
        store.upsert_vehicle(vehicle(1, node=5))
    moved = store.upsert_vehicle(
        replace(store.get_vehicle(VehicleId(1)), repositioning=(NodeId(7), 99.5))
    )
    assert (moved.revision, moved.repositioning, moved.is_idle) == (2, (7, 99.5), False)
    with pytest.raises(UnknownVehicle, match="unknown vehicle_id=9"):
        store.upsert_vehicle(replace(vehicle(9), revision=4))
    assert store.get_vehicle(VehicleId(1)) == moved


# -- batches -------------------------------------------------------------------------------------


def test_commit_batch_writes_everything(store: FleetStore) -> None:
    v0, v1 = two_vehicles_three_requests(store)
    planned = with_schedule(v0, 0)
    updates = [assign(0, 0), to(1, S.REJECTED, 120.0), assign(2, 1), assign(2, 0, eta_s=300.0)]
    assert store.commit_batch(0, vehicles=[planned], requests=updates) is True
    assert store.get_vehicle(VehicleId(0)) == replace(planned, revision=2)
    assert store.get_vehicle(VehicleId(1)) == v1
    assert [(r.id, r.vehicle_id) for r in store.requests(S.ASSIGNED)] == [(0, 0), (2, 0)]
    assert [r.id for r in store.requests(S.REJECTED)] == [1]
    assert store.get_request(RequestId(2)).history[1:] == ((S.ASSIGNED, 120.0),) * 2


def test_commit_batch_is_idempotent_per_batch_number(store: FleetStore) -> None:
    v0, _ = two_vehicles_three_requests(store)
    assert store.commit_batch(3, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)])
    after = store_state(store)
    # a retry, even a stale or different one, changes nothing
    assert store.commit_batch(3, vehicles=[with_schedule(v0, 1)], requests=[assign(1, 0)]) is False
    assert store.commit_batch(3) is False
    assert store_state(store) == after
    assert store.commit_batch(4) is True


@pytest.mark.parametrize(
    ("requests", "error", "message"),
    [
        (
            [assign(0, 0), assign(1, 99)],
            UnknownVehicle,
            "request 1 assigned to unknown vehicle_id=99",
        ),
        (
            [assign(0, 0), to(7, S.REJECTED, 1.0)],
            UnknownRequest,
            "commit_batch: unknown request_id=7",
        ),
        (
            [assign(0, 0), to(1, S.DELIVERED, 1.0)],
            IllegalTransition,
            "request 1: illegal transition pending -> delivered",
        ),
    ],
)
def test_a_refused_batch_writes_nothing(
    store: FleetStore, requests: list[StatusUpdate], error: type[Exception], message: str
) -> None:
    v0, _ = two_vehicles_three_requests(store)
    before = store_state(store)
    with pytest.raises(error, match=message):
        store.commit_batch(0, vehicles=[with_schedule(v0, 0)], requests=requests)
    assert store_state(store) == before
    assert store.commit_batch(0, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)])


def test_a_batch_with_an_unknown_or_stale_vehicle_writes_nothing(store: FleetStore) -> None:
    v0, v1 = two_vehicles_three_requests(store)
    before = store_state(store)
    with pytest.raises(UnknownVehicle, match="commit_batch: unknown vehicle_id=5"):
        store.commit_batch(0, vehicles=[with_schedule(v0, 0), vehicle(5)], requests=[assign(0, 0)])
    assert store_state(store) == before
    # a pick-up reported while the batch was planned: the batch's copy of vehicle 1 is stale
    reported = store.upsert_vehicle(replace(v1, plan=replace(v1.plan, node=NodeId(4))))
    with pytest.raises(StaleWrite, match="vehicle 1: revision=1 is stale"):
        store.commit_batch(0, vehicles=[with_schedule(v0, 0), with_schedule(v1, 1)])
    assert store.get_vehicle(VehicleId(1)) == reported
    assert store.get_vehicle(VehicleId(0)) == v0
    with pytest.raises(ValueError, match="vehicle_id=0 appears twice"):
        store.commit_batch(0, vehicles=[v0, v0])


def test_find_request_by_client_request_id(case: StoreCase) -> None:
    store = case.store
    assert store.find_request("trip-1") is None
    first = add(store, "trip-1")
    assert store.find_request("trip-1") == first
    store.upsert_vehicle(vehicle(0))
    moved = store.set_request_status(assign(0, 0))
    assert case.reopen().find_request("trip-1") == moved
    assert store.find_request("trip-2") is None


def test_commit_updates_writes_everything_or_nothing(store: FleetStore) -> None:
    v0, v1 = two_vehicles_three_requests(store)
    store.commit_updates()  # nothing to write is fine
    store.set_request_status(assign(0, 0))
    before = store_state(store)
    # one refused change (a pick-up by the wrong vehicle) refuses the vehicle write too
    with pytest.raises(IllegalTransition, match="vehicle_id=1, the request is with vehicle 0"):
        store.commit_updates(
            vehicles=[with_schedule(v0, 0)],
            requests=[StatusUpdate(RequestId(0), S.PICKED_UP, 150.0, VehicleId(1))],
        )
    with pytest.raises(UnknownRequest, match="commit_updates: unknown request_id=9"):
        store.commit_updates(vehicles=[with_schedule(v0, 0)], requests=[to(9, S.CANCELLED, 1.0)])
    with pytest.raises(UnknownVehicle, match="commit_updates: unknown vehicle_id=5"):
        store.commit_updates(vehicles=[vehicle(5)])
    with pytest.raises(ValueError, match="commit_updates: vehicle_id=0 appears twice"):
        store.commit_updates(vehicles=[v0, v0])
    assert store_state(store) == before
    store.commit_updates(
        vehicles=[with_schedule(v0, 0), replace(v1, repositioning=(NodeId(2), 99.0))],
        requests=[to(0, S.PICKED_UP, 150.0), to(1, S.CANCELLED, 151.0)],
    )
    assert store.get_vehicle(VehicleId(0)) == replace(with_schedule(v0, 0), revision=2)
    assert store.get_vehicle(VehicleId(1)).repositioning == (2, 99.0)
    assert [r.id for r in store.requests(S.PICKED_UP)] == [0]
    assert [r.id for r in store.requests(S.CANCELLED)] == [1]
    # no batch number: the same (now stale) write is refused by the revision, not ignored
    with pytest.raises(StaleWrite, match="vehicle 0: revision=1 is stale"):
        store.commit_updates(vehicles=[with_schedule(v0, 0)])
    assert store.commit_batch(0) is True  # commit_updates did not take a batch number
