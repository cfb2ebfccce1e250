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

All work is capped by counts and done in sorted id order, so the result is deterministic. The
enumeration of a whole batch is one compiled call (`dispatcher.bundle_kernel`, the one
implementation, on `services.schedule_kernel`'s insertion); its output stays columns
(`FleetColumns`): a `Bundle` is made only when read (`BundleList`), the ILP reads the columns
(`ilp_columns`), and a bundle's schedules are built as `Schedule`s only when asked for
(`Bundle.schedule`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from dispatcher.bundle_columns import (
    Bundle,
    BundleList,
    BundleTable,
    FleetColumns,
    VehicleBundles,
    ilp_columns,
    ranges,
)
from dispatcher.bundle_kernel import MAX_CANDIDATES, enumerate_bundles_kernel, shareable_kernel
from dispatcher.candidates import candidate_lists
from services.domain import Request, Schedule, ServiceParams, StopKind, VehiclePlan
from services.ids import RequestId
from services.schedule_arrays import stop_rows
from services.schedules import Timing


def unpicked_ids(vehicle: VehiclePlan) -> tuple[RequestId, ...]:
    """Requests assigned to the vehicle and not yet picked up (pick-ups in its schedule), sorted."""
    pickup = StopKind.PICKUP
    return tuple(sorted([s.request_id for s in vehicle.schedule if s.kind is pickup]))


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


def _pool_arrays(pool: Sequence[Request]) -> tuple[np.ndarray, np.ndarray]:
    floats = np.array(
        [(r.time_s, r.latest_pickup_s, r.max_ride_time_s) for r in pool], dtype=np.float64
    ).reshape(len(pool), 3)
    ints = np.array([(r.origin, r.destination, r.id) for r in pool], dtype=np.int64).reshape(
        len(pool), 3
    )
    return floats, ints


def _objective_args(timing: Timing) -> tuple[tuple, tuple]:
    o = timing.objective
    obj = (o.code, float(o.value_of_time_ct_per_s), float(o.distance_cost_ct_per_m))
    tables = (timing.tt_array, timing.dist_array, timing.node_count, float(timing.boarding_s))
    return obj, tables


def shareable(a: Request, b: Request, timing: Timing, *, capacity_seats: int) -> bool:
    """Grade-2 condition: a hypothetical vehicle at one of the two origins at the later request
    time can serve both requests (`bundle_kernel.shareable_kernel`)."""
    timing.need([a.origin, a.destination, b.origin, b.destination])
    floats, ints = _pool_arrays([a, b])
    obj, tables = _objective_args(timing)
    return bool(shareable_kernel(0, 1, floats, ints, capacity_seats, obj, tables))


class Shareability:
    """Memoised `shareable` over one batch's requests (computed once per pair, on demand; the
    enumeration fills it through `matrix` and `absorb`)."""

    def __init__(
        self,
        timing: Timing,
        *,
        capacity_seats: int,
        known: Iterable[tuple[RequestId, RequestId]] = (),
    ) -> None:
        """`known`: pairs shareable by evidence (served by one vehicle's current schedule)."""
        self._timing = timing
        self.capacity_seats = capacity_seats
        self._memo: dict[tuple[RequestId, RequestId], bool] = {}
        for a, b in known:
            self._memo[(a, b) if a < b else (b, a)] = True

    def __call__(self, a: Request, b: Request) -> bool:
        key = (a.id, b.id) if a.id < b.id else (b.id, a.id)
        got = self._memo.get(key)
        if got is None:
            got = self._memo[key] = shareable(
                a, b, self._timing, capacity_seats=self.capacity_seats
            )
        return got

    def matrix(self, ids: Sequence[RequestId]) -> np.ndarray:
        """int8 (P, P) over the sorted `ids`: 1 shareable, 0 not, -1 not known yet."""
        out = np.full((len(ids), len(ids)), -1, dtype=np.int8)
        if self._memo:
            at = {rid: k for k, rid in enumerate(ids)}
            for (a, b), ok in self._memo.items():
                i, j = at.get(a), at.get(b)
                if i is not None and j is not None:
                    out[i, j] = out[j, i] = int(ok)
        return out

    def absorb(self, ids: Sequence[RequestId], matrix: np.ndarray) -> None:
        """Remember the pairs `matrix` (from `matrix(ids)`) knows."""
        i, j = np.nonzero(np.triu(matrix >= 0, 1))
        at = np.asarray(ids, dtype=np.int64)
        pairs = zip(at[i].tolist(), at[j].tolist(), strict=True)
        found = dict(zip(pairs, (matrix[i, j] != 0).tolist(), strict=True))
        self._memo = {**found, **self._memo}  # a pair known before keeps its answer

    @property
    def shareable_pairs(self) -> int:
        return sum(self._memo.values())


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
    """Every V2RB of `vehicle` over the optional `candidates` (sorted by id), within the caps:
    `fleet_bundles` of one vehicle."""
    (got,) = fleet_bundles(
        [vehicle], [candidates], requests=requests, timing=timing, params=params,
        shareability=shareability, reassign_unpicked=reassign_unpicked,
        max_bundles=max_bundles, max_schedules=max_schedules,
    )  # fmt: skip
    return got


def fleet_bundles(
    vehicles: Sequence[VehiclePlan],
    candidates: Sequence[Sequence[Request]],
    *,
    requests: Mapping[RequestId, Request],
    timing: Timing,
    params: ServiceParams,
    shareability: Shareability,
    reassign_unpicked: bool = False,
    max_bundles: int = 200,
    max_schedules: int = 3,
) -> list[VehicleBundles]:
    """Every vehicle's V2RBs over its optional candidates (each list sorted by id).

    Without reassignment the current bundle (on-board + assigned requests, current schedule) is
    grade 0 and every bundle grows from it. With reassignment grade 0 is the on-board requests
    alone (the current schedule without the unpicked requests' stops); the vehicle's unpicked
    requests must then be in its candidates, and the current bundle sits at the grade of their
    count."""
    if not vehicles:
        return []
    pool_by_id = {r.id: r for cands in candidates for r in cands}
    pool_ids = sorted(pool_by_id)
    at = {rid: k for k, rid in enumerate(pool_ids)}
    n_v = len(vehicles)
    n_cand = [len(c) for c in candidates]
    width = max([1, *n_cand])
    if width > MAX_CANDIDATES:
        raise ValueError(
            f"candidates: a vehicle has {width} candidate requests, at most {MAX_CANDIDATES}"
        )
    cand = np.zeros((n_v, width), dtype=np.int64)
    flat = [at[r.id] for cands in candidates for r in cands]
    if flat:
        row = np.repeat(np.arange(n_v), n_cand)
        cand[row, np.arange(len(flat)) - np.repeat(np.cumsum(n_cand) - n_cand, n_cand)] = flat
    rows_i = [(v.node, len(v.onboard), v.capacity_seats, n)
              for v, n in zip(vehicles, n_cand, strict=True)]  # fmt: skip
    veh_i = np.array(rows_i, dtype=np.int64).reshape(n_v, 4)
    veh_t = np.array([v.time_s for v in vehicles], dtype=np.float64)
    cur_mask = np.zeros(n_v, dtype=np.int64)
    stacked = _Stacked()
    mandatory: list[tuple[RequestId, ...]] = []
    for k, (v, cands) in enumerate(zip(vehicles, candidates, strict=True)):
        unpicked = unpicked_ids(v)
        if reassign_unpicked and unpicked:
            ids = [r.id for r in cands]
            missing = sorted(set(unpicked) - set(ids))
            if missing:
                raise ValueError(f"candidates: vehicle {v.id} misses its unpicked {missing}")
            onboard = set(v.onboard)
            base_sched = tuple(s for s in v.schedule if s.request_id in onboard)
            stacked.add(v, base_sched, requests)
            stacked.add(v, v.schedule, requests)
            pos = {rid: q for q, rid in enumerate(ids)}
            cur_mask[k] = sum(1 << pos[rid] for rid in unpicked)
            mandatory.append(tuple(v.onboard))
        else:
            stacked.add(v, v.schedule, requests)
            stacked.repeat()
            mandatory.append(tuple(sorted({*v.onboard, *unpicked})))
    if timing.rows is not None:  # on-demand routing: every row the enumeration may read
        timing.need(np.concatenate([
            veh_i[:, 0], stacked.nodes,
            [pool_by_id[rid].origin for rid in pool_ids],
            [pool_by_id[rid].destination for rid in pool_ids],
        ]).astype(np.int64))  # fmt: skip
    pool = [pool_by_id[rid] for rid in pool_ids]
    pool_f, pool_i = _pool_arrays(pool)
    share = shareability.matrix(pool_ids)
    obj, tables = _objective_args(timing)
    (v_count, v_cap, o_mask, o_first, o_end, o_value, s_off, f_code, f_node) = (
        enumerate_bundles_kernel(
            veh_i, veh_t, cur_mask, stacked.arrays(), cand, (pool_f, pool_i, share),
            int(shareability.capacity_seats), obj, tables, (int(max_bundles), int(max_schedules)),
        )
    )  # fmt: skip
    shareability.absorb(pool_ids, share)
    table = BundleTable(o_first, s_off, f_code, f_node)
    # every bundle's optional ids (its mask's bits over its vehicle's candidates, in id order)
    owner = np.repeat(np.arange(n_v), v_count)
    bits = (o_mask[:, None] >> np.arange(width)) & 1
    rows, cols = np.nonzero(bits)
    cand_ids = pool_i[cand, 2] if len(pool) else cand  # no pool: no bits set
    key_ids = cand_ids[owner[rows], cols].astype(np.int64)
    key_off = np.zeros(len(o_mask) + 1, dtype=np.int64)
    np.cumsum(bits.sum(axis=1), out=key_off[1:])
    served = key_off[1:] - key_off[:-1] + np.array([len(m) for m in mandatory])[owner]
    reward = timing.objective.reward_per_request(params.assignment_reward_s)
    if timing.objective.is_system_time:  # eq. 5: duration − π per request (`bundle_value`)
        values = (o_end - veh_t[owner]) - reward * served
    else:
        values = o_value - reward * served
    columns = FleetColumns(table, key_ids, key_off, o_end, values)
    first_of = (np.cumsum(v_count) - v_count).astype(np.int64)  # each vehicle's current bundle
    kept = _same_schedules(o_first[first_of], s_off, f_code, f_node, stacked).tolist()
    out: list[VehicleBundles] = []
    first = 0
    for k, v in enumerate(vehicles):
        n = int(v_count[k])
        bundles = BundleList(columns, v.id, mandatory[k], first, n, kept[k])
        out.append(VehicleBundles(v.id, bundles, mandatory[k], bool(v_cap[k])))
        first += n
    return out


def _same_schedules(
    schedule: np.ndarray,
    s_off: np.ndarray,
    f_code: np.ndarray,
    f_node: np.ndarray,
    stacked: _Stacked,
) -> np.ndarray:
    """For each vehicle k: is kept schedule `schedule[k]` (the kernel's output) stop for stop its
    current schedule (input row 2k + 1 of `stacked`)?"""
    lens = np.array(stacked.lens, dtype=np.int64)
    row_len = lens[1::2]
    row_start = (np.cumsum(lens) - lens)[1::2]
    out_len = s_off[schedule + 1] - s_off[schedule]
    same = out_len == row_len
    check = np.flatnonzero(same & (row_len > 0))
    if len(check):
        n = row_len[check]
        at_out = ranges(s_off[schedule[check]], n)
        at_in = ranges(row_start[check], n)
        codes = np.array(stacked.codes, dtype=np.int64)
        nodes = np.array(stacked.nodes, dtype=np.int64)
        differ = (f_code[at_out] != codes[at_in]) | (f_node[at_out] != nodes[at_in])
        bad = np.bincount(np.repeat(np.arange(len(check)), n), weights=differ, minlength=len(check))
        same[check] = bad == 0
    return same


class _Stacked:
    """Schedules as the kernel's rows (nodes, pick_of, floats, codes, lens), built in one go."""

    def __init__(self) -> None:
        self.nodes: list[int] = []
        self.pick_of: list[int] = []
        self.floats: list[tuple[float, float, float, float]] = []
        self.codes: list[int] = []
        self.lens: list[int] = []

    def add(self, vehicle: VehiclePlan, schedule: Schedule, requests: Mapping) -> None:
        if schedule:
            stop_rows(vehicle, schedule, requests, self.nodes, self.pick_of, self.floats)
            pickup = StopKind.PICKUP
            self.codes += [2 * s.request_id + (s.kind is pickup) for s in schedule]
        self.lens.append(len(schedule))

    def repeat(self) -> None:
        """The last schedule once more."""
        m = self.lens[-1]
        if m:
            self.nodes += self.nodes[-m:]
            self.pick_of += self.pick_of[-m:]
            self.floats += self.floats[-m:]
            self.codes += self.codes[-m:]
        self.lens.append(m)

    def arrays(self) -> tuple:
        lens = np.array(self.lens, dtype=np.int64)
        count, width = len(lens), max(1, int(lens.max(initial=0)))
        row = np.repeat(np.arange(count), lens)
        col = np.arange(len(row)) - np.repeat(np.cumsum(lens) - lens, lens)
        out = []
        for part, shape in ((self.nodes, ()), (self.pick_of, ()), (self.floats, (4,)),
                            (self.codes, ())):  # fmt: skip
            dtype = np.float64 if shape else np.int64
            flat = np.array(part, dtype=dtype).reshape(-1, *shape)
            table = np.zeros((count, width, *flat.shape[1:]), dtype=dtype)
            table[row, col] = flat
            out.append(table)
        return (*out, lens)


__all__ = [
    "Bundle",
    "BundleList",
    "FleetColumns",
    "Shareability",
    "VehicleBundles",
    "BundleTable",
    "candidate_requests",
    "fleet_bundles",
    "ilp_columns",
    "reach_s",
    "shareable",
    "unpicked_ids",
    "vehicle_bundles",
]
