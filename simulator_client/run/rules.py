"""`ridepool simulate`'s rules: the paper's or FleetPy's profile, each rule also its own option.

A profile sets every rule; an explicit option overrides its rule. `--rules paper` leaves the
re-assignment of unpicked requests at `AssignmentConfig`'s default; `--rules fleetpy` turns it on
whatever the default. `kpis.json` records the rules in force under "rules".
"""

from __future__ import annotations

import argparse
import csv
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from services.cli_numbers import non_negative
from services.cli_options import input_file
from services.fleet_placement import PLACEMENTS
from services.objective_names import (
    FLEETPY_DISTANCE_COST_CT_PER_M,
    FLEETPY_VALUE_OF_TIME_CT_PER_S,
    OBJECTIVES,
)
from services.service_rules import DETOUR_LIMITS, RELEASES

if TYPE_CHECKING:
    from dispatcher.types import AssignmentConfig
    from services.domain import ServiceParams
    from services.network.core import RoadNetwork
    from services.scenario import Scenario

PROFILES: dict[str, dict[str, Any]] = {
    "paper": {
        "release": "request",
        "detour_limit": "paper",
        "objective": "system-time",
        "fleet_placement": "uniform",
    },
    "fleetpy": {
        "release": "floored",
        "detour_limit": "fleetpy",
        "objective": "distance-and-user-times",
        "reassign_unpicked": True,
        "fleet_placement": "fleetpy",
    },
}


def add_rules_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("rules (a profile; each rule also on its own)")
    g.add_argument(
        "--rules",
        choices=tuple(PROFILES),
        default="paper",
        help="paper: release at the request time, detour from the pick-up's departure, eq. 5, "
        "uniform fleet placement (default); fleetpy: FleetPy's release, detour limit, "
        "objective, re-assignment and fleet placement",
    )
    g.add_argument(
        "--release",
        choices=RELEASES,
        default=None,
        help="request: waits from the request time; floored: request time floored to the "
        "batch step, waits from there (FleetPy); default: the --rules profile's (paper: request)",
    )
    g.add_argument(
        "--detour-limit",
        choices=DETOUR_LIMITS,
        default=None,
        help="paper: 1.4 x direct from the pick-up's departure; fleetpy: 1.4 x (direct + "
        "boarding) from the start of boarding; default: the --rules profile's (paper: paper)",
    )
    g.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default=None,
        help="system-time: eq. 5; distance-and-user-times: FleetPy's distance cost + value of "
        "the customers' waiting and riding time; default: the --rules profile's "
        "(paper: system-time)",
    )
    g.add_argument(
        "--value-of-time-ct-per-s",
        type=non_negative,
        default=FLEETPY_VALUE_OF_TIME_CT_PER_S,
        help="distance-and-user-times: cents per customer-second "
        f"(default {FLEETPY_VALUE_OF_TIME_CT_PER_S}, FleetPy's)",
    )
    g.add_argument(
        "--distance-cost-ct-per-m",
        type=non_negative,
        default=FLEETPY_DISTANCE_COST_CT_PER_M,
        help="distance-and-user-times: cents per vehicle metre "
        f"(default {FLEETPY_DISTANCE_COST_CT_PER_M}, FleetPy's)",
    )
    g.add_argument(
        "--fleet-placement",
        choices=PLACEMENTS,
        default=None,
        help="uniform: each vehicle on a seeded uniform access node; fleetpy: FleetPy's draw "
        "(its stop-only nodes, numpy's MT19937 seeded with --seed; seed 0 is FleetPy's "
        "example fleet); default: the --rules profile's (paper: uniform); "
        "--initial-positions overrides it",
    )
    g.add_argument(
        "--initial-positions",
        type=input_file,
        default=None,
        help="CSV of the fleet's start nodes (column node_index, FleetPy node numbers): one row "
        "per vehicle, or with a probability column a distribution drawn from as FleetPy draws "
        "from its init_veh_dist.csv (MT19937 seeded with --seed); default: none (the fleet is "
        "placed by --fleet-placement)",
    )


def rules_of(args: argparse.Namespace) -> dict[str, Any]:
    """The rules in force: the profile's, with the explicit options over them."""
    rules = dict(PROFILES[args.rules])
    for name in ("release", "detour_limit", "objective", "fleet_placement"):
        value = getattr(args, name, None)
        if value is not None:
            rules[name] = value
    if getattr(args, "lock_assigned", False):  # the re-assignment rule's own option
        rules["reassign_unpicked"] = False
    return rules


def apply_rules(
    args: argparse.Namespace, params: ServiceParams, config: AssignmentConfig
) -> tuple[ServiceParams, AssignmentConfig]:
    rules = rules_of(args)
    params = replace(
        params,
        release=rules["release"],
        detour_limit=rules["detour_limit"],
        objective=rules["objective"],
        value_of_time_ct_per_s=args.value_of_time_ct_per_s,
        distance_cost_ct_per_m=args.distance_cost_ct_per_m,
    )
    if "reassign_unpicked" in rules:
        config = replace(config, reassign_unpicked=bool(rules["reassign_unpicked"]))
    return params, config


def rules_record(
    profile: str,
    params: ServiceParams,
    config: AssignmentConfig,
    positions: Path | None,
    fleet_placement: str = "uniform",
) -> dict[str, Any]:
    """kpis.json's "rules" block."""
    drawn = "seeded uniform" if fleet_placement == "uniform" else "FleetPy's draw"
    record: dict[str, Any] = {
        "profile": profile,
        "release": params.release,
        "detour_limit": params.detour_limit,
        "reassign_unpicked": config.reassign_unpicked,
        "objective": params.objective,
        "fleet_placement": fleet_placement if positions is None else "file",
        "initial_positions": str(positions) if positions is not None else drawn,
    }
    if params.objective != "system-time":
        record["value_of_time_ct_per_s"] = params.value_of_time_ct_per_s
        record["distance_cost_ct_per_m"] = params.distance_cost_ct_per_m
    return record


def read_positions(path: Path, network: RoadNetwork, fleet_size: int, seed: int) -> list[int]:
    """Dense start nodes of the fleet from `path` (see `--initial-positions`); a probability
    column is drawn from as FleetPy draws from its init_veh_dist.csv (services.fleet_placement)."""
    from services.fleet_placement import fleetpy_start_nodes

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or "node_index" not in rows[0]:
        raise ValueError(f"--initial-positions {path}: needs a node_index column")
    nodes = []
    for line, row in enumerate(rows, start=2):
        try:
            nodes.append(network.node_of_external(int(row["node_index"])))
        except (KeyError, ValueError):
            raise ValueError(
                f"--initial-positions {path} line {line}: node_index {row['node_index']!r} is "
                f"not a node of network {network.name!r}"
            ) from None
    if "probability" in rows[0]:
        weights = []
        for line, row in enumerate(rows, start=2):
            try:
                weights.append(float(row["probability"]))
            except (TypeError, ValueError):
                raise ValueError(
                    f"--initial-positions {path} line {line}: probability "
                    f"{row['probability']!r} is not a number"
                ) from None
        if not (all(w >= 0 for w in weights) and sum(weights) > 0):
            raise ValueError(f"--initial-positions {path}: probabilities must be >= 0, sum > 0")
        return fleetpy_start_nodes(nodes, fleet_size, seed, weights)
    if len(nodes) != fleet_size:
        raise ValueError(
            f"--initial-positions {path}: {len(nodes)} rows for --fleet {fleet_size} vehicles"
        )
    return [int(x) for x in nodes]


def placed_start_nodes(
    placement: str, scenario: Scenario, fleet_size: int, seed: int
) -> list[int] | None:
    """The fleet's start nodes under `--fleet-placement` (None: the world's seeded uniform draw).

    fleetpy: FleetPy draws among its network's stop-only nodes, or all its nodes if it has none
    (`services.fleet_placement`); on fleetpy-example those are read from its nodes.csv (node
    numbers as FleetPy's), elsewhere every node of the network in its own order."""
    if placement == "uniform":
        return None
    from services.fleet_placement import fleetpy_start_nodes

    network = scenario.network
    if scenario.name == "fleetpy-example":
        from services.data_paths import data_dir
        from services.network.fleetpy import stop_only_ids

        candidates = stop_only_ids(data_dir() / "fleetpy_example" / "network")
        if candidates.size == 0:
            candidates = np.sort(network.external_ids)
        return [
            int(network.node_of_external(int(x)))
            for x in fleetpy_start_nodes(candidates, fleet_size, seed)
        ]
    return fleetpy_start_nodes(np.arange(network.node_count), fleet_size, seed)
