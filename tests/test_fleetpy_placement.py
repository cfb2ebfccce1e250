"""FleetPy's fleet placement (services.fleet_placement, `--fleet-placement`): the candidates, the
order of the draws and the pick of each draw, and its use by `ridepool simulate`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from services.fleet_placement import fleetpy_start_nodes, fleetpy_vehicle_order
from services.network.fleetpy import stop_only_ids
from simulator_client.cli.main import main

DATA = Path(__file__).resolve().parents[1] / "data" / "fleetpy_example"


def test_the_vehicles_are_drawn_in_the_set_order_of_their_ids():
    order = fleetpy_vehicle_order(10)
    assert sorted(order) == list(range(10))
    assert order == [vid for _op, vid in {(0, v) for v in range(10)}]
    assert order != list(range(10))  # so vehicle 0 does not get the first draw


@pytest.mark.parametrize(("seed", "fleet", "count"), [(0, 10, 28), (3, 30, 28), (7, 5, 3)])
def test_each_draw_picks_the_candidate_its_uniform_number_falls_on(seed, fleet, count):
    """Vehicle k in FleetPy's order takes draw 2k (draw 2k + 1 is its state of charge); the
    running sum of 1 / count first reaches r at candidate ceil(r x count) - 1."""
    candidates = list(range(100, 100 + count))
    got = fleetpy_start_nodes(candidates, fleet, seed)
    draws = np.random.RandomState(seed).random_sample(2 * fleet)[::2]
    expected = [0] * fleet
    for k, vid in enumerate(fleetpy_vehicle_order(fleet)):
        expected[vid] = candidates[max(math.ceil(draws[k] * count) - 1, 0)]
    assert got == expected


def test_example_candidates_are_its_stop_only_nodes_where_all_demand_is():
    stops = stop_only_ids(DATA / "network")
    assert stops.tolist() == list(range(2966, 2994))
    demand = np.loadtxt(DATA / "demand" / "example_400.csv", delimiter=",", skiprows=1)
    assert set(demand[:, 1].astype(int)) | set(demand[:, 2].astype(int)) <= set(stops.tolist())
    with pytest.raises(ValueError, match="no candidate nodes"):
        fleetpy_start_nodes([], 3, 0)


RUN = ["--scenario", "fleetpy-example", "--demand", "example_100", "--fleet", "4", "--end", "5m"]


def test_simulate_places_the_fleet_by_the_rule(tmp_path, capsys):
    import pandas as pd

    starts = {}
    for placement in ("uniform", "fleetpy"):
        out = tmp_path / placement
        argv = [
            "simulate",
            *RUN,
            "--fleet-placement",
            placement,
            "--no-progress",
            "--out",
            str(out),
        ]
        assert main(argv) == 0
        kpis = json.loads((out / "kpis.json").read_text())
        assert kpis["rules"]["fleet_placement"] == placement
        assert kpis["rules"]["profile"] == "paper"
        vehicles = pd.read_parquet(out / "vehicles.parquet").sort_values("vehicle_id")
        starts[placement] = vehicles["start_node"].astype(int).tolist()  # FleetPy's numbers
    drawn = fleetpy_start_nodes(stop_only_ids(DATA / "network"), 4, 0)
    assert starts["fleetpy"] == drawn
    assert not set(starts["uniform"]) <= set(range(2966, 2994))
