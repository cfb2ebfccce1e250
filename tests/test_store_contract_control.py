"""The FleetStore contract, part 2: the clock and lockstep acks, batches with their clock, the
orders stream, the run's settings and identity, health and exact round trips; run against the
memory store and a Redis store on a real server (part 1: test_store_contract.py)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import pytest
from conftest import StoreCase
from fleet_records import (
    AWKWARD_S,
    S,
    assign,
    new_record,
    request,
    store_state,
    to,
    two_vehicles_three_requests,
    vehicle,
    with_schedule,
)

from repositioner.base import RepositionOrder
from services.domain import Stop, StopKind, VehiclePlan
from services.ids import NodeId, RequestId, VehicleId
from services.state import rules
from services.state.protocol import (
    ClockError,
    FleetStore,
    RunLost,
    StaleWrite,
)
from services.state.records import (
    OrderBatch,
    OrderRecord,
    RequestRecord,
    VehicleRecord,
)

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
    v0, _ = two_vehicles_three_requests(store)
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
    v0, _ = two_vehicles_three_requests(store)
    store.set_clock(120.0)
    store.ack_tick("dispatcher", 2)
    before = store_state(store)
    with pytest.raises(error, match=message):
        store.commit_batch(
            3, vehicles=[with_schedule(v0, 0)], requests=[assign(0, 0)], clock_s=clock_s, ack=ack
        )
    assert store_state(store) == before
    assert (store.get_clock(), store.acked_tick("dispatcher")) == (120.0, 2)
    assert store.commit_batch(3) is True  # the batch was not committed either


def test_a_recommitted_batch_still_moves_the_clock_and_ack_forward(store: FleetStore) -> None:
    v0, _ = two_vehicles_three_requests(store)
    assert store.commit_batch(
        3,
        vehicles=[with_schedule(v0, 0)],
        requests=[assign(0, 0)],
        clock_s=180.0,
        ack=("dispatcher", 3),
    )
    after = store_state(store)
    # a retry (even a stale one) writes nothing of the batch, but the clock and ack move on
    again = store.commit_batch(
        3, vehicles=[with_schedule(v0, 1)], clock_s=240.0, ack=("dispatcher", 4)
    )
    assert again is False
    assert store_state(store) == after
    assert (store.get_clock(), store.acked_tick("dispatcher")) == (240.0, 4)
    assert store.commit_batch(3, clock_s=240.0, ack=("dispatcher", 4)) is False  # a no-op
    assert store.commit_batch(3, ack=("repositioner", 0)) is False
    assert store.acked_tick("repositioner") == 0
    # the rules still hold on a retry: an older clock refuses the call
    with pytest.raises(ClockError, match=r"clock_s=180\.0 is before the clock 240\.0"):
        store.commit_batch(3, clock_s=180.0, ack=("dispatcher", 5))
    assert (store.get_clock(), store.acked_tick("dispatcher")) == (240.0, 4)
    assert store_state(store) == after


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
    lost = "the store lost run .*: its keys are gone"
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
        store.run_settings,
    ]
    for write in writes:
        with pytest.raises(RunLost, match=lost):
            write()
    fresh = case.reopen()  # a process that never joined the run sees an empty store
    if case.kind == "redis":  # (memory: the same object, which joined the run: RunLost)
        assert fresh.run_settings() == {} and fresh.run_settings() == {}  # reading makes none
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
