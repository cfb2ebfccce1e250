"""Network tables on tiny hand-built graphs: fastest paths, time factors, stop-only nodes, the
routable part and the cache (the loaders: test_network_loaders.py)."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from services.network import (
    NetworkArrays,
    RoadNetwork,
    build_network,
)
from services.network import tables as tables_module
from services.network.tables import all_pairs_tables, routable_part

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
