"""The network loaders (TNTP, GraphML in osmnx's style, FleetPy's CSVs) on tiny files written
by the tests, plus one slow test on the real Chicago network."""

from __future__ import annotations

import json
import re
from itertools import pairwise
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from test_network import edge_times

from services.network import load_fleetpy_network, load_graphml, load_tntp_chicago
from services.network.fleetpy import utm_to_lonlat
from services.network.graphml import parse_maxspeed_kph
from services.network.tntp import TntpLinks, link_time_s, read_tntp_links

REPO = Path(__file__).resolve().parents[1]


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
