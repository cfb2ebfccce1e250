"""The FleetStore contract, run against the memory store and a Redis store on a real server."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import pytest
from conftest import StoreCase
from fleet_records import (
    AWKWARD_S,
    S,
    add,
    assign,
    new_record,
    request,
    to,
    vehicle,
    with_schedule,
)

from repositioner.base import RepositionOrder
from services.domain import Stop, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.state import rules
from services.state.memory import MemoryFleetStore
from services.state.protocol import (
    ClockError,
    DuplicateRequest,
    FleetStore,
    IllegalTransition,
    RunLost,
    StaleWrite,
    UnknownRequest,
    UnknownVehicle,
)
from services.state.records import (
    OrderBatch,
    OrderRecord,
    RequestRecord,
    StatusUpdate,
    VehicleRecord,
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
    assert _state(store) == _state(sequential)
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
    before = _state(store)
    good = _bulk([RequestId(5), RequestId(6)], ["good-5", "good-6"])
    with pytest.raises(error, match=message):
        store.add_requests([good[0], bad, good[1]])
    assert _state(store) == before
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


def _fleet(store: FleetStore) -> tuple[VehicleRecord, VehicleRecord]:
    v0, v1 = store.upsert_vehicle(vehicle(0)), store.upsert_vehicle(vehicle(1, node=3))
    for cid in ("c0", "c1", "c2"):
        add(store, cid)
    return v0, v1


def _state(store: FleetStore) -> tuple[object, ...]:
    return (store.vehicles(), *(store.requests(s) for s in S))


def test_commit_batch_writes_everything(store: FleetStore) -> None:
    v0, v1 = _fleet(store)
    planned = with_schedule(v0, 0)
    updates = [assign(0, 0), to(1, S.REJECTED, 120.0), assign(2, 1), assign(2, 0, eta_s=300.0)]
    assert store.commit_batch(0, vehicles=[planned], requests=updates) is True
    assert store.get_vehicle(VehicleId(0)) == replace(planned, revision=2)
    assert store.get_vehicle(VehicleId(1)) == v1
    assert [(r.id, r.vehicle_id) for r in store.requests(S.ASSIGNED)] == [(0, 0), (2, 0)]
    assert [r.id for r in store.requests(S.REJECTED)] == [1]
    assert store.get_request(RequestId(2)).history[1:] == ((S.ASSIGNED, 120.0),) * 2


def test_commit_batch_is_idempotent_per_batch_number(store: FleetStore) -> None:
    v0, _ = _fleet(store)
    assert store.commit_batch(3, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)])
    after = _state(store)
    # a retry, even a stale or different one, changes nothing
    assert store.commit_batch(3, vehicles=[with_schedule(v0, 1)], requests=[assign(1, 0)]) is False
    assert store.commit_batch(3) is False
    assert _state(store) == after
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
    v0, _ = _fleet(store)
    before = _state(store)
    with pytest.raises(error, match=message):
        store.commit_batch(0, vehicles=[with_schedule(v0, 0)], requests=requests)
    assert _state(store) == before
    assert store.commit_batch(0, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)])


def test_a_batch_with_an_unknown_or_stale_vehicle_writes_nothing(store: FleetStore) -> None:
    v0, v1 = _fleet(store)
    before = _state(store)
    with pytest.raises(UnknownVehicle, match="commit_batch: unknown vehicle_id=5"):
        store.commit_batch(0, vehicles=[with_schedule(v0, 0), vehicle(5)], requests=[assign(0, 0)])
    assert _state(store) == before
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
    v0, v1 = _fleet(store)
    store.commit_updates()  # nothing to write is fine
    store.set_request_status(assign(0, 0))
    before = _state(store)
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
    assert _state(store) == before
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


# -- clock and lockstep --------------------------------------------------------------------------


def test_clock_is_monotone(case: StoreCase) -> None:
    store = case.store
    assert store.get_clock() is None
    store.set_clock(AWKWARD_S)
    store.set_clock(60.0)
    store.set_clock(60.0)  # a retried step
    with pytest.raises(ClockError, match=r"now_s=59\.5 is before the clock 60\.0"):
        store.set_clock(59.5)
    with pytest.raises(ClockError, match="now_s=inf is not finite"):
        store.set_clock(float("inf"))
    assert case.reopen().get_clock() == 60.0
    case.reopen().set_clock(18000.0 + AWKWARD_S)
    assert store.get_clock() == 18000.0 + AWKWARD_S


def test_tick_acks(case: StoreCase) -> None:
    store = case.store
    assert store.acked_tick("repositioner") is None
    store.ack_tick("repositioner", 0)
    store.ack_tick("repositioner", 1)
    store.ack_tick("repositioner", 1)
    store.ack_tick("dispatcher", 15)
    with pytest.raises(ClockError, match="process 'repositioner' tick=0 is below its ack 1"):
        store.ack_tick("repositioner", 0)
    with pytest.raises(ValueError, match="tick=-1"):
        store.ack_tick("dispatcher", -1)
    with pytest.raises(ValueError, match="process='two words'"):
        store.ack_tick("two words", 1)
    restarted = case.reopen()
    assert (restarted.acked_tick("repositioner"), restarted.acked_tick("dispatcher")) == (1, 15)


# -- a batch with its clock and ack -------------------------------------------------------------


def test_commit_batch_moves_the_clock_and_ack_with_the_batch(case: StoreCase) -> None:
    store = case.store
    v0, _ = _fleet(store)
    planned = with_schedule(v0, 0)
    assert store.commit_batch(
        0, vehicles=[planned], requests=[assign(0, 0)], clock_s=AWKWARD_S, ack=("dispatcher", 0)
    )
    assert store.get_vehicle(VehicleId(0)) == replace(planned, revision=2)
    assert store.get_request(RequestId(0)).status is S.ASSIGNED
    assert (store.get_clock(), store.acked_tick("dispatcher")) == (AWKWARD_S, 0)
    # the values they hold already are no-ops, as for set_clock and ack_tick
    assert store.commit_batch(1, clock_s=AWKWARD_S, ack=("dispatcher", 0)) is True
    assert store.commit_batch(2, clock_s=120.0, ack=("dispatcher", 2)) is True
    restarted = case.reopen()
    assert (restarted.get_clock(), restarted.acked_tick("dispatcher")) == (120.0, 2)
    assert restarted.acked_tick("repositioner") is None
    # without them, commit_batch leaves the clock and every ack as they are
    assert store.commit_batch(3, requests=[to(1, S.REJECTED, 180.0)]) is True
    assert (store.get_clock(), store.acked_tick("dispatcher")) == (120.0, 2)


@pytest.mark.parametrize(
    ("clock_s", "ack", "error", "message"),
    [
        (
            60.0,
            ("dispatcher", 3),
            ClockError,
            r"commit_batch: clock_s=60\.0 is before the clock 120\.0",
        ),
        (
            180.0,
            ("dispatcher", 1),
            ClockError,
            "commit_batch: ack process 'dispatcher' tick=1 is below its ack 2",
        ),
        (float("inf"), None, ClockError, "commit_batch: clock_s=inf is not finite"),
        (None, ("two words", 3), ValueError, "process='two words'"),
        (None, ("dispatcher", -1), ValueError, "tick=-1: must be an int >= 0"),
        (None, ("dispatcher",), ValueError, r"ack=\('dispatcher',\): expected a \(process, tick\)"),
    ],
)
def test_a_refused_clock_or_ack_refuses_the_whole_batch(
    store: FleetStore,
    clock_s: float | None,
    ack: tuple[str, int] | None,
    error: type[Exception],
    message: str,
) -> None:
    v0, _ = _fleet(store)
    store.set_clock(120.0)
    store.ack_tick("dispatcher", 2)
    before = _state(store)
    with pytest.raises(error, match=message):
        store.commit_batch(
            3, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)], clock_s=clock_s, ack=ack
        )
    assert _state(store) == before
    assert (store.get_clock(), store.acked_tick("dispatcher")) == (120.0, 2)
    assert store.commit_batch(3) is True  # the batch was not committed either


def test_a_recommitted_batch_still_moves_the_clock_and_ack_forward(store: FleetStore) -> None:
    v0, _ = _fleet(store)
    assert store.commit_batch(
        3,
        vehicles=[with_schedule(v0, 0)],
        requests=[assign(0, 0)],
        clock_s=180.0,
        ack=("dispatcher", 3),
    )
    after = _state(store)
    # a retry (even a stale one) writes nothing of the batch, but the clock and ack move on
    again = store.commit_batch(
        3, vehicles=[with_schedule(v0, 1)], clock_s=240.0, ack=("dispatcher", 4)
    )
    assert again is False
    assert _state(store) == after
    assert (store.get_clock(), store.acked_tick("dispatcher")) == (240.0, 4)
    assert store.commit_batch(3, clock_s=240.0, ack=("dispatcher", 4)) is False  # a no-op
    assert store.commit_batch(3, ack=("repositioner", 0)) is False
    assert store.acked_tick("repositioner") == 0
    # the rules still hold on a retry: an older clock refuses the call
    with pytest.raises(ClockError, match=r"clock_s=180\.0 is before the clock 240\.0"):
        store.commit_batch(3, clock_s=180.0, ack=("dispatcher", 5))
    assert (store.get_clock(), store.acked_tick("dispatcher")) == (240.0, 4)
    assert _state(store) == after


# -- repositioning orders ------------------------------------------------------------------------


def test_orders_stream_resumes_after_a_restart(case: StoreCase) -> None:
    store = case.store
    orders = [RepositionOrder(VehicleId(0), NodeId(7)), RepositionOrder(VehicleId(3), NodeId(2))]
    assert store.push_orders(0, orders) is True
    assert store.push_orders(1, []) is True
    assert store.push_orders(0, []) is False  # a repositioner that restarted mid-tick
    first, second = store.read_orders()
    assert first == OrderBatch(
        "0-1", 0, (OrderRecord(VehicleId(0), NodeId(7)), OrderRecord(VehicleId(3), NodeId(2)))
    )
    assert second == OrderBatch("1-1", 1, ())
    store.ack_orders(first.stream_id)

    restarted = case.reopen()  # a dispatcher that crashed after applying tick 0
    assert restarted.orders_cursor() == "0-1"
    assert restarted.read_orders() == [second]
    restarted.ack_orders("1-1")
    restarted.ack_orders("0-1")  # an old ack does not move the position back
    assert restarted.read_orders() == []
    assert restarted.read_orders(after_id="0-0") == [first, second]
    assert restarted.push_orders(2, orders[:1]) is True
    assert [b.tick for b in case.reopen().read_orders()] == [2]


def test_orders_stream_refuses_old_ticks_and_unknown_ids(store: FleetStore) -> None:
    store.push_orders(5, [])
    with pytest.raises(ClockError, match="tick=3 is below the last tick pushed, 5"):
        store.push_orders(3, [])
    with pytest.raises(ValueError, match="stream_id='4-1' is not in the orders stream"):
        store.ack_orders("4-1")
    with pytest.raises(ValueError, match="stream_id='latest'"):
        store.read_orders("latest")
    assert store.orders_cursor() == "0-0"
    assert [b.tick for b in store.read_orders()] == [5]


# -- the run's settings ----------------------------------------------------------------------------

RUN = {"start_s": "21600.0", "end_s": "32400.0", "scenario": "chicago", "seed": "0"}


def test_the_first_claim_sets_the_run_and_later_claims_get_it(case: StoreCase) -> None:
    store = case.store
    stored = store.claim_run(RUN)
    incarnation = stored.pop("incarnation")
    assert stored == RUN and len(incarnation) == 16
    run = {**RUN, "incarnation": incarnation}
    other = {"start_s": "0.0", "end_s": "32400.0"}
    assert store.claim_run(other) == run  # unchanged: `other` names no new key
    assert case.reopen().claim_run({"seed": "1"}) == run
    # a name not stored yet is added (the worker's algorithm after the dispatcher's claim); the
    # stored values stay
    more = {**run, "repositioning": "qt"}
    assert store.claim_run({"seed": "2", "repositioning": "qt"}) == more
    assert case.reopen().claim_run(RUN) == more
    assert store.claim_run({"repositioning": "react"}) == more
    assert rules.settings_mismatch(RUN, other, who="this worker") == (
        "start_s: this worker has 0.0, the run has 21600.0"
    )
    assert rules.settings_mismatch(RUN, RUN) is None


def test_claims_at_once_all_get_one_claims_settings(case: StoreCase) -> None:
    stores = [case.reopen() for _ in range(8)]
    claims = [{**RUN, "seed": str(i)} for i in range(8)]
    with ThreadPoolExecutor(len(stores)) as pool:
        got = list(pool.map(lambda sc: sc[0].claim_run(sc[1]), zip(stores, claims, strict=True)))
    assert all(g == got[0] for g in got)
    assert {k: v for k, v in got[0].items() if k != "incarnation"} in claims


def test_a_claim_names_str_settings(store: FleetStore) -> None:
    with pytest.raises(ValueError, match=r"settings=\{\}"):
        store.claim_run({})
    with pytest.raises(ValueError, match="setting 'start_s'=0.0: names and values must be str"):
        store.claim_run({"start_s": 0.0})  # type: ignore[dict-item]
    with pytest.raises(ValueError, match="setting 'incarnation': the store sets it"):
        store.claim_run({**RUN, "incarnation": "mine"})
    assert store.claim_run(RUN).keys() == {*RUN, "incarnation"}  # a refused claim stored nothing


def test_settings_mismatch_compares_the_keys_both_name() -> None:
    stored = {"start_s": "21600.0", "end_s": "32400.0", "batch_interval_s": "60.0"}
    mine = {"end_s": "36000.0", "start_s": "0.0", "seed": "3"}
    assert rules.settings_mismatch(stored, mine, who="this worker") == (
        "end_s: this worker has 36000.0, the run has 32400.0; "
        "start_s: this worker has 0.0, the run has 21600.0"
    )
    assert rules.settings_mismatch(stored, mine, ["seed", "batch_interval_s"]) is None
    assert rules.settings_mismatch(stored, mine, ["start_s"], theirs="the dispatcher") == (
        "start_s: this process has 0.0, the dispatcher has 21600.0"
    )


# -- health --------------------------------------------------------------------------------------


def test_heartbeat_expires(case: StoreCase) -> None:
    store = case.store
    assert not store.alive("repositioner")
    assert case.heartbeat_ttl_ms("repositioner") is None
    store.heartbeat("repositioner", ttl_s=1.0)
    assert store.alive("repositioner")
    left_ms = case.heartbeat_ttl_ms("repositioner")
    assert left_ms is not None and 0 < left_ms <= 1000
    case.expire_heartbeat("repositioner")
    assert not store.alive("repositioner")
    assert not store.alive("dispatcher")
    store.heartbeat("repositioner", ttl_s=1.0)
    assert case.reopen().alive("repositioner")
    with pytest.raises(ValueError, match="ttl_s=0"):
        store.heartbeat("repositioner", ttl_s=0)


# -- exact round trip ----------------------------------------------------------------------------


def test_records_round_trip_exactly_through_the_store(case: StoreCase) -> None:
    store = case.store
    odd = [AWKWARD_S, 1 / 3, 2**-1074, 1e308, 86399.99999999999, 5e-324 * 3]
    v = VehicleRecord(
        VehiclePlan(
            VehicleId(4),
            NodeId(11),
            odd[4],
            capacity_seats=4,
            onboard=(RequestId(2), RequestId(10)),
            ride_deadline_s={RequestId(10): odd[1], RequestId(2): odd[0]},
            schedule=(Stop(NodeId(3), RequestId(2), StopKind.DROPOFF),),
        ),
        repositioning=(NodeId(8), odd[3]),
    )
    stored_v = store.upsert_vehicle(v)
    r = RequestRecord.new(
        replace(request(0), time_s=odd[2], direct_distance_m=odd[5]),
        client_request_id="trip/ü:1",
        at_s=odd[0],
    )
    stored_r, _ = store.add_request(r)
    again = case.reopen()
    assert again.get_vehicle(VehicleId(4)) == stored_v == replace(v, revision=1)
    assert again.get_request(RequestId(0)) == stored_r == r
    got = again.get_vehicle(VehicleId(4)).plan
    assert [x.hex() for x in got.ride_deadline_s.values()] == [odd[0].hex(), odd[1].hex()]
    assert list(got.ride_deadline_s) == [2, 10]  # dict order is id order after a round trip
    assert again.get_request(RequestId(0)).request.time_s.hex() == odd[2].hex()


def test_stored_numbers_must_be_finite(store: FleetStore) -> None:
    with pytest.raises(ValueError, match="time_s=nan: a stored time or distance must be finite"):
        store.upsert_vehicle(vehicle(0, time_s=float("nan")))
    assert store.vehicles() == []


# -- stored answers and the run's identity ---------------------------------------------------------


def test_a_batch_and_a_tick_are_stored_with_their_answers(case: StoreCase) -> None:
    store = case.store
    v = store.upsert_vehicle(vehicle(0))
    assert store.answers([0, 1], [0]) == ([None, None], [None])
    assert store.commit_batch(0, vehicles=[with_schedule(v, 0)], answer='{"b": 0}') is True
    assert store.commit_batch(0, answer='{"other": 1}') is False  # the first answer stays
    store.push_orders(0, [RepositionOrder(VehicleId(0), NodeId(5))])
    moved = replace(store.get_vehicle(VehicleId(0)), repositioning=(NodeId(5), 300.0))
    assert store.commit_tick(0, vehicles=[moved], answer='{"t": 0}', cursor="0-1") is True
    again = case.reopen()
    assert again.answers([0, 1], [0, 1]) == (['{"b": 0}', None], ['{"t": 0}', None])
    assert again.orders_cursor() == "0-1"  # moved with the vehicles, in the same write
    assert again.get_vehicle(VehicleId(0)).repositioning == (NodeId(5), 300.0)
    # a tick committed before writes nothing, whatever the call holds
    stale = replace(moved, repositioning=(NodeId(6), 1.0))
    assert again.commit_tick(0, vehicles=[stale], answer="x", cursor="0-1") is False
    assert again.get_vehicle(VehicleId(0)).repositioning == (NodeId(5), 300.0)


def test_a_tick_commit_is_all_or_nothing(store: FleetStore) -> None:
    v = store.upsert_vehicle(vehicle(0))
    store.push_orders(0, [])
    store.upsert_vehicle(replace(v, plan=replace(v.plan, time_s=5.0)))  # written meanwhile
    with pytest.raises(StaleWrite):
        store.commit_tick(0, vehicles=[v], answer="a", cursor="0-1")
    with pytest.raises(ValueError, match="'3-1' is not in the orders stream"):
        store.commit_tick(0, answer="a", cursor="3-1")
    assert store.answers([], [0]) == ([], [None]) and store.orders_cursor() == "0-0"


def test_finish_step_moves_the_clock_and_keeps_the_span(case: StoreCase) -> None:
    store = case.store
    assert store.last_step() is None
    store.finish_step(120.0, float("-inf"))
    store.finish_step(180.0, 120.0)
    assert case.reopen().last_step() == (120.0, 180.0)
    assert case.reopen().get_clock() == 180.0
    with pytest.raises(ClockError):
        store.finish_step(60.0, 180.0)
    assert store.last_step() == (120.0, 180.0)


def test_push_orders_acknowledges_in_the_same_write(case: StoreCase) -> None:
    store = case.store
    assert store.push_orders(0, [], ack="repositioner") is True
    assert case.reopen().acked_tick("repositioner") == 0
    # pushed before, not acknowledged (an older worker): the ack is written, the push is not
    store.push_orders(1, [RepositionOrder(VehicleId(1), NodeId(2))])
    assert store.push_orders(1, [], ack="repositioner") is False
    assert store.acked_tick("repositioner") == 1
    assert [len(b.orders) for b in store.read_orders()] == [0, 1]


def test_a_lost_run_is_refused_and_nothing_is_created_again(case: StoreCase) -> None:
    store = case.store
    store.claim_run(RUN)
    store.upsert_vehicle(vehicle(0))
    assert store.next_request_ids(3) == [0, 1, 2]
    store.check_run()
    case.lose_run()
    lost = "the store lost run .*: Redis restarted without persistence?"
    writes = [
        lambda: store.next_request_ids(2),
        lambda: store.add_request(new_record(3)),
        lambda: store.upsert_vehicle(vehicle(1)),
        lambda: store.commit_batch(0, answer="{}"),
        lambda: store.commit_updates(vehicles=[vehicle(2)]),
        lambda: store.set_clock(60.0),
        lambda: store.finish_step(60.0, 0.0),
        lambda: store.ack_tick("dispatcher", 0),
        lambda: store.push_orders(0, [], ack="repositioner"),
        lambda: store.heartbeat("repositioner", ttl_s=5.0),
        store.check_run,
    ]
    for write in writes:
        with pytest.raises(RunLost, match=lost):
            write()
    fresh = case.reopen()  # a process that never joined the run sees an empty store
    assert fresh.vehicles() == [] and fresh.get_clock() is None
    assert fresh.acked_tick("repositioner") is None and not fresh.alive("repositioner")
    fresh.claim_run(RUN)  # the run started again, from zero: nothing above wrote the counter
    assert fresh.next_request_id() == 0


def test_a_run_started_again_is_another_incarnation(case: StoreCase) -> None:
    if case.kind == "memory":
        pytest.skip("one process's memory has one store object: no other process can restart it")
    store = case.store
    first = store.claim_run(RUN)["incarnation"]
    case.lose_run()
    second = case.reopen().claim_run(RUN)["incarnation"]
    assert second != first
    with pytest.raises(RunLost, match=f"it is incarnation {second}, this process joined {first}"):
        store.set_clock(1.0)
