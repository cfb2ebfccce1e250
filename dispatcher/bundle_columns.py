"""What a V2RB enumeration answers (`bundles.fleet_bundles`), kept as the kernel's arrays.

`FleetColumns` holds every bundle of one enumeration as columns and `BundleTable` their kept
schedules; a vehicle's `BundleList` makes a `Bundle` only when one is read, and the ILP reads the
columns of many vehicles at once (`ilp_columns`) without making any.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import overload

import numpy as np

from services.domain import Schedule, Stop, StopKind
from services.ids import NodeId, RequestId, VehicleId

Key = tuple[RequestId, ...]
"""Sorted ids of a bundle's optional requests."""


class BundleTable:
    """The kept schedules of one enumeration's bundles, as the kernel's flat arrays."""

    __slots__ = ("_codes", "_first", "_nodes", "_offsets")

    def __init__(self, first: np.ndarray, offsets: np.ndarray, codes: np.ndarray,
                 nodes: np.ndarray) -> None:  # fmt: skip
        self._first = first.tolist()
        self._offsets = offsets.tolist()
        self._codes = codes
        self._nodes = nodes

    def count(self, bundle: int) -> int:
        return self._first[bundle + 1] - self._first[bundle]

    def schedule(self, bundle: int, k: int) -> Schedule:
        s = self._first[bundle] + k
        lo, hi = self._offsets[s], self._offsets[s + 1]
        if lo == hi:
            return ()
        pickup, dropoff = StopKind.PICKUP, StopKind.DROPOFF
        return tuple(
            Stop(NodeId(node), RequestId(code >> 1), pickup if code & 1 else dropoff)
            for node, code in zip(
                self._nodes[lo:hi].tolist(), self._codes[lo:hi].tolist(), strict=True
            )  # fmt: skip
        )


@dataclass(frozen=True, slots=True)
class Bundle:
    vehicle_id: VehicleId
    request_ids: tuple[RequestId, ...]
    """Every request the bundle serves (mandatory and optional), sorted."""
    optional_ids: Key
    """Its optional requests, sorted: the ones the bundle adds to the mandatory set."""
    end_s: float
    """When the vehicle is free after the representative schedule."""
    objective_s: float
    """Eq. 5: (end − vehicle planning time) − π · len(request_ids); under the
    distance-and-user-times objective its value − its reward per request (`services.objective`),
    in cents despite the name."""
    is_current: bool = False
    """The vehicle's current bundle (what it is doing now)."""
    table: BundleTable | None = field(default=None, repr=False, compare=False)
    index: int = field(default=0, repr=False, compare=False)
    """Where its kept schedules are in `table`."""
    unchanged: bool = field(default=False, repr=False, compare=False)
    """Its `schedule` is the vehicle's schedule as `fleet_bundles` was given it (known from the
    kernel's arrays: a batch need not build it to see that the vehicle keeps its plan)."""

    @property
    def schedule(self) -> Schedule:
        """The representative (best) schedule."""
        assert self.table is not None
        return self.table.schedule(self.index, 0)

    @property
    def schedules(self) -> tuple[Schedule, ...]:
        """The kept schedules, best first (`schedule` is the first)."""
        assert self.table is not None
        return tuple(
            self.table.schedule(self.index, k) for k in range(self.table.count(self.index))
        )


@dataclass(frozen=True, slots=True)
class VehicleBundles:
    vehicle_id: VehicleId
    bundles: Sequence[Bundle]
    """The current bundle first, then (with reassignment) the on-board-only bundle, then by grade
    and sorted optional ids. From `fleet_bundles` a `BundleList` (each `Bundle` made when read;
    the ILP reads their columns, `ilp_columns`), else any sequence (a tuple)."""
    mandatory_ids: tuple[RequestId, ...]
    """Requests in every bundle; if any, the vehicle must be assigned one of its bundles."""
    cap_hit: bool = False
    """True if the enumeration reached `max_bundles_per_vehicle` (later bundles may be cut)."""

    def has_choice(self) -> bool:
        """More than one bundle, or one holding optional requests (the vehicle is in the ILP)."""
        b = self.bundles
        if isinstance(b, BundleList):  # (without making the bundle)
            return len(b) > 1 or b.optional_count(0) > 0
        return len(b) > 1 or bool(b[0].optional_ids)

    def unchanged(self, m: int) -> bool:
        """`bundles[m].unchanged`: its schedule is the vehicle's own."""
        b = self.bundles
        if isinstance(b, BundleList):  # (without making the bundle: only the current one can be)
            return m == 0 and b.current_unchanged
        return b[m].unchanged


class FleetColumns:
    """Every bundle of one enumeration as columns, global index b in the kernel's order: its
    optional ids `key_ids[key_off[b]:key_off[b + 1]]`, `ends[b]`, `values[b]` (the objective);
    its schedules in `table`. A `Bundle` is made from them only when asked for (`BundleList`)."""

    __slots__ = ("ends", "key_ids", "key_ids_array", "key_off", "key_off_array", "table",
                 "values", "values_array")  # fmt: skip

    def __init__(self, table: BundleTable, key_ids: np.ndarray, key_off: np.ndarray,
                 ends: np.ndarray, values: np.ndarray) -> None:  # fmt: skip
        self.table = table
        self.key_ids_array, self.key_off_array, self.values_array = key_ids, key_off, values
        self.key_ids: list[RequestId] = key_ids.tolist()
        self.key_off: list[int] = key_off.tolist()
        self.ends: list[float] = ends.tolist()
        self.values: list[float] = values.tolist()


class BundleList(Sequence[Bundle]):
    """One vehicle's bundles of a `FleetColumns` (its `size` from global index `first`; the
    first is the current one), each `Bundle` made on first access and kept."""

    __slots__ = ("_made", "columns", "current_unchanged", "first", "mandatory_ids", "size",
                 "vehicle_id")  # fmt: skip

    def __init__(self, columns: FleetColumns, vehicle_id: VehicleId,
                 mandatory_ids: tuple[RequestId, ...], first: int, size: int,
                 current_unchanged: bool = False) -> None:  # fmt: skip
        self.columns = columns
        self.current_unchanged = current_unchanged
        self.vehicle_id = vehicle_id
        self.mandatory_ids = mandatory_ids
        self.first = first
        self.size = size
        self._made: list[Bundle | None] = [None] * size

    def __len__(self) -> int:
        return self.size

    @overload
    def __getitem__(self, m: int) -> Bundle: ...
    @overload
    def __getitem__(self, m: slice) -> tuple[Bundle, ...]: ...
    def __getitem__(self, m: int | slice) -> Bundle | tuple[Bundle, ...]:
        if isinstance(m, slice):
            return tuple(self[q] for q in range(*m.indices(self.size)))
        q = m + self.size if m < 0 else m
        if not 0 <= q < self.size:
            raise IndexError(f"bundle {m} of {self.size}")
        got = self._made[q]
        if got is None:
            c, b, must = self.columns, self.first + q, self.mandatory_ids
            key = tuple(c.key_ids[c.key_off[b] : c.key_off[b + 1]])
            all_ids = tuple(sorted(must + key)) if must else key
            got = Bundle(self.vehicle_id, all_ids, key, c.ends[b], c.values[b], q == 0, c.table, b,
                         q == 0 and self.current_unchanged)  # fmt: skip
            self._made[q] = got
        return got

    def __iter__(self) -> Iterator[Bundle]:
        return (self[q] for q in range(self.size))

    def optional_count(self, q: int) -> int:
        """`len(self[q].optional_ids)`."""
        b = self.first + q
        return self.columns.key_off[b + 1] - self.columns.key_off[b]

    def __eq__(self, other: object) -> bool:
        if isinstance(other, BundleList | tuple | list):
            return tuple(self) == tuple(other)
        return NotImplemented

    def __hash__(self) -> int:
        return hash(tuple(self))

    def __repr__(self) -> str:
        return repr(tuple(self))


def ilp_columns(
    per_vehicle: Sequence[VehicleBundles],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the ILP reads of `per_vehicle`'s bundles, variable k being the k-th bundle (vehicle
    by vehicle, bundles in order): every bundle's `objective_s` (float64 (K,)) and every
    (request id, k) of a bundle's `request_ids`, sorted by request id then k (two int64 arrays).
    The bundles of a `BundleList` are read from its columns, without making them."""
    starts = np.cumsum([0, *(len(vb.bundles) for vb in per_vehicle)]).tolist()
    objective_s = np.zeros(starts[-1], dtype=np.float64)
    rid_parts: list[np.ndarray] = [np.zeros(0, dtype=np.int64)]
    var_parts: list[np.ndarray] = [np.zeros(0, dtype=np.int64)]
    lazy: dict[int, tuple[FleetColumns, list[int]]] = {}
    for i, vb in enumerate(per_vehicle):
        bl = vb.bundles
        if isinstance(bl, BundleList):
            lazy.setdefault(id(bl.columns), (bl.columns, []))[1].append(i)
            continue
        k0 = starts[i]
        objective_s[k0 : k0 + len(bl)] = [b.objective_s for b in bl]
        rid_parts.append(np.array([r for b in bl for r in b.request_ids], dtype=np.int64))
        n_ids = np.array([len(b.request_ids) for b in bl], dtype=np.int64)
        var_parts.append(np.repeat(np.arange(k0, k0 + len(bl), dtype=np.int64), n_ids))
    for columns, which in lazy.values():
        lists = [bl for i in which if isinstance(bl := per_vehicle[i].bundles, BundleList)]
        count = np.array([bl.size for bl in lists], dtype=np.int64)
        k0 = np.array([starts[i] for i in which], dtype=np.int64)
        first = np.array([bl.first for bl in lists], dtype=np.int64)
        var, g = ranges(k0, count), ranges(first, count)  # variable, its global bundle
        objective_s[var] = columns.values_array[g]
        off = columns.key_off_array
        n_key = off[g + 1] - off[g]  # optional ids of each bundle
        rid_parts.append(columns.key_ids_array[ranges(off[g], n_key)])
        var_parts.append(np.repeat(var, n_key))
        # the mandatory ids of a vehicle on each of its variables
        must = [bl.mandatory_ids for bl in lists]
        n_must = np.array([len(m) for m in must], dtype=np.int64)
        pairs = n_must * count
        if pairs.sum():
            must_ids = np.array([r for m in must for r in m], dtype=np.int64)
            p = ranges(np.zeros(len(pairs), dtype=np.int64), pairs)
            per_count = np.repeat(count, pairs)
            must_first = np.cumsum(n_must) - n_must
            rid_parts.append(must_ids[np.repeat(must_first, pairs) + p // per_count])
            var_parts.append(np.repeat(k0, pairs) + p % per_count)
    rids, ks = np.concatenate(rid_parts), np.concatenate(var_parts)
    order = np.lexsort((ks, rids))
    return objective_s, rids[order], ks[order]


def ranges(start: np.ndarray, count: np.ndarray) -> np.ndarray:
    """start[i], start[i] + 1, …, start[i] + count[i] − 1 for each i, one after the other."""
    total = int(count.sum())
    shift = np.repeat(start - (np.cumsum(count) - count), count)
    return (np.arange(total, dtype=np.int64) + shift).astype(np.int64)


__all__ = ["Bundle", "BundleList", "BundleTable", "FleetColumns", "Key", "VehicleBundles",
           "ilp_columns", "ranges"]  # fmt: skip
