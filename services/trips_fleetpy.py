"""Requests from a FleetPy demand file (`rq_time,start,end,request_id`).

`start` and `end` are FleetPy node indices, which a RoadNetwork loaded from FleetPy's `nodes.csv`
keeps as its external ids. Rows that cannot be used are counted per reason and the first few are
reported with their 1-based line number, as for the Data Portal files (`services.trips`).
FleetPy files report no trip duration or length, so `reported_s` and `reported_m` are NaN.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.network.core import RoadNetwork
from services.trips import (
    DropReport,
    TripTable,
    drop_report,
    malformed_examples,
    mark,
    parse_numbers,
    read_columns,
    require_trips,
)

FLEETPY_COLUMNS = {"time": "rq_time", "start": "start", "end": "end"}
MAX_RQ_TIME_S = 48 * 3600.0
"""A request time beyond two days is no time of the run's day (the window ends by 48 h)."""
REASONS = ("malformed_fields", "malformed_time", "malformed_node", "unknown_node", "same_node")


def _nodes(numbers: np.ndarray, network: RoadNetwork) -> np.ndarray:
    """Dense index of each external node number (int64), -1 if it is not one of the network's."""
    integral = np.isfinite(numbers) & (np.floor(numbers) == numbers)
    ids = np.where(integral, numbers, -1).astype(np.int64)
    unique, inverse = np.unique(ids, return_inverse=True)
    index = np.full(unique.shape, -1, dtype=np.int64)
    for k, external in enumerate(unique.tolist()):
        try:
            index[k] = network.node_of_external(external)
        except KeyError:
            pass  # counted as unknown_node by the caller
    return np.where(integral, index[inverse.reshape(ids.shape)], -1)


def load_fleetpy_demand(
    path: Path, network: RoadNetwork, *, max_examples: int = 20
) -> tuple[TripTable, DropReport]:
    """Load a FleetPy demand file onto `network`, sorted by (time_s, line)."""
    data = read_columns(path, FLEETPY_COLUMNS)
    col, n = data.values, len(data.line)
    time_s, _ = parse_numbers(col["time"])
    checks = [
        data.field_check(),
        data.check(
            "malformed_time",
            ~((time_s >= 0) & (time_s <= MAX_RQ_TIME_S)),
            "time",
            f"is not a time in seconds from 0 to {MAX_RQ_TIME_S:g} (48 h)",
        ),
    ]
    nodes = {}
    for end in ("start", "end"):
        numbers, _ = parse_numbers(col[end])
        nodes[end] = _nodes(numbers, network)
        integral = np.isfinite(numbers) & (np.floor(numbers) == numbers)
        checks.append(data.check("malformed_node", ~integral, end, "is not a node number"))
    for end in ("start", "end"):
        problem = f"is not a node of network {network.name!r}"
        checks.append(data.check("unknown_node", nodes[end] < 0, end, problem))
    code = np.zeros(n, dtype=np.int64)
    for reason, mask, _, _ in checks:
        mark(code, mask, reason, REASONS)
    mark(code, nodes["start"] == nodes["end"], "same_node", REASONS)

    keep = np.flatnonzero(code == 0)
    rows = keep[np.lexsort((data.line[keep], time_s[keep]))]
    nan = np.full(rows.shape, np.nan)
    table = TripTable(
        time_s=time_s[rows],
        origin=nodes["start"][rows].astype(np.int32),
        destination=nodes["end"][rows].astype(np.int32),
        reported_s=nan,
        reported_m=nan.copy(),
        line=data.line[rows],
    )
    examples = malformed_examples(checks, data.line, max_examples)
    report = drop_report(str(path), REASONS, code, examples)
    require_trips(path, report, code, data.line, REASONS)  # none kept: one error, as for Chicago
    return table, report
