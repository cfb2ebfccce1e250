"""The paper's KPIs (§6) and the run's tables, computed from the event log alone.

Definitions (see `simulator_client.world.events` for when things happen):
  - served: delivered (picked up and dropped off); wait = pick-up begin - request time;
  - relative detour = ride time / direct time - 1, ride time = drop-off arrival - pick-up departure;
  - VRH: time with at least one customer on board, summed over vehicles, per vehicle, in hours;
  - empty km: legs driven with nobody on board, including repositioning legs;
  - saved distance = 1 - fleet km / sum of the direct km of the served requests;
  - mean occupancy = passenger-km / vehicle-km;
  - shared ride: a served request whose time on board overlaps (for a positive time) with another
    customer's on the same vehicle.
Undefined values (a share of zero requests, the median of nothing) are None, so the JSON holds
no NaN. Timing KPIs are the only ones that differ between two runs of the same seed.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from services.timefmt import format_hhmm
from simulator_client.world.events import (
    DroppedOff,
    Event,
    Moved,
    PickedUp,
    Rejected,
    RequestReceived,
    VehicleState,
    write_events,
)

TIMING_KPIS = ("assignment_step_s", "repositioning_step_s", "peak_memory_mb", "kernel_compile_s")
"""Measured KPIs (wall clock, memory): the only ones not reproduced exactly by a rerun with the
same seed."""


def peak_memory_mb() -> float:
    """The largest resident set so far of this process or of any of its finished children (the
    sampling workers), in MB (Linux `ru_maxrss`, KiB)."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, children) / 1024.0


@dataclass(frozen=True, eq=False)
class RunResult:
    """Everything a run produced; `write_outputs` writes it."""

    events: list[Event]
    kpis: dict[str, Any]
    fleet_states: pd.DataFrame
    zones: pd.DataFrame
    scenario: Any = None
    """The run's scenario: its network's external ids name the nodes in the files; with it the
    folder also gets requests.parquet, vehicles.parquet and zones.geojson."""


@dataclass(frozen=True, slots=True)
class StateInterval:
    vehicle_id: int
    start_s: float
    end_s: float
    state: str
    onboard: int
    node: int


def state_intervals(events: Sequence[Event], *, final_s: float) -> list[StateInterval]:
    """Per-vehicle state intervals from the `VehicleState` records; the last runs to `final_s`."""
    last: dict[int, VehicleState] = {}
    out: list[StateInterval] = []
    for e in events:
        if type(e) is VehicleState:
            prev = last.get(e.vehicle_id)
            if prev is not None and e.time_s > prev.time_s:
                out.append(_interval(prev, e.time_s))
            last[e.vehicle_id] = e
    for vid in sorted(last):
        prev = last[vid]
        if final_s > prev.time_s:
            out.append(_interval(prev, final_s))
    return out


def _interval(s: VehicleState, end_s: float) -> StateInterval:
    return StateInterval(s.vehicle_id, s.time_s, end_s, s.state, s.onboard, s.node)


def compute_kpis(
    events: Sequence[Event],
    *,
    fleet_size: int,
    final_s: float,
    assignment_step_s: Sequence[float] = (),
    repositioning_step_s: Sequence[float] = (),
    meta: Mapping[str, Any] | None = None,
    solver: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The KPI dict (`kpis.json`): `meta` (scenario, fleet, seed, parameters) plus the measures,
    plus `solver`, the counts of the solvers' shortcuts (`services.solver_counts`), if given."""
    requests = {e.request_id: e for e in events if type(e) is RequestReceived}
    picked = {e.request_id: e for e in events if type(e) is PickedUp}
    dropped = {e.request_id: e for e in events if type(e) is DroppedOff}
    served = sorted(rid for rid in dropped if rid in picked and rid in requests)
    waits = [picked[r].time_s - requests[r].time_s for r in served]
    detours = [
        (dropped[r].arrive_s - picked[r].depart_s) / requests[r].direct_time_s - 1.0
        for r in served
        if requests[r].direct_time_s > 0
    ]
    km = {"empty": 0.0, "occupied": 0.0, "repositioning": 0.0}
    passenger_km = 0.0
    for e in events:
        if type(e) is Moved:
            km[e.leg] += e.distance_m / 1000.0
            passenger_km += e.onboard * e.distance_m / 1000.0
    vkm = km["empty"] + km["occupied"] + km["repositioning"]
    direct_km = sum(requests[r].direct_distance_m for r in served) / 1000.0
    occupied_s = sum(
        i.end_s - i.start_s for i in state_intervals(events, final_s=final_s) if i.onboard > 0
    )
    shared = _shared_requests(picked, dropped, served)
    out: dict[str, Any] = dict(meta or {})
    out.update(
        {
            "fleet": fleet_size,
            "final_s": final_s,
            "requests": len(requests),
            "served": len(served),
            "rejected": sum(1 for e in events if type(e) is Rejected),
            "served_share": _ratio(len(served), len(requests)),
            "mean_wait_s": _num(np.mean(waits)) if waits else None,
            "median_wait_s": _num(np.median(waits)) if waits else None,
            "p90_wait_s": _num(np.percentile(waits, 90)) if waits else None,
            "mean_rel_detour": _num(np.mean(detours)) if detours else None,
            "vrh_per_vehicle_h": _ratio(occupied_s / 3600.0, fleet_size),
            "vkm": vkm,
            "vkm_empty": km["empty"],
            "vkm_occupied": km["occupied"],
            "vkm_repositioning": km["repositioning"],
            "empty_vkm_share": _ratio(km["empty"] + km["repositioning"], vkm),
            "repositioning_vkm_share": _ratio(km["repositioning"], vkm),
            "saved_distance": None if direct_km <= 0 else 1.0 - vkm / direct_km,
            "mean_occupancy": _ratio(passenger_km, vkm),
            "shared_rides_share": _ratio(len(shared), len(served)),
            "assignment_step_s": step_stats(assignment_step_s),
            "repositioning_step_s": step_stats(repositioning_step_s),
        }
    )
    if solver is not None:
        out["solver"] = dict(solver)
    return out


def _shared_requests(
    picked: Mapping[int, PickedUp], dropped: Mapping[int, DroppedOff], served: Sequence[int]
) -> set[int]:
    """Served requests whose on-board interval overlaps another's on the same vehicle."""
    by_vehicle: dict[int, list[tuple[float, float, int]]] = {}
    for rid in served:
        p = picked[rid]
        by_vehicle.setdefault(p.vehicle_id, []).append((p.time_s, dropped[rid].time_s, rid))
    shared: set[int] = set()
    for vid in sorted(by_vehicle):
        active: list[tuple[float, float, int]] = []
        for start, end, rid in sorted(by_vehicle[vid]):
            active = [a for a in active if a[1] > start]
            if active and end > start:
                shared.add(rid)
                shared.update(a[2] for a in active)
            active.append((start, end, rid))
    return shared


def step_stats(values: Sequence[float]) -> dict[str, float | int | None]:
    """{count, mean, median, p95, max} of step times in seconds."""
    if not values:
        return {"count": 0, "mean": None, "median": None, "p95": None, "max": None}
    arr = np.asarray(values, dtype=float)
    return {
        "count": int(arr.size),
        "mean": _num(arr.mean()),
        "median": _num(np.median(arr)),
        "p95": _num(np.percentile(arr, 95)),
        "max": _num(arr.max()),
    }


def deterministic_kpis(kpis: Mapping[str, Any]) -> dict[str, Any]:
    """The KPIs without the wall-clock ones: equal for two runs with the same inputs and seed."""
    return {k: v for k, v in kpis.items() if k not in TIMING_KPIS}


def _ratio(num: float, den: float) -> float | None:
    return None if den == 0 else float(num) / float(den)


def _num(x: Any) -> float:
    return float(x)


# -- tables ------------------------------------------------------------------------------------


def fleet_state_table(
    events: Sequence[Event],
    *,
    capacity_seats: int,
    start_s: float,
    final_s: float,
    step_s: float = 60.0,
) -> pd.DataFrame:
    """Vehicle counts per state at every simulated minute start_s, start_s + 60, ... <= final_s."""
    changes = sorted((e for e in events if type(e) is VehicleState), key=lambda e: e.time_s)
    max_n = max([capacity_seats, *(e.onboard for e in changes)])
    labels = ["idle", "repositioning", "to_pickup", *(f"occupied_{n}" for n in range(1, max_n + 1))]
    current: dict[int, str] = {}
    counts = dict.fromkeys(labels, 0)
    rows: list[dict[str, Any]] = []
    i = 0
    steps = int(np.floor((final_s - start_s) / step_s + 1e-9)) if final_s >= start_s else -1
    for k in range(steps + 1):
        t = start_s + k * step_s
        while i < len(changes) and changes[i].time_s <= t:
            e = changes[i]
            label = f"occupied_{e.onboard}" if e.onboard else e.state
            old = current.get(e.vehicle_id)
            if old is not None:
                counts[old] -= 1
            counts[label] += 1
            current[e.vehicle_id] = label
            i += 1
        rows.append({"time_s": t, "clock": format_hhmm(t), **counts})
    return pd.DataFrame(rows, columns=["time_s", "clock", *labels])


def zone_table(
    events: Sequence[Event],
    *,
    zone_of_node: Any,
    zone_count: int,
    final_s: float,
    centroids: Sequence[int] | None = None,
) -> pd.DataFrame:
    """Per origin zone: requests, served, unserved; per zone: vehicle idle seconds.

    `zone_of_node` is an array indexed by node id (or a function of the node id); nodes outside
    every zone (a negative zone id) are counted in a last row with zone -1, if there are any.
    """
    zone = zone_of_node if callable(zone_of_node) else np.asarray(zone_of_node).__getitem__
    # index zone_count collects nodes outside every zone (zone id -1), if there are any
    requests = np.zeros(zone_count + 1, dtype=np.int64)
    served = np.zeros(zone_count + 1, dtype=np.int64)
    idle_s = np.zeros(zone_count + 1, dtype=np.float64)

    def index(node: int) -> int:
        z = int(zone(node))
        return z if 0 <= z < zone_count else zone_count

    origin = {e.request_id: e.origin for e in events if type(e) is RequestReceived}
    delivered = {e.request_id for e in events if type(e) is DroppedOff}
    for rid in sorted(origin):
        z = index(origin[rid])
        requests[z] += 1
        served[z] += rid in delivered
    for iv in state_intervals(events, final_s=final_s):
        if iv.state == "idle":
            idle_s[index(iv.node)] += iv.end_s - iv.start_s
    rows = zone_count + int(requests[-1] > 0 or idle_s[-1] > 0)
    frame = pd.DataFrame(
        {
            "zone": np.append(np.arange(zone_count, dtype=np.int64), -1)[:rows],
            "requests": requests[:rows],
            "served": served[:rows],
            "unserved": (requests - served)[:rows],
            "idle_vehicle_s": idle_s[:rows],
        }
    )
    if centroids is not None:
        nodes = np.append(np.asarray(centroids, dtype=np.int64), -1)[:rows]
        frame.insert(1, "centroid_node", nodes)
    return frame


# -- outputs -----------------------------------------------------------------------------------


def write_outputs(result: RunResult, out_dir: Path, *, events_csv: bool = False) -> list[Path]:
    """Write kpis.json, events.parquet (+ events.csv), fleet_states.csv and zones.csv; with the
    scenario also requests.parquet, vehicles.parquet and zones.geojson (docs/OUTPUTS.md)."""
    from simulator_client.run.outputs import write_user_files

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    kpis_path = out_dir / "kpis.json"
    kpis_path.write_text(json.dumps(result.kpis, sort_keys=True, indent=2, default=_json) + "\n")
    network = None if result.scenario is None else result.scenario.network
    ids = None if network is None else network.external_ids
    paths = [kpis_path, *write_events(result.events, out_dir, csv=events_csv, external_ids=ids)]
    zones = result.zones
    if ids is not None and "centroid_node" in zones:
        node = zones["centroid_node"].to_numpy()
        external = np.where(node >= 0, np.asarray(ids)[np.maximum(node, 0)], -1)
        zones = zones.assign(centroid_node=external)
    for name, frame in (("fleet_states.csv", result.fleet_states), ("zones.csv", zones)):
        frame.to_csv(out_dir / name, index=False)
        paths.append(out_dir / name)
    if result.scenario is not None:
        paths += write_user_files(
            result.events,
            scenario=result.scenario,
            zones=result.zones,
            final_s=float(result.kpis["final_s"]),
            out_dir=out_dir,
        )
    return paths


def _json(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (set, frozenset, tuple)):
        return sorted(value) if isinstance(value, (set, frozenset)) else list(value)
    return str(value)


_TABLE = (
    ("requests", "requests", "{:d}"),
    ("served", "served", "{:d}"),
    ("served_share", "served share", "pct"),
    ("mean_wait_s", "mean wait", "{:.1f} s"),
    ("median_wait_s", "median wait", "{:.1f} s"),
    ("p90_wait_s", "p90 wait", "{:.1f} s"),
    ("mean_rel_detour", "mean relative detour", "pct"),
    ("vrh_per_vehicle_h", "VRH per vehicle", "{:.2f} h"),
    ("vkm", "fleet km", "{:.1f} km"),
    ("empty_vkm_share", "empty km share", "pct"),
    ("repositioning_vkm_share", "repositioning km share", "pct"),
    ("saved_distance", "saved distance", "pct"),
    ("mean_occupancy", "mean occupancy", "{:.2f}"),
    ("shared_rides_share", "shared rides", "pct"),
)

_STEP_ROWS = (
    ("assignment_step_s", "assignment step"),
    ("repositioning_step_s", "repositioning step"),
)


def format_kpi_table(kpis: Mapping[str, Any]) -> str:
    """The headline KPIs as an aligned two-column text table for the terminal."""
    rows: list[tuple[str, str]] = []
    head = [(k, kpis.get(k)) for k in ("scenario", "fleet", "seed", "repositioning")]
    if any(v is not None for _, v in head):
        rows.append(("run", ", ".join(f"{k} {v}" for k, v in head if v is not None)))
    for key, label, fmt in _TABLE:
        if key in kpis:
            rows.append((label, _fmt(kpis[key], fmt)))
    for key, label in _STEP_ROWS:
        stats = kpis.get(key)
        if isinstance(stats, Mapping) and stats.get("count"):
            med, p95, top = stats["median"], stats["p95"], stats["max"]
            rows.append((label, f"median {med:.3f} s, p95 {p95:.3f} s, max {top:.3f} s"))
    if kpis.get("peak_memory_mb") is not None:
        rows.append(("peak memory", f"{kpis['peak_memory_mb']:.0f} MB"))
    width = max((len(label) for label, _ in rows), default=0)
    return "\n".join(f"{label:<{width}}  {value}" for label, value in rows)


def _fmt(value: Any, fmt: str) -> str:
    if value is None:
        return "-"
    if fmt == "pct":
        return f"{100.0 * value:.1f} %"
    return fmt.format(value)
