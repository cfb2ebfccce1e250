"""`ridepool view`: a finished run on the fleet map, read tolerantly, moved by its slider.

The run is an embedded run of the tiny map scenario (with a repositioner), written as
`ridepool simulate` writes it; the page runs in headless Chromium (Debian's package).
"""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pandas as pd
import pytest
from map_harness import ServedApp, chromium, map_scenario, next_zone_orders
from playwright.sync_api import Browser

from dispatcher.types import AssignmentConfig
from simulator_client.cli.main import main
from simulator_client.run.embedded import run_embedded
from simulator_client.run.kpis import write_outputs
from simulator_client.view.server import NODE_COLUMNS, NodeIds, create_view_app

END_S = 900.0
FLEET = 4


@pytest.fixture(scope="module")
def sc():
    return map_scenario(trips=20)


@pytest.fixture(scope="module")
def run_dir(sc, tmp_path_factory: pytest.TempPathFactory) -> Path:
    result = run_embedded(
        sc, fleet_size=FLEET, repositioner=next_zone_orders(sc), forecast=None,
        assignment_config=AssignmentConfig(), start_s=0.0, end_s=END_S, seed=1,
        repositioning_interval_s=300.0, progress=False,
    )  # fmt: skip
    out = tmp_path_factory.mktemp("run")
    write_outputs(result, out)
    return out


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with chromium() as b:
        yield b


def occupied(row: pd.Series) -> int:
    return int(sum(v for k, v in row.items() if str(k).startswith("occupied_")))


def test_the_slider_moves_the_vehicles(browser: Browser, sc, run_dir: Path, tmp_path) -> None:
    states = pd.read_csv(run_dir / "fleet_states.csv")
    served = ServedApp(create_view_app(run_dir, sc)).start()
    try:
        page = browser.new_page(viewport={"width": 1000, "height": 700})
        page.goto(f"{served.url}/map")
        page.wait_for_function("window.fleetMap && fleetMap.messages() > 0")
        assert page.is_visible("#slider") and page.is_visible("#play")
        assert page.evaluate("fleetMap.clock().now_s") == 0.0
        before = {
            v["vehicle_id"]: (v["lon"], v["lat"]) for v in page.evaluate("fleetMap.vehicles()")
        }
        assert sorted(before) == list(range(FLEET))

        t = 480.0  # the slider, as a user drags it: its value and an input event
        page.eval_on_selector(
            "#slider", f"s => {{ s.value = '{t}'; s.dispatchEvent(new Event('input')); }}"
        )
        page.wait_for_function(f"fleetMap.clock().now_s === {t}")
        page.screenshot(path=str(tmp_path / "view_480s.png"))
        after = {
            v["vehicle_id"]: (v["lon"], v["lat"]) for v in page.evaluate("fleetMap.vehicles()")
        }
        assert any(after[v] != before[v] for v in before), "no vehicle moved"
        frame = httpx.get(f"{served.url}/view/frame", params={"t": t}).json()
        assert after == {v["vehicle_id"]: (v["lon"], v["lat"]) for v in frame["vehicles"]}
        # the counts per state are those of fleet_states.csv at that minute
        row = states.loc[states["time_s"] == t].iloc[0]
        want = {s: int(row[s]) for s in ("idle", "to_pickup", "repositioning")}
        want["occupied"] = occupied(row)
        assert page.evaluate("fleetMap.counts()") == want
        assert page.evaluate("fleetMap.panel().counts") == want
        # the first tick's repositioning moves draw arrows (ticks every 300 s, orders at 0 s)
        page.eval_on_selector(
            "#slider", "s => { s.value = '60'; s.dispatchEvent(new Event('input')); }"
        )
        page.wait_for_function("fleetMap.clock().now_s === 60")
        assert page.evaluate("fleetMap.arrows().length") > 0

        page.click("#play")  # play runs the clock on
        page.wait_for_function("fleetMap.clock().now_s > 60")
        page.click("#play")  # pause
        assert page.text_content("#play") == "play"
    finally:
        served.stop()


def test_frames_are_the_same_with_dense_node_ids(sc, run_dir: Path, tmp_path: Path) -> None:
    """Run folders hold external node ids; older ones dense indices: the view reads either."""
    dense_of = sc.network.node_of_external
    moved = tmp_path / "dense"
    moved.mkdir()
    events = pd.read_parquet(run_dir / "events.parquet")
    for col in NODE_COLUMNS:
        mask = events[col].notna()
        events.loc[mask, col] = [dense_of(int(x)) for x in events.loc[mask, col]]
    events.to_parquet(moved / "events.parquet", index=False)
    zones = pd.read_csv(run_dir / "zones.csv")
    zones["centroid_node"] = [dense_of(int(c)) if c >= 0 else -1 for c in zones["centroid_node"]]
    zones.to_csv(moved / "zones.csv", index=False)
    for name in ("kpis.json", "fleet_states.csv"):
        (moved / name).write_bytes((run_dir / name).read_bytes())

    ext_app, dense_app = create_view_app(run_dir, sc), create_view_app(moved, sc)
    assert ext_app.state.node_ids.kind == "external"
    assert dense_app.state.node_ids.kind == "dense"
    for t in (0.0, 240.0, 480.0, 900.0):
        assert dense_app.state.frames.frame(t) == ext_app.state.frames.frame(t)


def test_node_ids_decided_from_the_ids_alone() -> None:
    net = map_scenario().network  # external ids 100 .. 111
    assert NodeIds.decide(net, np.array([0, 5, 11])).kind == "dense"
    assert NodeIds.decide(net, np.array([100, 111])).kind == "external"
    assert NodeIds.decide(net, np.array([100]), declared="dense").kind == "dense"
    with pytest.raises(ValueError, match="node 50 in the run's files is neither"):
        NodeIds.decide(net, np.array([3, 50]))


def test_view_command_errors(tmp_path: Path, capsys) -> None:
    assert main(["view", str(tmp_path / "nope")]) == 2
    assert capsys.readouterr().err.strip().endswith("no such run folder")
    assert main(["view", str(tmp_path)]) == 2
    assert "kpis.json: missing" in capsys.readouterr().err
    assert main(["view", str(tmp_path), "--host", "0.0.0.0"]) == 2
    assert "only on a loopback address" in capsys.readouterr().err


def test_ridepool_view_serves_a_simulated_run(tmp_path: Path) -> None:
    """The command end to end: `ridepool simulate`, then `ridepool view` prints its URL."""
    out = tmp_path / "run"
    argv = ["--scenario", "fleetpy-example", "--demand", "example_100"]
    sim = [*argv, "--fleet", "5", "--end", "0h30m", "--out", str(out), "--no-progress"]
    assert main(["simulate", *sim]) == 0
    view = subprocess.Popen(
        [sys.executable, "-m", "simulator_client.cli", "view", str(out), "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        assert view.stdout is not None
        line = view.stdout.readline()  # the scenario load first; ends if the command fails
        match = re.match(r"ridepool view: (http://127\.0\.0\.1:\d+)/map", line)
        assert match, line
        url = match.group(1)
        timeline = httpx.get(f"{url}/view/timeline", timeout=30).json()
        states = pd.read_csv(out / "fleet_states.csv")
        assert timeline["times_s"] == [float(t) for t in states["time_s"]]
        frame = httpx.get(f"{url}/view/frame", params={"t": 600}, timeout=30).json()
        assert len(frame["vehicles"]) == 5 and frame["now_s"] == 600.0
        bad = httpx.get(f"{url}/view/frame", params={"t": -5}, timeout=30)
        assert bad.status_code == 422 and "t=-5.0: outside the run's" in bad.json()["detail"]
        typo = httpx.get(f"{url}/view/frame", params={"t": "abc"}, timeout=30)
        assert typo.status_code == 422 and typo.json()["detail"].startswith('t="abc": '), typo.text
        assert "window.fleetMap" in httpx.get(f"{url}/map", timeout=30).text
    finally:
        view.terminate()
        view.wait(timeout=15)
        if view.stdout is not None:
            view.stdout.close()


def test_the_view_takes_the_runs_scenario_options_from_run_json(tmp_path) -> None:
    import json

    import pytest

    from simulator_client.cli.main import build_parser
    from simulator_client.view.server import take_run_options

    made_in = tmp_path / "work"
    made_in.mkdir()
    (made_in / "base.csv").write_text("x\n")
    run = tmp_path / "run"
    run.mkdir()
    arguments = {"trips": "base.csv", "date": "2022-05-16", "routing": "auto", "seed": 3}
    record = {"cwd": str(made_in), "arguments": arguments}
    (run / "run.json").write_text(json.dumps(record))
    args = build_parser().parse_args(["view", str(run)])
    said = take_run_options(args, run)
    assert args.trips == made_in / "base.csv" and args.date == "2022-05-16"
    assert said == [
        f"view: --trips {made_in / 'base.csv'} (the run's, from run.json)",
        "view: --date 2022-05-16 (the run's, from run.json)",
    ]
    mine = tmp_path / "mine.csv"
    mine.write_text("x\n")
    args = build_parser().parse_args(["view", str(run), "--trips", str(mine)])
    take_run_options(args, run)
    assert args.trips == mine  # given: kept
    (made_in / "base.csv").unlink()
    args = build_parser().parse_args(["view", str(run)])
    with pytest.raises(ValueError, match=r"made with --trips base.csv, which is not at"):
        take_run_options(args, run)
