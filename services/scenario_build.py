"""Building the named scenarios: `chicago` (taxi day on the clipped TNTP network) and
`fleetpy-example` (FleetPy's example network, demand and zones)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from services.data_paths import data_dir
from services.domain import Request, ServiceParams
from services.ids import NodeId, RequestId
from services.network.core import RoadNetwork, parse_routing
from services.scenario import Scenario

if TYPE_CHECKING:
    from services.trips import DropReport, TripTable
    from services.zones import Zoning

# The loaders (trips, networks, zones) are imported in the functions that use them: the command
# line takes this module's names (SCENARIOS, ScenarioConfig) for its options and `--help`, and a
# FleetPy run needs neither the Chicago trip parser nor the zone builder.

SCENARIOS = ("chicago", "fleetpy-example")
DEFAULT_TRIPS = "taxi_trips_2022-05-16.csv"
FLEETPY_DEMANDS = ("example_100", "example_200", "example_400", "example_x3_1200")

Progress = Callable[[str], None]


@dataclass(frozen=True)
class ScenarioConfig:
    name: str = "chicago"
    trips: Path | None = None
    """Chicago: a Data Portal trips export (default: the taxi day 2022-05-16)."""
    demand: str = "example_400"
    """fleetpy-example: a bundled demand's name (`FLEETPY_DEMANDS`) or the path of a FleetPy
    demand CSV (`rq_time,start,end,request_id`)."""
    graphml: Path | None = None
    """Chicago: an osmnx GraphML street graph to use instead of the TNTP network."""
    date: str | None = None
    """Keep only trips starting on this date (YYYY-MM-DD); default: the file must hold one date."""
    all_dates: bool = False
    """Chicago: stack the trips of a file of several dates on one day (by time of day)."""
    subsample: float | None = None
    seed: int = 0
    time_factor: float | None = None
    """Override the calibration factor (default: calibrated from the trips' reported times)."""
    params: ServiceParams = ServiceParams()
    routing: str = "auto"
    """Travel-time lookup: "dense" tables, "on-demand" rows, "auto" by node count."""

    def __post_init__(self) -> None:
        parse_routing(self.routing)
        if self.name not in SCENARIOS:
            raise ValueError(f"scenario {self.name!r} is unknown; choose one of {list(SCENARIOS)}")
        if self.name == "fleetpy-example" and self.demand not in FLEETPY_DEMANDS:
            if not Path(self.demand).is_file():
                raise ValueError(
                    f"demand {self.demand!r} is neither a bundled demand {list(FLEETPY_DEMANDS)} "
                    "nor a FleetPy demand CSV file"
                )
        if self.time_factor is not None and not self.time_factor > 0:
            raise ValueError(f"time factor {self.time_factor} must be positive")
        if self.date is not None and self.all_dates:
            raise ValueError("--date and --all-dates exclude each other")
        if self.subsample is not None and not 0 < self.subsample <= 1:
            raise ValueError(f"subsample {self.subsample} must be in (0, 1]")


def build_scenario(config: ScenarioConfig, *, progress: Progress | None = None) -> Scenario:
    say = progress or (lambda _msg: None)
    if config.name == "fleetpy-example":
        return _build_fleetpy(config, say)
    return _build_chicago(config, say)


def _build_chicago(config: ScenarioConfig, say: Progress) -> Scenario:
    from services.calibration import calibration_factor
    from services.network.graphml import load_graphml
    from services.network.tntp import load_tntp_chicago
    from services.trips import load_trips
    from services.zones import build_zones

    chicago = data_dir() / "chicago"
    if config.graphml is not None:
        say(f"loading street graph {config.graphml}")
        network = load_graphml(config.graphml, routing=config.routing)
    else:
        say("loading the TNTP road network (all-pairs tables)")
        tntp = chicago / "network_tntp"
        network = load_tntp_chicago(
            tntp / "ChicagoRegional_net.tntp",
            tntp / "ChicagoRegional_node_wgs84.csv",
            chicago / "city_boundary.geojson",
            routing=config.routing,
        )
    trips_path = Path(config.trips) if config.trips else chicago / DEFAULT_TRIPS
    say(f"loading trips {trips_path.name}")
    trips, report = load_trips(
        trips_path,
        network,
        date=config.date,
        all_dates=config.all_dates,
        subsample=config.subsample,
        seed=config.seed,
    )
    factor = config.time_factor
    calibrated = factor is None
    if factor is None:
        factor = calibration_factor(trips, network)
    network = network.with_time_factor(factor)
    say(f"building zones (max wait {config.params.max_wait_s:.0f} s, factor {factor:.3f})")
    zoning = build_zones(network, max_wait_s=config.params.max_wait_s)
    return _assemble(
        config,
        network,
        zoning,
        trips,
        report,
        source=str(trips_path.name),
        factor=factor,
        calibrated=calibrated,
    )


def _build_fleetpy(config: ScenarioConfig, say: Progress) -> Scenario:
    from services.network.fleetpy import load_fleetpy_network
    from services.trips_fleetpy import load_fleetpy_demand
    from services.zones_fleetpy import read_fleetpy_zones

    root = data_dir() / "fleetpy_example"
    say("loading the FleetPy example network")
    network = load_fleetpy_network(root / "network", routing=config.routing)
    factor = config.time_factor or 1.0
    network = network.with_time_factor(factor)
    demand_path = (
        root / "demand" / f"{config.demand}.csv"
        if config.demand in FLEETPY_DEMANDS
        else Path(config.demand)
    )
    trips, report = load_fleetpy_demand(demand_path, network)
    zoning = read_fleetpy_zones(root / "zones" / "node_zone_info.csv", network)
    return _assemble(
        config,
        network,
        zoning,
        trips,
        report,
        source=demand_path.name,
        factor=factor,
        calibrated=False,
    )


def make_requests(
    trips: TripTable, network: RoadNetwork, params: ServiceParams
) -> tuple[Request, ...]:
    """Requests in (time, source line) order with ids 0..n-1 and direct times on `network`."""
    n = network.node_count
    tt, dist = network.tt_flat, network.dist_flat
    out = []
    for k in range(len(trips)):
        if k % 64 == 0:  # on-demand routing: the origins' rows, 64 trips at a time
            network.ensure_rows(trips.origin[k : k + 64])
        o, d = int(trips.origin[k]), int(trips.destination[k])
        out.append(
            Request.create(
                RequestId(k),
                float(trips.time_s[k]),
                NodeId(o),
                NodeId(d),
                direct_time_s=tt[o * n + d],
                direct_distance_m=dist[o * n + d],
                params=params,
            )
        )
    return tuple(out)


def _assemble(
    config: ScenarioConfig,
    network: RoadNetwork,
    zoning: Zoning,
    trips: TripTable,
    report: DropReport,
    *,
    source: str,
    factor: float,
    calibrated: bool,
) -> Scenario:
    requests = make_requests(trips, network, config.params)
    times = np.array([r.time_s for r in requests])
    hours = np.bincount((times // 3600).astype(int), minlength=24) if len(times) else np.zeros(24)
    summary: dict[str, Any] = {
        "scenario": config.name,
        "source": source,
        "nodes": network.node_count,
        "edges": network.edge_count,
        "routing": network.routing,
        "access_nodes": int(network.access.sum()),
        "zones": zoning.zone_count,
        "zones_optimal": bool(getattr(zoning, "optimal", True)),
        "zones_given": getattr(zoning, "solver", "") == "file",
        "requests": len(requests),
        "requests_per_hour": [int(x) for x in hours],
        "first_request_s": float(times.min()) if len(times) else None,
        "last_request_s": float(times.max()) if len(times) else None,
        "calibration_factor": round(float(factor), 6),
        "calibrated": calibrated,
        "rows_read": report.read,
        "dropped": dict(sorted(report.dropped.items())),
        "malformed_examples": [
            {"line": e.line, "reason": e.reason, "message": e.message} for e in report.examples
        ],
        "seed": config.seed,
        "subsample": config.subsample,
        "date": config.date,
        "all_dates": config.all_dates,
    }
    return Scenario(
        name=config.name,
        network=network,
        zoning=zoning,
        requests=requests,
        params=config.params,
        summary=summary,
    )


def with_params(config: ScenarioConfig, **changes: Any) -> ScenarioConfig:
    return replace(config, params=replace(config.params, **changes))
