"""Every file of a run folder, read as a user would, checked against docs/OUTPUTS.md; and
`ridepool report` on that folder."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import shapely.geometry

from services.scenario_build import ScenarioConfig, build_scenario
from simulator_client.cli.main import main
from simulator_client.run.kpis import format_kpi_table

DOC = Path(__file__).resolve().parents[1] / "docs" / "OUTPUTS.md"
RUN = ["--scenario", "fleetpy-example", "--demand", "example_100", "--fleet", "5"]
RUN += ["--end", "0:20", "--no-progress", "--json"]
NODE_COLUMNS = ("node", "from_node", "to_node", "target_node", "origin", "destination")


def documented() -> dict[str, list[str]]:
    """file name -> the names in the first column of its section's table, in order."""
    sections: dict[str, list[str]] = {}
    current = None
    for line in DOC.read_text().splitlines():
        heading = re.fullmatch(r"## `([^`]+)`", line)
        if heading:
            current = heading.group(1)
            sections[current] = []
        elif line.startswith("## "):
            current = None
        elif current is not None:
            cell = re.match(r"\| `([^`]+)` \|", line)
            if cell:
                sections[current].append(cell.group(1))
    return sections


def _matches(columns: list[str], names: list[str]) -> bool:
    """`columns` are `names` in order, `x_<n>` standing for x_1, x_2, ..."""
    patterns = [re.escape(n).replace("<n>", r"\d+") for n in names]
    it = iter(columns)
    col = next(it, None)
    for name, pattern in zip(names, patterns, strict=True):
        if col is None or not re.fullmatch(pattern, col):
            return False
        col = next(it, None)
        while "<n>" in name and col is not None and re.fullmatch(pattern, col):
            col = next(it, None)
    return col is None


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    assert main(["simulate", *RUN, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def network():
    return build_scenario(ScenarioConfig(name="fleetpy-example", demand="example_100")).network


def test_every_output_file_has_the_documented_columns(run_folder: Path) -> None:
    doc = documented()
    files = sorted(p.name for p in run_folder.iterdir())
    assert files == sorted(name for name in doc if "." in name and name != "zone_geo.csv")
    kpis = json.loads((run_folder / "kpis.json").read_text())
    assert sorted(kpis) == sorted(doc["kpis.json"])
    run = json.loads((run_folder / "run.json").read_text())
    assert sorted(run) == sorted(doc["run.json"])
    assert run["command"] == "simulate" and run["arguments"]["fleet"] == 5 and run["wall_s"] > 0
    for name in ("events.parquet", "requests.parquet", "vehicles.parquet"):
        columns = list(pd.read_parquet(run_folder / name).columns)
        assert columns == doc[name], name
    for name in ("fleet_states.csv", "zones.csv"):
        columns = list(pd.read_csv(run_folder / name).columns)
        assert _matches(columns, doc[name]), (name, columns)
    geo = json.loads((run_folder / "zones.geojson").read_text())
    assert geo["type"] == "FeatureCollection" and geo["features"]
    for feature in geo["features"]:
        assert feature["type"] == "Feature"
        assert list(feature["properties"]) == doc["zones.geojson"]
        shape = shapely.geometry.shape(feature["geometry"])
        assert shape.is_valid and not shape.is_empty
        lon, lat = feature["properties"]["centroid_lon"], feature["properties"]["centroid_lat"]
        assert shape.buffer(1e-9).contains(shapely.geometry.Point(lon, lat))


def test_outputs_agree_with_the_kpis_and_name_external_nodes(run_folder: Path, network) -> None:
    kpis = json.loads((run_folder / "kpis.json").read_text())
    requests = pd.read_parquet(run_folder / "requests.parquet")
    vehicles = pd.read_parquet(run_folder / "vehicles.parquet")
    zones = json.loads((run_folder / "zones.geojson").read_text())["features"]
    assert len(requests) == kpis["requests"]
    assert (requests["status"] == "served").sum() == kpis["served"]
    served = requests[requests["status"] == "served"]
    assert served["wait_s"].mean() == pytest.approx(kpis["mean_wait_s"])
    assert served["rel_detour"].mean() == pytest.approx(kpis["mean_rel_detour"])
    assert len(vehicles) == kpis["fleet"]
    assert vehicles["km"].sum() == pytest.approx(kpis["vkm"])
    assert vehicles["vrh_h"].mean() == pytest.approx(kpis["vrh_per_vehicle_h"])
    assert sum(f["properties"]["requests"] for f in zones) == kpis["requests"]

    external = set(network.external_ids.tolist())
    events = pd.read_parquet(run_folder / "events.parquet")
    nodes = pd.concat([events[c].dropna() for c in NODE_COLUMNS]).astype(int)
    assert set(nodes) <= external
    dense = np.array([network.node_of_external(int(x)) for x in nodes])
    assert (dense != nodes.to_numpy()).any()  # this network's ids are not 0..n-1
    # The two files name the same nodes: a request's origin, where it was picked up.
    by_id = requests.set_index("request_id")
    asked = events[events["kind"] == "request"].set_index("request_id")
    for end in ("origin", "destination"):
        assert asked[end].astype(int).to_dict() == by_id[end].to_dict()
    picked = events[events["kind"] == "picked_up"].set_index("request_id")
    assert len(picked)
    assert picked["node"].astype(int).to_dict() == by_id.loc[picked.index, "origin"].to_dict()
    start = events[(events["kind"] == "vehicle_state") & (events["time_s"] == 0)]
    assert start["node"].astype(int).tolist() == vehicles["start_node"].tolist()
    for end in ("origin", "destination"):
        index = [network.node_of_external(int(x)) for x in requests[end]]
        np.testing.assert_allclose(requests[f"{end}_lat"], network.lat[index])
        np.testing.assert_allclose(requests[f"{end}_lon"], network.lon[index])
    centroid = pd.read_csv(run_folder / "zones.csv")["centroid_node"]
    assert set(centroid[centroid >= 0]) <= external


def test_kpi_table_labels_the_run_fields(run_folder: Path) -> None:
    kpis = json.loads((run_folder / "kpis.json").read_text())
    first = format_kpi_table(kpis).splitlines()[0]
    assert first.split(None, 1)[1].strip() == (
        "scenario fleetpy-example, fleet 5, seed 0, repositioning none"
    )


def test_report_of_a_run_folder_writes_only_to_out(
    run_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = sorted((p.name, p.stat().st_mtime_ns) for p in run_folder.iterdir())
    out = tmp_path / "report"
    assert main(["report", str(run_folder), "--out", str(out)]) == 0
    assert sorted((p.name, p.stat().st_mtime_ns) for p in run_folder.iterdir()) == before
    assert sorted(p.name for p in out.iterdir()) == [
        "fleet_states.png",
        "results.csv",
        "results.md",
        "waits.png",
    ]
    row = pd.read_csv(out / "results.csv")
    kpis = json.loads((run_folder / "kpis.json").read_text())
    assert len(row) == 1 and row["served"].iloc[0] == kpis["served"]
    capsys.readouterr()

    with pytest.raises(SystemExit) as stop:
        main(["report", str(run_folder)])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [
        f"ridepool report: error: give --out DIR for the tables and figures, or --in-place to "
        f"write into {run_folder} (see `ridepool report --help`)"
    ]
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        main(["report", str(tmp_path / "empty"), "--out", str(out)])
    assert "neither a run folder" in capsys.readouterr().err


def test_report_and_view_point_a_seeds_folder_to_its_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A folder of `simulate --seeds` is not a run: `report` and `view` say which folders in it
    are, and a folder that does not exist is said to be missing (not 'neither a run...')."""
    from services.run_folders import not_a_run
    from simulator_client.view.server import read_run

    seeds = tmp_path / "seeds"
    for s in (0, 1, 10, 2):
        (seeds / f"seed_{s}").mkdir(parents=True)
        (seeds / f"seed_{s}" / "kpis.json").write_text("{}")
    (seeds / "seeds.json").write_text("{}")
    why = not_a_run(seeds)
    assert why is not None and "4 runs of `simulate --seeds` (seed_0 ... seed_10" in why
    assert why.endswith(f"give one of them, e.g. {seeds / 'seed_0'}")
    assert not_a_run(seeds / "seed_1") is None and not_a_run(tmp_path) is None
    with pytest.raises(SystemExit) as stop:
        main(["report", str(seeds), "--out", str(tmp_path / "rep")])
    assert stop.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "runs of `simulate --seeds`" in err[0], err
    with pytest.raises(FileNotFoundError, match="runs of `simulate --seeds`"):
        read_run(seeds)
    with pytest.raises(SystemExit):
        main(["report", str(tmp_path / "nope"), "--out", str(tmp_path / "rep")])
    assert f"{tmp_path / 'nope'}: no such folder" in capsys.readouterr().err
