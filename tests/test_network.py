"""Network tables and loaders on tiny hand-built graphs (plus one slow test on real Chicago)."""

from __future__ import annotations

import json
import re
from itertools import pairwise
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from services.network import (
    NetworkArrays,
    RoadNetwork,
    build_network,
    load_fleetpy_network,
    load_graphml,
    load_tntp_chicago,
)
from services.network import tables as tables_module
from services.network.fleetpy import utm_to_lonlat
from services.network.graphml import parse_maxspeed_kph
from services.network.tables import all_pairs_tables, routable_part
from services.network.tntp import TntpLinks, link_time_s, read_tntp_links

REPO = Path(__file__).resolve().parents[1]


def arrays_of(n: int, edges: list[tuple[int, int, float, float]], **extra) -> NetworkArrays:
    """NetworkArrays from (from, to, time_s, length_m) rows; node i has external id 100 + i."""
    e = np.array(edges, dtype=np.float64).reshape(-1, 4)
    return NetworkArrays(
        external_ids=np.arange(n) + 100,
        lon=np.zeros(n),
        lat=np.zeros(n),
        edge_from=e[:, 0].astype(int),
        edge_to=e[:, 1].astype(int),
        edge_time_s=e[:, 2],
        edge_length_m=e[:, 3],
        access=np.ones(n, dtype=bool),
        **extra,
    )


# Fastest 0 -> 4 is 0-2-3-4 (15 s, 900 m); the shortest is 0-1-4 (20 s, 200 m).
FIVE = [
    (0, 1, 10, 100),
    (1, 4, 10, 100),
    (0, 2, 5, 300),
    (2, 3, 5, 300),
    (3, 4, 5, 300),
    (4, 0, 30, 1000),
]


def edge_times(net: RoadNetwork) -> dict[tuple[int, int], float]:
    ends = zip(net.edge_from.tolist(), net.edge_to.tolist(), strict=True)
    return dict(zip(ends, net.edge_time_s.tolist(), strict=True))


def five_node() -> RoadNetwork:
    return build_network(arrays_of(5, FIVE), use_cache=False)


def test_fastest_path_is_not_the_shortest() -> None:
    net = five_node()
    assert net.time_s[0, 4] == 15
    assert net.distance_m[0, 4] == 900
    assert net.path(0, 4) == [0, 2, 3, 4]
    assert net.time_s[4, 1] == 40
    assert net.distance_m[4, 1] == 1100
    assert net.path(4, 1) == [4, 0, 1]
    assert net.path(3, 3) == [3]
    assert net.time_s[3, 3] == 0 and net.distance_m[3, 3] == 0 and net.predecessor[3, 3] == -1
    assert net.raw_time_s.dtype == np.float32 and net.distance_m.dtype == np.float32
    assert net.predecessor.dtype == np.int32


def test_intermediate_nodes_are_reached_at_their_table_time() -> None:
    net = five_node()
    edge_time = edge_times(net)
    for a in range(5):
        for b in range(5):
            path = net.path(a, b)
            elapsed = np.cumsum([0.0] + [edge_time[x, y] for x, y in pairwise(path)])
            assert [net.travel_time_s(a, x) for x in path] == list(elapsed)


def test_time_factor_scales_times_not_distances() -> None:
    net = five_node().with_time_factor(2.0)
    assert net.time_s[0, 4] == 30 and net.raw_time_s[0, 4] == 15
    assert net.distance_m[0, 4] == 900
    assert net.node_of_external(103) == 3


def test_parallel_edges_keep_the_fastest_and_self_loops_go() -> None:
    edges = [(0, 1, 10, 50), (0, 1, 7, 80), (0, 1, 7, 90), (1, 0, 5, 40), (1, 1, 1, 1)]
    net = build_network(arrays_of(2, edges), use_cache=False)
    assert net.edge_count == 2
    assert net.time_s[0, 1] == 7 and net.distance_m[0, 1] == 80
    assert list(net.edge_from) == [0, 1] and list(net.edge_length_m) == [80, 40]


def test_unreachable_pairs() -> None:
    net = build_network(arrays_of(3, [(0, 1, 4, 40), (1, 0, 4, 40)]), use_cache=False)
    assert np.isinf(net.time_s[0, 2]) and np.isinf(net.distance_m[0, 2])
    assert net.predecessor[0, 2] == -1
    with pytest.raises(ValueError, match="no path from node 0 to node 2"):
        net.path(0, 2)


def test_bad_edge_arrays_are_rejected() -> None:
    with pytest.raises(ValueError, match=r"edge_to\[0\] = 7"):
        arrays_of(2, [(0, 7, 1, 1)])
    with pytest.raises(ValueError, match=r"edge_time_s\[0\] = -1"):
        arrays_of(2, [(0, 1, -1, 1)])


def test_stop_only_nodes_are_never_passed_through() -> None:
    # 0 -> 1 -> 2 is fastest, but 1 is stop-only: 0 -> 2 must go 0 -> 3 -> 2.
    edges = [(0, 1, 1, 10), (1, 2, 1, 10), (0, 3, 5, 50), (3, 2, 5, 50), (2, 0, 1, 10)]
    edges += [(2, 1, 1, 10)]
    e = np.array(edges, dtype=np.float64)
    raw_time_s, distance_m, predecessor = all_pairs_tables(
        4,
        e[:, 0].astype(int),
        e[:, 1].astype(int),
        e[:, 2],
        e[:, 3],
        stop_only=np.array([False, True, False, False]),
    )
    assert raw_time_s[0, 2] == 10 and distance_m[0, 2] == 100 and predecessor[0, 2] == 3
    assert raw_time_s[0, 1] == 1 and raw_time_s[1, 2] == 1  # a path may start or end there
    assert raw_time_s[1, 1] == 0 and predecessor[1, 1] == -1
    assert raw_time_s[1, 0] == 2 and predecessor[1, 0] == 2


def test_scc_pruning_keeps_the_largest_component() -> None:
    # 0 <-> 1 <-> 2 is the component; 3 is a dead end, 4 a source only.
    edges = [(0, 1, 1, 1), (1, 0, 1, 1), (1, 2, 1, 1), (2, 1, 1, 1), (2, 3, 1, 1), (4, 0, 1, 1)]
    e = np.array(edges)
    keep, core = routable_part(5, e[:, 0], e[:, 1])
    assert list(keep) == [True, True, True, False, False]
    assert list(core) == list(keep)


def test_scc_with_a_stop_splitting_an_edge_keeps_its_tail() -> None:
    # 0 <-> 1 is the core; stop 2 splits an edge 1 -> 3, and 3 -> 0 leads back. Node 3 can only
    # be reached through the stop, so it is a tail: kept (a route from 2 needs it), not access.
    edges = [(0, 1, 1, 1), (1, 0, 1, 1), (1, 2, 1, 1), (2, 3, 1, 1), (3, 0, 1, 1)]
    arrays = arrays_of(4, edges, stop_only=np.array([False, False, True, False]))
    keep, core = routable_part(4, arrays.edge_from, arrays.edge_to, stop_only=arrays.stop_only)
    assert list(keep) == [True, True, True, True]
    assert list(core) == [True, True, False, False]
    pruned = tables_module.prune_to_largest_scc(arrays)
    assert list(pruned.access) == [True, True, True, False]
    net = build_network(pruned, use_cache=False)
    assert net.time_s[2, 0] == 2 and net.path(2, 0) == [2, 3, 0]
    assert np.isinf(net.time_s[0, 3])  # only a route starting at the stop reaches its tail


def test_cache_round_trip(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RIDEPOOL_CACHE_DIR", str(tmp_path))
    first = build_network(arrays_of(5, FIVE), params={"test": 1})
    entries = sorted(tmp_path.glob("network-*"))
    assert len(entries) == 1

    def no_rebuild(*args: object, **kwargs: object) -> None:
        raise AssertionError("tables were rebuilt instead of read from the cache")

    monkeypatch.setattr(tables_module, "all_pairs_tables", no_rebuild)
    second = build_network(arrays_of(5, FIVE), params={"test": 1})
    assert np.array_equal(first.raw_time_s, second.raw_time_s)
    assert np.array_equal(first.distance_m, second.distance_m)
    assert np.array_equal(first.predecessor, second.predecessor)
    assert second.path(0, 4) == [0, 2, 3, 4]

    monkeypatch.undo()
    monkeypatch.setenv("RIDEPOOL_CACHE_DIR", str(tmp_path))
    changed = [(0, 1, 10, 100), *FIVE[1:]]
    changed[2] = (0, 2, 50, 300)  # a changed edge time is a new entry, not a stale hit
    assert build_network(arrays_of(5, changed), params={"test": 1}).path(0, 4) == [0, 1, 4]
    assert len(list(tmp_path.glob("network-*"))) == 2

    (entries[0] / "raw_time_s.npy").write_bytes(b"not an array")  # a corrupt entry is rebuilt
    again = build_network(arrays_of(5, FIVE), params={"test": 1})
    assert again.time_s[0, 4] == 15


# --- TNTP --------------------------------------------------------------------------------------

TNTP_HEADER = """<NUMBER OF ZONES> 1
<NUMBER OF NODES> 8
<FIRST THRU NODE> 2
<NUMBER OF LINKS> {links}
<END OF METADATA>


~\tinit_node\tterm_node\tcapacity\tlength\tfree_flow_time\tb\tpower\tspeed\ttoll\tlink_type\t;
"""
# (from, to, length mi, free-flow min, speed mph, toll, link type)
TNTP_LINKS = [
    (1, 2, 0.5, 0, 25, 0, 3),  # zone connector
    (2, 1, 0.5, 0, 25, 0, 3),
    (2, 3, 0.5, 1, 30, 0, 1),
    (3, 2, 0.5, 1, 30, 0, 1),
    (3, 4, 1.0, 1, 60, 0, 2),  # freeway
    (4, 3, 1.0, 1, 60, 0, 2),
    (4, 5, 1.0, 1, 60, 0, 2),
    (5, 4, 1.0, 1, 60, 0, 2),
    (2, 5, 0.04, 0.1, 30, 0, 1),
    (5, 2, 0.04, 0, 0.2, 1.5, 1),  # toll plaza: zero time, speed field 0.2
    (3, 6, 1.0, 2, 30, 0, 1),  # 6 lies outside the city
    (6, 3, 1.0, 2, 30, 0, 1),
    (5, 7, 0.3, 1, 30, 0, 1),  # 7 is a dead end
    (2, 8, 0.2, 0.5, 30, 0, 1),  # 8 lies 100 m outside, within the boundary buffer
    (8, 2, 0.2, 0.5, 30, 0, 1),
]
TNTP_NODES = {
    1: (-87.65, 41.85),
    2: (-87.69, 41.85),
    3: (-87.65, 41.85),
    4: (-87.63, 41.85),
    5: (-87.61, 41.85),
    6: (-87.50, 41.85),
    7: (-87.61, 41.86),
    8: (-87.7012, 41.85),
}


def write_tntp(folder: Path) -> tuple[Path, Path, Path]:
    net = folder / "tiny_net.tntp"
    rows = [
        f"\t{a}\t{b}\t1000\t{length}\t{fft}\t0.15\t4\t{speed}\t{toll}\t{kind}\t;"
        for a, b, length, fft, speed, toll, kind in TNTP_LINKS
    ]
    net.write_text(TNTP_HEADER.format(links=len(rows)) + "\n".join(rows) + "\n")
    nodes = folder / "nodes.csv"
    lines = [f"{k},{lon},{lat}" for k, (lon, lat) in TNTP_NODES.items()]
    nodes.write_text("node,lon,lat\n" + "\n".join(lines) + "\n")
    square = [[-87.70, 41.80], [-87.60, 41.80], [-87.60, 41.90], [-87.70, 41.90], [-87.70, 41.80]]
    boundary = folder / "city.geojson"
    feature = {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon"}}
    feature["geometry"]["coordinates"] = [square]  # type: ignore[index]
    boundary.write_text(json.dumps({"type": "FeatureCollection", "features": [feature]}))
    return net, nodes, boundary


def test_tntp_loader_on_a_tiny_city(tmp_path: Path) -> None:
    net = load_tntp_chicago(*write_tntp(tmp_path), use_cache=False)
    assert list(net.external_ids) == [2, 3, 4, 5, 8]
    assert net.edge_count == 10
    assert list(net.access) == [True, True, False, True, True]  # 4 touches only freeway links
    a, b = net.node_of_external(5), net.node_of_external(2)
    assert net.time_s[a, b] == pytest.approx(0.04 / 25 * 3600)  # clamped plaza: 5.76 s
    assert net.distance_m[a, b] == pytest.approx(0.04 * 1609.344)
    four = net.node_of_external(4)
    assert net.path(four, b) == [four, a, b]  # 60 s + 5.76 s beats 60 s + 60 s
    assert net.time_s[net.node_of_external(2), net.node_of_external(3)] == 60


def test_tntp_strict_clip_drops_the_boundary_node(tmp_path: Path) -> None:
    net = load_tntp_chicago(*write_tntp(tmp_path), boundary_buffer_m=0.0, use_cache=False)
    assert list(net.external_ids) == [2, 3, 4, 5]


def test_zero_free_flow_time_is_clamped() -> None:
    links = TntpLinks(
        first_thru_node=1,
        init_node=np.array([1, 1, 1, 1]),
        term_node=np.array([2, 2, 2, 2]),
        length_mi=np.array([0.04, 0.04, 0.001, 1.0]),
        free_flow_min=np.array([0.0, 0.0, 0.0, 0.5]),
        speed_mph=np.array([0.2, 30.0, 30.0, 30.0]),
        toll=np.zeros(4),
        link_type=np.ones(4, dtype=int),
    )
    # implausible speed -> 25 mph; own speed; 1 s floor; untouched
    assert list(link_time_s(links)) == pytest.approx([5.76, 4.8, 1.0, 30.0])


def test_malformed_tntp_line_names_file_and_line(tmp_path: Path) -> None:
    net, _, _ = write_tntp(tmp_path)
    lines = net.read_text().splitlines()
    lines[11] = lines[11].replace("\t1000\t", "\tlots\t")
    net.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=re.escape(f"{net}:12: capacity is 'lots'")):
        read_tntp_links(net)
    net.write_text("\n".join(lines[:11] + ["\t2\t3\t;"]) + "\n")
    with pytest.raises(ValueError, match=re.escape(f"{net}:12: expected 10 link fields")):
        read_tntp_links(net)


# --- GraphML (osmnx style) ---------------------------------------------------------------------


def write_osmnx_graphml(path: Path) -> None:
    """A tiny MultiDiGraph with every attribute a string, as `ox.save_graphml` writes it."""
    g = nx.MultiDiGraph(crs="epsg:4326")
    for osmid, (x, y) in {30: (11.0, 48.0), 10: (11.001, 48.0), 20: (11.002, 48.001)}.items():
        g.add_node(osmid, x=str(x), y=str(y), street_count="2")
    g.add_node(40, x="11.003", y="48.002", street_count="1")
    road = {"highway": "residential", "oneway": "False"}
    g.add_edge(10, 20, length="100.0", travel_time="12.5", **road)
    g.add_edge(10, 20, length="120.0", travel_time="9.0", **road)  # parallel, faster
    g.add_edge(20, 10, length="100.0", speed_kph="36.0", **road)  # 10 s
    g.add_edge(20, 30, length="100.0", maxspeed="['30', '42']", highway="['tertiary', 'trunk']")
    g.add_edge(30, 20, length="250.0", highway="unclassified")  # default 30 km/h: 30 s
    g.add_edge(30, 40, length="50.0", speed_kph="72", highway="motorway_link")
    g.add_edge(40, 30, length="50.0", speed_kph="72", highway="motorway")
    for u, v, data in g.edges(data=True):
        data["osmid"] = str(1000 + u + v)
    nx.write_graphml(g, path)


def test_graphml_loader_osmnx_style(tmp_path: Path) -> None:
    path = tmp_path / "tiny.graphml"
    write_osmnx_graphml(path)
    net = load_graphml(path, use_cache=False)
    assert list(net.external_ids) == [10, 20, 30, 40]
    assert net.lon[0] == 11.001 and net.lat[2] == 48.0
    ten, twenty, thirty, forty = range(4)
    assert net.time_s[ten, twenty] == 9 and net.distance_m[ten, twenty] == 120
    assert net.time_s[twenty, ten] == pytest.approx(10)
    assert net.time_s[twenty, thirty] == pytest.approx(10)  # maxspeed list: mean 36 km/h
    assert net.time_s[thirty, twenty] == pytest.approx(30)
    assert net.time_s[thirty, forty] == pytest.approx(2.5)
    assert net.edge_count == 6
    assert list(net.access) == [True, True, True, False]  # 40 touches motorway edges only
    assert net.name == "tiny"


def test_graphml_without_highway_tags_all_nodes_are_access(tmp_path: Path) -> None:
    g = nx.MultiDiGraph()
    g.add_node(1, x="0", y="0")
    g.add_node(2, x="0.001", y="0")
    g.add_edge(1, 2, length="10", travel_time="1")
    g.add_edge(2, 1, length="10", travel_time="1")
    nx.write_graphml(g, tmp_path / "g.graphml")
    net = load_graphml(tmp_path / "g.graphml", use_cache=False)
    assert net.access.all() and net.time_s[0, 1] == 1


def test_graphml_errors_name_the_edge(tmp_path: Path) -> None:
    g = nx.MultiDiGraph()
    g.add_node(1, x="0", y="0")
    g.add_node(2, x="0", y="0")
    g.add_edge(1, 2, length="ten")
    nx.write_graphml(g, tmp_path / "bad.graphml")
    with pytest.raises(ValueError, match=r"edge 1->2 \(key 0\): length is 'ten'"):
        load_graphml(tmp_path / "bad.graphml", use_cache=False)


def test_maxspeed_parsing() -> None:
    assert parse_maxspeed_kph("50") == 50
    assert parse_maxspeed_kph("25 mph") == pytest.approx(40.2336)
    assert parse_maxspeed_kph("['30', '50']") == 40
    assert parse_maxspeed_kph("30;50") == 40
    assert parse_maxspeed_kph("signals") is None


# --- FleetPy -----------------------------------------------------------------------------------


def test_inverse_utm_against_known_points() -> None:
    # CN Tower, the example of Wikipedia's UTM article: 17T 630084 E 4833438 N is
    # 43°38'33.24"N 79°23'13.7"W (rounded to 1 m and 0.1", so agree to about 1 m).
    lon, lat = utm_to_lonlat(np.array([630084.0]), np.array([4833438.0]), zone=17)
    lon_ref, lat_ref = -(79 + 23 / 60 + 13.7 / 3600), 43 + 38 / 60 + 33.24 / 3600
    assert abs(lat[0] - lat_ref) * 111_132 < 1.0
    assert abs(lon[0] - lon_ref) * 111_320 * np.cos(np.radians(lat_ref)) < 1.0
    # On the central meridian, northing = k0 x meridian arc (WGS84 quarter meridian 10,001,965.729).
    lon, lat = utm_to_lonlat(np.array([500000.0]), np.array([0.9996 * 10_001_965.729]), zone=32)
    assert lon[0] == pytest.approx(9.0) and lat[0] == pytest.approx(90.0, abs=1e-6)
    lon, lat = utm_to_lonlat(
        np.array([500000.0]), np.array([10_000_000.0]), zone=33, northern=False
    )
    assert lon[0] == pytest.approx(15.0) and lat[0] == pytest.approx(0.0, abs=1e-9)


def write_fleetpy(folder: Path) -> Path:
    folder.mkdir()
    (folder / "crs.info").write_text("EPSG:32632")
    stop_only = ["False", "False", "True", "False"]  # node 2
    nodes = ["node_index,is_stop_only,pos_x,pos_y"]
    nodes += [f"{i},{stop},{500000 + 100 * i},5300000" for i, stop in enumerate(stop_only)]
    (folder / "nodes.csv").write_text("\n".join(nodes) + "\n")
    edges = ["from_node,to_node,distance,travel_time,source_edge_id"]
    rows = [(0, 1, 100, 10), (1, 0, 100, 10), (1, 2, 50, 5), (2, 3, 50, 5), (3, 1, 100, 10)]
    rows += [(1, 3, 200, 30)]
    edges += [f"{a},{b},{d},{t},7" for a, b, d, t in rows]
    (folder / "edges.csv").write_text("\n".join(edges) + "\n")
    return folder


def test_fleetpy_loader(tmp_path: Path) -> None:
    net = load_fleetpy_network(write_fleetpy(tmp_path / "network"), use_cache=False)
    assert list(net.external_ids) == [0, 1, 2, 3]
    assert net.lon[0] == pytest.approx(9.0) and 47.8 < net.lat[0] < 47.9
    one, two, three = (net.node_of_external(k) for k in (1, 2, 3))
    assert net.time_s[one, three] == 30  # not through stop-only node 2 (which would take 10 s)
    assert net.time_s[one, two] == 5 and net.time_s[two, three] == 5
    assert net.path(one, three) == [one, three]
    assert net.name == "test_fleetpy_loader0"


def test_fleetpy_malformed_row_names_file_and_line(tmp_path: Path) -> None:
    folder = write_fleetpy(tmp_path / "network")
    edges = folder / "edges.csv"
    edges.write_text(edges.read_text().replace("1,2,50,5,7", "1,9,50,5,7"))
    with pytest.raises(ValueError, match=re.escape(f"{edges}:4: node 9 is not in nodes.csv")):
        load_fleetpy_network(folder, use_cache=False)


# --- the real Chicago network -----------------------------------------------------------------


@pytest.mark.slow
def test_chicago_tntp_network() -> None:
    folder = REPO / "data" / "chicago"
    net = load_tntp_chicago(
        folder / "network_tntp" / "ChicagoRegional_net.tntp",
        folder / "network_tntp" / "ChicagoRegional_node_wgs84.csv",
        folder / "city_boundary.geojson",
    )
    assert abs(net.node_count - 2168) <= 0.02 * 2168
    assert abs(net.edge_count - 6772) <= 0.02 * 6772
    assert net.access.sum() >= 0.95 * net.node_count
    assert np.isfinite(net.time_s).all() and np.isfinite(net.distance_m).all()
    assert (net.external_ids >= 1791).all()
    rng = np.random.default_rng(7)
    edge_time = edge_times(net)
    for a, b in rng.integers(0, net.node_count, size=(50, 2)):
        path = net.path(int(a), int(b))
        total = sum(edge_time[x, y] for x, y in pairwise(path))
        assert net.time_s[a, b] == pytest.approx(total, rel=1e-5)


def test_routable_part_is_cached_with_the_same_masks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With the cache, the pruned network equals the one computed; the second load reads the
    masks (no graph search), and an entry of the wrong length is computed again."""
    monkeypatch.setenv("RIDEPOOL_CACHE_DIR", str(tmp_path))
    edges = [(0, 1, 1, 1), (1, 0, 1, 1), (1, 2, 1, 1), (2, 3, 1, 1), (3, 0, 1, 1), (4, 0, 1, 1)]
    stops = np.array([False, False, True, False, False])
    computed = tables_module.prune_to_largest_scc(arrays_of(5, edges, stop_only=stops))
    first = tables_module.prune_to_largest_scc(arrays_of(5, edges, stop_only=stops), use_cache=True)
    assert len(list(tmp_path.glob("routable-*"))) == 1

    def no_search(*args: object, **kwargs: object) -> None:
        raise AssertionError("the routable part was searched instead of read from the cache")

    with monkeypatch.context() as m:
        m.setattr(tables_module, "routable_part", no_search)
        second = tables_module.prune_to_largest_scc(
            arrays_of(5, edges, stop_only=stops), use_cache=True
        )
    for pruned in (first, second):
        assert pruned.node_count == computed.node_count == 4
        for name in ("external_ids", "edge_from", "edge_to", "access", "stop_only"):
            assert np.array_equal(getattr(pruned, name), getattr(computed, name)), name
    (entry,) = tmp_path.glob("routable-*")
    np.save(entry / "keep.npy", np.ones(3, dtype=bool))  # wrong length: not used
    third = tables_module.prune_to_largest_scc(arrays_of(5, edges, stop_only=stops), use_cache=True)
    assert np.array_equal(third.external_ids, computed.external_ids)
