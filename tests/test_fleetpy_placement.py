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


def test_a_distribution_file_is_drawn_from_by_its_running_sum_in_file_order():
    """FleetPy's init_veh_dist.csv: draw 2k goes to vehicle k of FleetPy's order and lands on the
    first row whose running sum of probabilities reaches it."""
    candidates, probabilities = [50, 10, 30], [0.5, 0.25, 0.25]
    got = fleetpy_start_nodes(candidates, 8, 4, probabilities)
    draws = np.random.RandomState(4).random_sample(16)[::2]
    bounds = np.cumsum(probabilities)
    expected = [0] * 8
    for k, vid in enumerate(fleetpy_vehicle_order(8)):
        expected[vid] = candidates[int(np.searchsorted(bounds, draws[k]))]
    assert got == expected
    assert fleetpy_start_nodes(candidates, 8, 4, [2.0, 1.0, 1.0]) == got  # scaled to sum 1
    assert fleetpy_start_nodes([1, 2], 6, 0, [0.0, 1.0]) == [2] * 6
    with pytest.raises(ValueError, match="probabilities must be >= 0"):
        fleetpy_start_nodes([1, 2], 3, 0, [0.5, -0.5])


def test_initial_positions_with_probabilities_and_a_bad_one(tmp_path, capsys):
    from services.scenario_build import ScenarioConfig, build_scenario
    from simulator_client.run.rules import read_positions

    net = build_scenario(ScenarioConfig(name="fleetpy-example", demand="example_100")).network
    path = tmp_path / "init_veh_dist.csv"
    path.write_text("node_index,probability\n2992,0.75\n2967,0.25\n")
    expected = fleetpy_start_nodes([2992, 2967], 5, 1, [0.75, 0.25])
    assert read_positions(path, net, 5, 1) == [net.node_of_external(n) for n in expected]
    path.write_text("node_index,probability\n2992,0.75\n2967,lots\n")
    argv = ["simulate", *RUN, "--initial-positions", str(path), "--out", str(tmp_path / "x")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("ridepool: error:")]
    assert len(errors) == 1 and "line 3: probability 'lots' is not a number" in errors[0]
