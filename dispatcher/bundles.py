"""V2RB enumeration for one vehicle (paper §4.2): the current bundle, then grades grown one by one.

A vehicle-to-request bundle (V2RB) is a set of requests a vehicle can serve together, represented
by its best known schedule. Every bundle of a vehicle holds its *mandatory* requests (those on
board; without reassignment also those assigned to it but not yet picked up); the enumeration
grows the *optional* part (new requests; with reassignment also unpicked ones) grade by grade:
  - grade 1: the vehicle reaches the request's pick-up by its latest pick-up (see `reach_s`);
  - grade 2: the two requests are shareable (`shareable`);
  - grade n: every (n-1)-subset bundle exists.
A new bundle's schedules come from `best_insertion` of one request into the kept schedules of each
of its (n-1)-subset bundles; the `max_schedules_per_bundle` earliest-ending ones are kept (under
the distance-and-user-times objective: the cheapest ones, `services.objective`).

All work is capped by counts and done in sorted id order, so the result is deterministic.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from dispatcher.candidates import candidate_lists
from services.domain import Request, Schedule, ServiceParams, VehiclePlan
from services.ids import RequestId, VehicleId
from services.schedules import (
    TIME_EPS_S,
    ScheduleArrays,
    Timing,
    best_insertion,
    bundle_value,
    dropoff_stop,
    end_time_s,
    pickup_stop,
    rank_key,
)

Key = tuple[RequestId, ...]
"""Sorted ids of a bundle's optional requests."""


@dataclass(frozen=True, slots=True)
class Bundle:
    vehicle_id: VehicleId
    request_ids: tuple[RequestId, ...]
    """Every request the bundle serves (mandatory and optional), sorted."""
    optional_ids: Key
    """Its optional requests, sorted: the ones the bundle adds to the mandatory set."""
    schedule: Schedule
    """The representative (earliest-ending) schedule."""
    end_s: float
    objective_s: float
    """Eq. 5: (end − vehicle planning time) − π · len(request_ids); under the
    distance-and-user-times objective its value − its reward per request (`services.objective`),
    in cents despite the name."""
    is_current: bool = False
    """The vehicle's current bundle (what it is doing now)."""
    schedules: tuple[Schedule, ...] = ()
    """The kept schedules, earliest-ending first (`schedule` is the first)."""


@dataclass(frozen=True, slots=True)
class VehicleBundles:
    vehicle_id: VehicleId
    bundles: tuple[Bundle, ...]
    """The current bundle first, then (with reassignment) the on-board-only bundle, then by grade
    and sorted optional ids."""
    mandatory_ids: tuple[RequestId, ...]
    """Requests in every bundle; if any, the vehicle must be assigned one of its bundles."""
    cap_hit: bool = False
    """True if the enumeration reached `max_bundles_per_vehicle` (later bundles may be cut)."""


def unpicked_ids(vehicle: VehiclePlan) -> tuple[RequestId, ...]:
    """Requests assigned to the vehicle and not yet picked up (pick-ups in its schedule), sorted."""
    return tuple(sorted(s.request_id for s in vehicle.schedule if s.is_pickup))


def reach_s(vehicle: VehiclePlan, request: Request, timing: Timing) -> float:
    """When the vehicle, driving straight from its planning position, can begin the pick-up."""
    arrival = vehicle.time_s + timing.tt(int(vehicle.node), int(request.origin))
    return arrival if arrival >= request.time_s else request.time_s


def candidate_requests(
    vehicle: VehiclePlan,
    pool: Iterable[Request],
    timing: Timing,
    *,
    limit: int,
    always: Iterable[Request] = (),
) -> tuple[Request, ...]:
    """The requests of `pool` whose pick-up the vehicle reaches in time, the `limit` nearest
    (by arrival time, ties by id), plus every request of `always`; sorted by id.

    One vehicle's row of `dispatcher.candidates.candidate_lists` (which a batch calls once)."""
    (got,) = candidate_lists([vehicle], list(pool), timing, limit=limit, always=[list(always)])
    return got


def shareable(a: Request, b: Request, timing: Timing, *, capacity_seats: int) -> bool:
    """Grade-2 condition: a hypothetical vehicle at one of the two origins at the later request
    time can serve both requests."""
    t0 = a.time_s if a.time_s >= b.time_s else b.time_s
    for first, second in ((a, b), (b, a)):
        if t0 > first.latest_pickup_s + TIME_EPS_S:
            continue
        # cheap bound: the second pick-up is reached no earlier than t0 + the direct drive
        drive_s = timing.tt(int(first.origin), int(second.origin))
        if t0 + drive_s > second.latest_pickup_s + TIME_EPS_S:
            continue
        hyp = VehiclePlan(VehicleId(-1), first.origin, t0, capacity_seats)
        base = (pickup_stop(first), dropoff_stop(first))
        if best_insertion(hyp, base, second, {first.id: first}, timing) is not None:
            return True
    return False


class Shareability:
    """Memoised `shareable` over one batch's requests (computed once per pair, on demand)."""

    def __init__(
        self,
        timing: Timing,
        *,
        capacity_seats: int,
        known: Iterable[tuple[RequestId, RequestId]] = (),
    ) -> None:
        """`known`: pairs shareable by evidence (served by one vehicle's current schedule)."""
        self._timing = timing
        self._capacity = capacity_seats
        self._memo: dict[tuple[RequestId, RequestId], bool] = {}
        for a, b in known:
            self._memo[(a, b) if a < b else (b, a)] = True

    def __call__(self, a: Request, b: Request) -> bool:
        key = (a.id, b.id) if a.id < b.id else (b.id, a.id)
        got = self._memo.get(key)
        if got is None:
            got = self._memo[key] = shareable(a, b, self._timing, capacity_seats=self._capacity)
        return got

    @property
    def shareable_pairs(self) -> int:
        return sum(self._memo.values())


def _bundle(
    vehicle: VehiclePlan,
    mandatory: tuple[RequestId, ...],
    key: Key,
    kept: Sequence[tuple[float, Schedule]],
    params: ServiceParams,
    ctx: tuple[Mapping[RequestId, Request], Timing],
    *,
    is_current: bool = False,
) -> Bundle:
    """`kept` holds (rank key, schedule)s, best first (`services.schedules.rank_key`)."""
    requests, timing = ctx
    ids = tuple(sorted(mandatory + key))
    rank, schedule = kept[0]
    end_s = (
        rank if timing.objective.is_system_time else end_time_s(vehicle, schedule, requests, timing)
    )
    value = bundle_value(
        vehicle, schedule, end_s, len(ids), requests, timing, params.assignment_reward_s
    )
    alternatives = tuple(s for _, s in kept)
    return Bundle(vehicle.id, ids, key, schedule, end_s, value, is_current, alternatives)


def vehicle_bundles(
    vehicle: VehiclePlan,
    candidates: Sequence[Request],
    *,
    requests: Mapping[RequestId, Request],
    timing: Timing,
    params: ServiceParams,
    shareability: Shareability,
    reassign_unpicked: bool = False,
    max_bundles: int = 200,
    max_schedules: int = 3,
) -> VehicleBundles:
    """Every V2RB of `vehicle` over the optional `candidates` (sorted by id), within the caps.

    Without reassignment the current bundle (on-board + assigned requests, current schedule) is
    grade 0 and every bundle grows from it. With reassignment grade 0 is the on-board requests
    alone (the current schedule without the unpicked requests' stops); the vehicle's unpicked
    requests must then be in `candidates`, and the current bundle sits at the grade of their count.
    """
    ctx = (requests, timing)
    current_sched = vehicle.schedule
    current_end = _key(vehicle, current_sched, ctx)
    unpicked = unpicked_ids(vehicle)
    if not candidates and not (reassign_unpicked and unpicked):
        # nothing to add: the current bundle alone, as the enumeration below would give
        mandatory = tuple(sorted(set(vehicle.onboard) | set(unpicked)))
        kept = [(current_end, current_sched)]
        current = _bundle(vehicle, mandatory, (), kept, params, ctx, is_current=True)
        return VehicleBundles(vehicle.id, (current,), mandatory, False)
    if reassign_unpicked:
        mandatory = tuple(vehicle.onboard)
        cur_key: Key = unpicked
        onboard = set(vehicle.onboard)
        base_sched = tuple(s for s in current_sched if s.request_id in onboard)
        base_end = _key(vehicle, base_sched, ctx)
        cand_ids = [r.id for r in candidates]
        missing = sorted(set(unpicked) - set(cand_ids))
        if missing:
            raise ValueError(f"candidates: vehicle {vehicle.id} misses its unpicked {missing}")
    else:
        mandatory = tuple(sorted(set(vehicle.onboard) | set(unpicked)))
        cur_key = ()
        base_sched, base_end = current_sched, current_end
    levels = _grow(
        vehicle,
        (base_end, base_sched),
        (cur_key, current_end, current_sched),
        candidates,
        requests=requests,
        timing=timing,
        shareability=shareability,
        max_bundles=max_bundles,
        max_schedules=max_schedules,
    )
    cap_hit = levels.cap_hit
    grades = levels.levels
    cur_list = grades[len(cur_key)].get(cur_key) if len(cur_key) < len(grades) else None
    cur_kept = cur_list or [(current_end, current_sched)]
    out = [_bundle(vehicle, mandatory, cur_key, cur_kept, params, ctx, is_current=True)]
    for grade in grades:
        for key in sorted(grade):
            if key != cur_key:
                out.append(_bundle(vehicle, mandatory, key, grade[key], params, ctx))
    # only with reassignment and max_bundles == 1 can the on-board-only bundle exceed the cap
    return VehicleBundles(vehicle.id, tuple(out[:max_bundles]), mandatory, cap_hit)


@dataclass(slots=True)
class _Levels:
    levels: list[dict[Key, list[tuple[float, Schedule]]]]
    cap_hit: bool


def _grow(
    vehicle: VehiclePlan,
    base: tuple[float, Schedule],
    current: tuple[Key, float, Schedule],
    candidates: Sequence[Request],
    *,
    requests: Mapping[RequestId, Request],
    timing: Timing,
    shareability: Shareability,
    max_bundles: int,
    max_schedules: int,
) -> _Levels:
    """Bundles by grade: levels[n] maps an n-key to its kept (end, schedule)s, best first."""
    cur_key, cur_end, cur_sched = current
    by_id = {r.id: r for r in candidates}
    arrays = _ArraysMemo(vehicle, requests)
    cand_ids = [r.id for r in candidates]
    levels: list[dict[Key, list[tuple[float, Schedule]]]] = [{(): [base]}]
    if cur_key == ():
        levels[0][()] = [(cur_end, cur_sched)]
    total = 1 if cur_key == () else 2  # the current bundle and the grade-0 bundle
    if total >= max_bundles:
        return _Levels(levels, cap_hit=bool(candidates))
    grade = 0
    while True:
        grade += 1
        prev = levels[-1]
        new: dict[Key, list[tuple[float, Schedule]]] = {}
        full = False
        for parent in sorted(prev):
            start = bisect_right(cand_ids, parent[-1]) if parent else 0
            for rid in cand_ids[start:]:
                key = parent + (rid,)
                if not _subsets_exist(key, prev, by_id, shareability):
                    continue
                kept = _insert_all(vehicle, key, prev, by_id, arrays, timing, max_schedules)
                if key == cur_key:
                    kept = _with_current(kept, cur_end, cur_sched, max_schedules)
                if kept:
                    new[key] = kept
                    if key != cur_key:
                        total += 1
                    if total >= max_bundles:
                        full = True
                        break
            if full:
                break
        if len(cur_key) == grade and cur_key not in new:
            new[cur_key] = [(cur_end, cur_sched)]
        levels.append(new)
        if full:
            return _Levels(levels, cap_hit=True)
        if not new:
            levels.pop()
            return _Levels(levels, cap_hit=False)


def _subsets_exist(
    key: Key,
    prev: Mapping[Key, object],
    by_id: Mapping[RequestId, Request],
    shareability: Shareability,
) -> bool:
    """Grade-n condition (and the grade-2 shareability) for `key`; its prefix exists already."""
    n = len(key)
    if n == 2:
        return (key[1],) in prev and shareability(by_id[key[0]], by_id[key[1]])
    # dropping the last id gives the parent (it exists); drop each other id in turn
    return all(key[:i] + key[i + 1 :] in prev for i in range(n - 1))


def _insert_all(
    vehicle: VehiclePlan,
    key: Key,
    prev: Mapping[Key, list[tuple[float, Schedule]]],
    by_id: Mapping[RequestId, Request],
    arrays: _ArraysMemo,
    timing: Timing,
    max_schedules: int,
) -> list[tuple[float, Schedule]]:
    """Insert each request of `key` into the kept schedules of the bundle without it."""
    found: dict[Schedule, tuple[float, int]] = {}
    for i, rid in enumerate(key):
        for _, sched in prev.get(key[:i] + key[i + 1 :], ()):
            ins = best_insertion(
                vehicle, sched, by_id[rid], arrays.requests, timing, arrays=arrays(sched)
            )
            if ins is not None and ins.schedule not in found:
                rank = ins.end_s if timing.objective.is_system_time else ins.cost
                found[ins.schedule] = (rank, len(found))
    ranked = sorted(found.items(), key=lambda kv: kv[1])
    return [(end, sched) for sched, (end, _) in ranked[:max_schedules]]


def _key(
    vehicle: VehiclePlan, schedule: Schedule, ctx: tuple[Mapping[RequestId, Request], Timing]
) -> float:
    requests, timing = ctx
    return rank_key(
        vehicle, schedule, requests, timing, end_time_s(vehicle, schedule, requests, timing)
    )


class _ArraysMemo:
    """The `ScheduleArrays` of each kept schedule, built once (a schedule takes several requests).

    Keyed by object identity: the kept schedules live as long as the enumeration."""

    def __init__(self, vehicle: VehiclePlan, requests: Mapping[RequestId, Request]) -> None:
        self.vehicle = vehicle
        self.requests = requests
        self._memo: dict[int, tuple[Schedule, ScheduleArrays]] = {}

    def __call__(self, schedule: Schedule) -> ScheduleArrays:
        got = self._memo.get(id(schedule))
        if got is None or got[0] is not schedule:
            got = (schedule, ScheduleArrays.of(self.vehicle, schedule, self.requests))
            self._memo[id(schedule)] = got
        return got[1]


def _with_current(
    kept: list[tuple[float, Schedule]], cur_end: float, cur_sched: Schedule, max_schedules: int
) -> list[tuple[float, Schedule]]:
    """`kept` with the current schedule always among them (it is what the vehicle does now)."""
    if any(s == cur_sched for _, s in kept):
        return kept
    merged = sorted(kept + [(cur_end, cur_sched)], key=lambda x: x[0])
    if len(merged) > max_schedules:
        merged = [x for x in merged if x[1] != cur_sched][: max_schedules - 1]
        merged = sorted(merged + [(cur_end, cur_sched)], key=lambda x: x[0])
    return merged


__all__ = [
    "Bundle",
    "Shareability",
    "VehicleBundles",
    "candidate_requests",
    "reach_s",
    "shareable",
    "unpicked_ids",
    "vehicle_bundles",
]
