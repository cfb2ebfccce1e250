"""`ridepool view RUN_DIR`: the fleet map on a finished run's outputs, with a time slider.

It reads the run folder `ridepool simulate` / `ridepool replay` write (kpis.json for the
scenario, slice and fleet; events.parquet; fleet_states.csv for the time grid; zones.csv),
builds the run's scenario again (from the cache: seconds) for the coordinates and the zones, and
serves the dispatcher's map page in its `view` mode on 127.0.0.1: the page asks `/view/frame?t=`
for the fleet at the slider's time (`simulator_client.view.frames`).

Node ids: the output files name nodes by the network's dense index today, and by its external
id later; `NodeIds` decides once per run which (the run's own statement if kpis.json has
`node_ids`, else the zones' centroids of zones.csv compared with the scenario's, else whichever
reading every id in the file allows) and maps every node column in one place.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from services.json_file import read_json

if TYPE_CHECKING:  # pandas is imported where the run's files are read (not for `--help`)
    import pandas as pd

    from services.network.core import RoadNetwork

NODE_COLUMNS = ("node", "from_node", "to_node", "target_node", "origin", "destination")
DEFAULT_PORT = 8765


def stderr_line(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


@dataclass(frozen=True)
class NodeIds:
    """How a run's files name nodes: "dense" (the network's index) or "external" (its ids)."""

    kind: str
    network: RoadNetwork

    @staticmethod
    def decide(
        network: RoadNetwork,
        ids: np.ndarray,
        *,
        declared: str | None = None,
        centroids: np.ndarray | None = None,
        expected_centroids: np.ndarray | None = None,
    ) -> NodeIds:
        """The reading of `ids` (every node id in the files); ValueError if none fits."""
        if declared is not None:
            if declared not in ("dense", "external"):
                raise ValueError(f"kpis.json node_ids={declared!r}: expected dense or external")
            return NodeIds(declared, network)
        n, ext = network.node_count, network.external_ids
        if centroids is not None and expected_centroids is not None and len(centroids):
            c, want = np.asarray(centroids), np.asarray(expected_centroids)
            if c.shape == want.shape and np.array_equal(c, want):
                return NodeIds("dense", network)
            if c.shape == want.shape and np.array_equal(c, ext[want]):
                return NodeIds("external", network)
        ids = np.unique(np.asarray(ids, dtype=np.int64))
        dense_ok = bool(ids.size == 0 or (ids.min() >= 0 and ids.max() < n))
        external_ok = bool(np.isin(ids, ext).all())
        if dense_ok:
            return NodeIds("dense", network)  # today's format, and the reading when both fit
        if external_ok:
            return NodeIds("external", network)
        bad = next(int(x) for x in ids if not (0 <= x < n) and x not in set(ext.tolist()))
        raise ValueError(
            f"node {bad} in the run's files is neither a node index nor a node id of network "
            f"{network.name!r}: is --scenario the run's?"
        )

    def dense(self, ids: np.ndarray) -> np.ndarray:
        ids = np.asarray(ids, dtype=np.int64)
        if self.kind == "dense":
            return ids
        return np.array([self.network.node_of_external(int(x)) for x in ids], dtype=np.int64)

    def dense_frame(self, frame: pd.DataFrame) -> pd.DataFrame:
        """`frame` with every node column as dense indices (nulls stay null)."""
        import pandas as pd

        out = frame.copy()
        for col in NODE_COLUMNS:
            if col not in out:
                continue
            values = out[col]
            mask = values.notna().to_numpy()
            if mask.any():
                mapped = self.dense(values[mask].to_numpy(dtype=np.int64))
                new = pd.array([None] * len(values), dtype="Int64")
                new[mask] = mapped
                out[col] = new
        return out


@dataclass(frozen=True)
class RunFiles:
    kpis: dict[str, Any]
    events: pd.DataFrame
    fleet_states: pd.DataFrame | None
    zones: pd.DataFrame | None


def read_run(run_dir: Path) -> RunFiles:
    from services.run_folders import not_a_run, seed_runs

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run folder")
    if not (run_dir / "kpis.json").is_file() and seed_runs(run_dir):
        raise FileNotFoundError(not_a_run(run_dir))
    for name in ("kpis.json", "events.parquet"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(
                f"{run_dir / name}: missing (ridepool simulate / replay --out writes it)"
            )
    kpis = read_json(run_dir / "kpis.json")
    import pandas as pd

    events = pd.read_parquet(run_dir / "events.parquet")
    states = run_dir / "fleet_states.csv"
    zones = run_dir / "zones.csv"
    return RunFiles(
        kpis=kpis,
        events=events,
        fleet_states=pd.read_csv(states) if states.is_file() else None,
        zones=pd.read_csv(zones) if zones.is_file() else None,
    )


def node_ids_of(run: RunFiles, network: RoadNetwork, zoning: Any) -> NodeIds:
    columns = [run.events[c].dropna().to_numpy(dtype=np.int64) for c in NODE_COLUMNS]
    ids = np.concatenate(columns) if columns else np.zeros(0, dtype=np.int64)
    centroids = None
    if run.zones is not None and "centroid_node" in run.zones:
        c = run.zones["centroid_node"].to_numpy(dtype=np.int64)
        centroids = c[c >= 0]  # the row of nodes in no zone has -1
    return NodeIds.decide(
        network,
        ids,
        declared=run.kpis.get("node_ids"),
        centroids=centroids,
        expected_centroids=np.asarray(zoning.centroids),
    )


def create_view_app(run_dir: Path, scenario: Any) -> Any:
    """The view's FastAPI app: the page, the base layer and the run's frames."""
    from fastapi import FastAPI, HTTPException, Query
    from fastapi.responses import HTMLResponse, RedirectResponse

    from dispatcher.api.geojson import NetworkGeo
    from dispatcher.api.routes_stream import page_html
    from simulator_client.view.frames import RunFrames

    run = read_run(run_dir)
    net, zoning = scenario.network, scenario.zoning
    ids = node_ids_of(run, net, zoning)
    kpis = run.kpis
    start_s = float(kpis.get("start_s", run.events["time_s"].min()))
    final_s = float(kpis.get("final_s", run.events["time_s"].max()))
    frames = RunFrames(
        ids.dense_frame(run.events),
        net,
        zoning.zone_of_node,
        capacity_seats=int(
            kpis.get("params", {}).get("capacity_seats", scenario.params.capacity_seats)
        ),
        start_s=start_s,
        final_s=final_s,
        repositioning_interval_s=float(kpis.get("repositioning_interval_s", 900.0)),
    )
    if run.fleet_states is not None and len(run.fleet_states):
        times = [float(t) for t in run.fleet_states["time_s"]]
    else:
        times = frames.times_s()
    step_s = times[1] - times[0] if len(times) > 1 else 60.0

    from dispatcher.api.errors import install_error_handlers

    app = FastAPI(title="ridepool view", description=f"The fleet map of the run in {run_dir}.")
    install_error_handlers(app)  # a malformed query answers as the dispatcher's: field=value: why

    @app.get("/", include_in_schema=False)
    def root() -> RedirectResponse:
        return RedirectResponse("/map")

    @app.get("/map", response_class=HTMLResponse)
    def page() -> HTMLResponse:
        return HTMLResponse(page_html({"mode": "view", "run": str(run_dir)}))

    geo = NetworkGeo(net, zoning)

    @app.get("/view/network")
    def network() -> dict[str, Any]:
        return {"name": net.name, "bbox": geo.bbox(), "node_count": net.node_count}

    @app.get("/view/network/edges")
    def edges() -> dict[str, Any]:
        return geo.edges()

    @app.get("/view/zones")
    def zones() -> dict[str, Any]:
        return geo.zones()

    @app.get("/view/timeline")
    def timeline() -> dict[str, Any]:
        return {"times_s": times, "step_s": step_s, "start_s": times[0], "end_s": times[-1]}

    @app.get("/view/frame")
    def frame(t: float = Query(..., description="simulation time, s")) -> dict[str, Any]:
        if not times[0] <= t <= times[-1]:
            raise HTTPException(422, f"t={t}: outside the run's {times[0]} .. {times[-1]} s")
        return frames.frame(t)

    app.state.frames, app.state.node_ids = frames, ids
    return app


# -- the command -------------------------------------------------------------------------------


SCENARIO_OPTIONS = {
    "trips": None,
    "graphml": None,
    "demand": "example_400",
    "date": None,
    "all_dates": False,
    "subsample": None,
    "time_factor": None,
    "routing": "auto",
}
"""The scenario options a run's run.json records, with the view's defaults: an option left at
its default takes the run's value, so the view rebuilds the run's own scenario."""


def take_run_options(args: argparse.Namespace, run_dir: Path) -> list[str]:
    """Set the scenario options not given to the run's (run.json; a relative path is taken
    from the folder the run was made in); one line per option taken, to say so."""
    record_path = run_dir / "run.json"
    if not record_path.is_file():
        return []
    record = read_json(record_path)
    made = record.get("arguments") or {}
    cwd = record.get("cwd")
    said = []
    for key, default in SCENARIO_OPTIONS.items():
        value = made.get(key, default)
        if getattr(args, key, default) != default or value == default:
            continue  # given here, or the run's is the default too
        option = "--" + key.replace("_", "-")
        if key in ("trips", "graphml"):
            path = Path(str(value))
            if not path.is_absolute() and cwd is not None:
                path = Path(cwd) / path
            if not path.is_file():
                raise ValueError(
                    f"{record_path}: the run was made with {option} {value}, which is not at "
                    f"{path}; give {option}"
                )
            value = path
        setattr(args, key, value)
        said.append(f"view: {option} {value} (the run's, from run.json)")
    return said


def add_view_parser(sub: Any) -> None:
    from services.cli_options import add_scenario_options, tcp_port_or_any

    p = sub.add_parser(
        "view",
        help="watch a finished run on the fleet map (time slider, play/pause)",
        description="Serve the fleet map on a finished run's outputs (kpis.json, "
        "events.parquet, fleet_states.csv, zones.csv) on 127.0.0.1 and print its URL. "
        "The scenario and seed default to the run's (kpis.json), the other scenario options "
        "(--trips, --graphml, --date, ...) to the run's (run.json).",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a --out folder of a run")
    add_scenario_options(p, of_a_run=True)  # --scenario, --seed: the run's own, from kpis.json
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="loopback address to serve on (default 127.0.0.1; the view has no tokens)",
    )
    p.add_argument(
        "--port",
        type=tcp_port_or_any,
        default=DEFAULT_PORT,
        help=f"TCP port, 0 to 65535 (default {DEFAULT_PORT}; 0: any free one)",
    )
    p.set_defaults(func=cmd_view)


def is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def cmd_view(args: argparse.Namespace) -> int:
    import socket

    import uvicorn

    from services.cli_options import scenario_config
    from services.scenario_build import build_scenario

    if not is_loopback(args.host):
        raise ValueError(
            f"--host {args.host}: the view serves without tokens, so only on a loopback "
            "address (127.0.0.1, ::1, localhost)"
        )
    run = read_run(args.run_dir)
    args.scenario = args.scenario or run.kpis.get("scenario", "chicago")
    args.seed = run.kpis.get("seed", 0) if args.seed is None else args.seed
    for line in take_run_options(args, Path(args.run_dir)):
        stderr_line(line)
    scenario = build_scenario(scenario_config(args), progress=stderr_line)
    app = create_view_app(args.run_dir, scenario)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((args.host, args.port))
    except OSError as exc:
        raise ValueError(f"--port {args.port}: cannot listen on {args.host} ({exc})") from None
    host, port = sock.getsockname()[:2]
    print(f"ridepool view: http://{host}:{port}/map  (Ctrl-C stops)", flush=True)  # noqa: T201
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
    server.run(sockets=[sock])
    return 0
