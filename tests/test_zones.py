"""Zones: the set-cover ILP on tiny hand-built networks, FleetPy zone files, the cache."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

import services.zones as zones_module
from services.network import RoadNetwork
from services.zones import Zoning, build_zones
from services.zones_fleetpy import read_fleetpy_zones

DATA = Path(__file__).resolve().parents[1] / "data" / "chicago"


@pytest.fixture(autouse=True)
def cache_in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every test caches into its own folder, never into the user's cache."""
    folder = tmp_path / "cache"
    monkeypatch.setenv("RIDEPOOL_CACHE_DIR", str(folder))
    return folder


def network(
    n: int,
    links: list[tuple[int, int, float]],
    *,
    access: list[int] | None = None,
    first_external_id: int = 0,
) -> RoadNetwork:
    """A network of `n` nodes and directed links (from, to, time_s); lengths = times."""
    graph = csr_matrix(
        ([t for _, _, t in links], ([a for a, _, _ in links], [b for _, b, _ in links])),
        shape=(n, n),
    )
    times, pred = dijkstra(graph, directed=True, return_predecessors=True)
    mask = np.zeros(n, dtype=bool)
    mask[list(range(n)) if access is None else access] = True
    return RoadNetwork(
        external_ids=np.arange(first_external_id, first_external_id + n, dtype=np.int64),
        lon=np.arange(n, dtype=np.float64),
        lat=np.zeros(n, dtype=np.float64),
        edge_from=np.array([a for a, _, _ in links], dtype=np.int32),
        edge_to=np.array([b for _, b, _ in links], dtype=np.int32),
        edge_length_m=np.array([t for _, _, t in links], dtype=np.float64),
        edge_time_s=np.array([t for _, _, t in links], dtype=np.float64),
        raw_time_s=times.astype(np.float32),
        distance_m=times.astype(np.float32),
        predecessor=np.where(pred < 0, -1, pred).astype(np.int32),
        access=mask,
    )


def both_ways(pairs: list[tuple[int, int]], link_s: float = 100.0) -> list[tuple[int, int, float]]:
    return [(a, b, link_s) for a, b in pairs] + [(b, a, link_s) for a, b in pairs]


def line(n: int, **kw: object) -> RoadNetwork:
    return network(n, both_ways([(a, a + 1) for a in range(n - 1)]), **kw)  # type: ignore[arg-type]


def assert_valid(zoning: Zoning, net: RoadNetwork, max_wait_s: float) -> None:
    """A cover of the access nodes, nearest-centroid membership (lowest zone on ties)."""
    centroids = zoning.centroids
    assert list(centroids) == sorted(set(centroids.tolist()))
    assert net.access[centroids].all()
    times = net.time_s[centroids]
    assert (times[:, net.access] <= max_wait_s).any(axis=0).all()
    for node in range(net.node_count):
        best = times[:, node].min()
        expected = int(np.argmax(times[:, node] == best)) if np.isfinite(best) else -1
        assert zoning.zone_of(node) == expected, node
    assert np.array_equal(zoning.centroid_time_s, net.time_s[np.ix_(centroids, centroids)])
    assert (np.diag(zoning.centroid_time_s) == 0).all()


def brute_force(covers: np.ndarray) -> int:
    """The fewest columns of `covers[column, row]` that together cover every row."""
    for k in range(1, covers.shape[0] + 1):
        for combo in itertools.combinations(range(covers.shape[0]), k):
            if covers[list(combo)].any(axis=0).all():
                return k
    return 0


def min_cover_size(net: RoadNetwork, max_wait_s: float) -> int:
    """Brute force: the fewest access nodes that reach every access node within max_wait_s."""
    acc = net.access_nodes
    return brute_force(net.time_s[np.ix_(acc, acc)] <= max_wait_s)


def test_line_of_six_has_one_optimal_cover() -> None:
    net = line(6)
    zoning = build_zones(net, max_wait_s=150.0)
    assert zoning.centroids.tolist() == [1, 4]
    assert zoning.zone_of_node.tolist() == [0, 0, 0, 1, 1, 1]
    assert zoning.centroid_time_s.tolist() == [[0.0, 300.0], [300.0, 0.0]]
    assert zoning.labels.tolist() == [0, 1]
    assert zoning.nodes_of_zone(0).tolist() == [0, 1, 2]
    assert zoning.zone_of(5) == 1
    assert zoning.optimal and zoning.objective_bound == 2.0 and zoning.status == "OPTIMAL"
    assert zoning.max_wait_s == 150.0


def test_line_of_seven_needs_three_centroids() -> None:
    net = line(7)
    zoning = build_zones(net, max_wait_s=150.0)
    assert zoning.zone_count == 3
    assert zoning.optimal
    assert_valid(zoning, net, 150.0)


def test_cycle_goes_through_the_ilp() -> None:
    # Every node of a 9-cycle is covered by 3 nodes: no row or column dominates, no reduction.
    net = network(9, both_ways([(a, (a + 1) % 9) for a in range(9)]))
    zoning = build_zones(net, max_wait_s=100.0)
    assert zoning.solver in ("SCIP", "CBC")
    assert zoning.status == "OPTIMAL" and zoning.optimal
    assert zoning.zone_count == 3 and zoning.objective_bound == 3.0
    assert_valid(zoning, net, 100.0)


def test_a_stopped_solver_still_gives_a_valid_cover(monkeypatch: pytest.MonkeyPatch) -> None:
    # As if SCIP hit its time limit before any solution: the greedy cover stands, not optimal.
    monkeypatch.setattr(zones_module, "_solve_ilp", lambda *a: (None, "SCIP", "NOT_SOLVED", 0.0))
    net = network(9, both_ways([(a, (a + 1) % 9) for a in range(9)]))
    zoning = build_zones(net, max_wait_s=100.0, use_cache=False)
    assert (zoning.status, zoning.optimal, zoning.objective_bound) == ("NOT_SOLVED", False, 0.0)
    assert zoning.zone_count >= 3
    assert_valid(zoning, net, 100.0)


@pytest.mark.parametrize("seed", range(12))
def test_random_networks_match_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 10
    links = [
        (a, b, float(rng.integers(1, 6) * 50))
        for a in range(n)
        for b in range(n)
        if a != b and rng.random() < 0.25
    ]
    access = [v for v in range(n) if rng.random() < 0.8]
    net = network(n, links, access=access)
    zoning = build_zones(net, max_wait_s=120.0)
    assert zoning.zone_count == min_cover_size(net, 120.0)
    assert zoning.optimal
    assert_valid(zoning, net, 120.0)


@pytest.mark.parametrize("seed", range(10))
def test_reductions_and_ilp_keep_the_optimum(seed: int) -> None:
    # Random coverage matrices resist the reductions, so these reach the ILP (tiny networks don't).
    rng = np.random.default_rng(seed)
    covers = rng.random((14, 14)) < 0.3
    np.fill_diagonal(covers, True)
    best = brute_force(covers)
    chosen, _, status, bound = zones_module._min_cover(covers, np.zeros((14, 14)), 100, 60.0)
    assert status == "OPTIMAL" and chosen.size == best and bound == best
    assert covers[chosen].any(axis=0).all()
    picked, _, status, _ = zones_module._solve_ilp(covers, np.arange(14), 100, 60.0)
    assert status == "OPTIMAL" and picked is not None and picked.size == best
    assert covers[picked].any(axis=0).all()
    greedy = zones_module._drop_redundant(covers, zones_module._greedy_cover(covers))
    assert covers[greedy].any(axis=0).all() and greedy.size >= best


def test_coverage_is_driven_from_the_centroid() -> None:
    # 0 -> 1 takes 100 s, 1 -> 0 takes 1000 s: only node 0 serves both within 150 s.
    net = network(2, [(0, 1, 100.0), (1, 0, 1000.0)])
    zoning = build_zones(net, max_wait_s=150.0)
    assert zoning.centroids.tolist() == [0]
    assert zoning.zone_of_node.tolist() == [0, 0]


def test_non_access_nodes_join_zones_but_need_no_cover() -> None:
    # Access nodes only at the ends of a 5-node line; node 2 is 200 s from both (a tie).
    net = line(5, access=[0, 4])
    zoning = build_zones(net, max_wait_s=100.0)
    assert zoning.centroids.tolist() == [0, 4]
    assert zoning.zone_of_node.tolist() == [0, 0, 0, 1, 1]
    assert zoning.nodes_of_zone(0).tolist() == [0]
    assert zoning.nodes_of_zone(1).tolist() == [4]
    # ... and a non-access node far from everything is not covered: one zone is enough.
    zoning = build_zones(line(5, access=[0, 1]), max_wait_s=100.0)
    assert zoning.centroids.tolist() == [0]
    assert zoning.zone_of_node.tolist() == [0, 0, 0, 0, 0]


def test_nodes_no_centroid_reaches_are_in_no_zone() -> None:
    # Node 3 only drives out (3 -> 0), node 4 is isolated; neither is an access node.
    net = network(5, both_ways([(0, 1), (1, 2)]) + [(3, 0, 100.0)], access=[0, 1, 2])
    zoning = build_zones(net, max_wait_s=100.0)
    assert zoning.centroids.tolist() == [1]
    assert zoning.zone_of_node.tolist() == [0, 0, 0, -1, -1]
    assert zoning.zone_of(4) == -1


def test_no_access_nodes_gives_no_zones() -> None:
    zoning = build_zones(line(3, access=[]), max_wait_s=100.0)
    assert zoning.zone_count == 0
    assert zoning.zone_of_node.tolist() == [-1, -1, -1]
    assert zoning.centroid_time_s.shape == (0, 0)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_bad_max_wait_is_rejected(bad: float) -> None:
    with pytest.raises(ValueError, match="max_wait_s"):
        build_zones(line(3), max_wait_s=bad)


def test_zoning_arrays_are_read_only() -> None:
    zoning = build_zones(line(6), max_wait_s=150.0)
    with pytest.raises(ValueError):
        zoning.zone_of_node[0] = 1
    with pytest.raises(KeyError, match="zone 2"):
        zoning.nodes_of_zone(2)


def test_cache_round_trip(cache_in_tmp: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    net = line(7)
    first = build_zones(net, max_wait_s=150.0)
    entries = sorted(cache_in_tmp.glob("zones-*"))
    assert len(entries) == 1

    def no_solve(*args: object) -> None:
        raise AssertionError("solved again instead of reading the cache")

    monkeypatch.setattr(zones_module, "_solve_zones", no_solve)
    again = build_zones(net, max_wait_s=150.0)
    for name in ("centroids", "zone_of_node", "centroid_time_s", "access", "labels"):
        assert np.array_equal(getattr(again, name), getattr(first, name)), name
    assert (again.solver, again.status, again.optimal) == (first.solver, first.status, True)
    assert again.objective_bound == first.objective_bound and again.max_wait_s == 150.0
    monkeypatch.undo()
    monkeypatch.setenv("RIDEPOOL_CACHE_DIR", str(cache_in_tmp))
    build_zones(net, max_wait_s=150.0, network_key="line7")  # a caller's key: a new entry
    build_zones(net, max_wait_s=250.0)  # another radius: a new entry
    assert len(list(cache_in_tmp.glob("zones-*"))) == 3
    (entries[0] / "centroids.npy").write_bytes(b"not an array")  # a corrupt entry: rebuilt
    assert build_zones(net, max_wait_s=150.0).zone_count == 3


def write_csv(path: Path, rows: list[str]) -> Path:
    path.write_text("node_index,zone_id,is_centroid\n" + "\n".join(rows) + "\n")
    return path


def test_read_fleetpy_zones(tmp_path: Path) -> None:
    # External ids 100..106 on a line; zone 7 = {100, 101, 102} with centroid 101, zone 3 =
    # {103, 104, 105} with no centroid row (its minimax node is 104), node 106 in no zone.
    net = line(7, first_external_id=100)
    rows = ["100,7,0", "101,7,1", "102,7,0", "103,3,0", "104,3,0", "105,3,0", "106,-1,0"]
    zoning = read_fleetpy_zones(write_csv(tmp_path / "node_zone_info.csv", rows), net)
    assert zoning.labels.tolist() == [3, 7]
    assert zoning.centroids.tolist() == [4, 1]
    assert zoning.zone_of_node.tolist() == [1, 1, 1, 0, 0, 0, -1]
    assert zoning.centroid_time_s.tolist() == [[0.0, 300.0], [300.0, 0.0]]
    assert zoning.nodes_of_zone(0).tolist() == [3, 4, 5]
    assert (zoning.solver, zoning.status, zoning.optimal) == ("file", "READ", False)


def test_read_fleetpy_zones_missing_rows_are_no_zone(tmp_path: Path) -> None:
    net = line(4, first_external_id=10, access=[0, 1, 2])
    zoning = read_fleetpy_zones(write_csv(tmp_path / "z.csv", ["12,0,1", "13,0,0"]), net)
    assert zoning.zone_of_node.tolist() == [-1, -1, 0, 0]
    assert zoning.nodes_of_zone(0).tolist() == [2]  # node 3 is not an access node


def test_read_fleetpy_zones_skips_nodes_the_network_dropped(tmp_path: Path) -> None:
    zoning = read_fleetpy_zones(write_csv(tmp_path / "z.csv", ["0,0,1", "9,0,0", "1,0,0"]), line(3))
    assert zoning.zone_count == 1
    assert zoning.zone_of_node.tolist() == [0, 0, -1]


@pytest.mark.parametrize(
    ("rows", "error", "match"),
    [
        (["0,x,1"], ValueError, "line 2: zone_id 'x' is not an integer"),
        (["0,0,1", "1,0,yes"], ValueError, "line 3: is_centroid 'yes' is not 0 or 1"),
        (["0,0,1", "1,0,1"], ValueError, "line 3: zone_id 0 has a second centroid"),
        (["0,0,1", "0,1,0"], ValueError, "line 3: node_index 0 repeats"),
        (["0,-1,1"], ValueError, r"line 2: centroid 0 has zone_id -1 \(no zone\)"),
    ],
)
def test_read_fleetpy_zones_bad_rows(
    tmp_path: Path, rows: list[str], error: type[Exception], match: str
) -> None:
    with pytest.raises(error, match=match):
        read_fleetpy_zones(write_csv(tmp_path / "z.csv", rows), line(3))


def test_read_fleetpy_zones_missing_column(tmp_path: Path) -> None:
    path = tmp_path / "z.csv"
    path.write_text("node_index,zone\n0,0\n")
    with pytest.raises(ValueError, match=r"missing column\(s\) \['is_centroid', 'zone_id'\]"):
        read_fleetpy_zones(path, line(3))


@pytest.mark.slow
def test_chicago_zones_cover_every_access_node() -> None:
    from services.network import load_tntp_chicago

    base = load_tntp_chicago(
        DATA / "network_tntp" / "ChicagoRegional_net.tntp",
        DATA / "network_tntp" / "ChicagoRegional_node_wgs84.csv",
        DATA / "city_boundary.geojson",
    )
    net = base.with_time_factor(2.4)
    zoning = build_zones(net, max_wait_s=360.0)
    assert_valid(zoning, net, 360.0)
    assert zoning.objective_bound <= zoning.zone_count
    assert 60 <= zoning.zone_count <= 140  # DESIGN §6 expects about 100
    assert (zoning.zone_of_node >= 0).all()  # one strongly connected network
