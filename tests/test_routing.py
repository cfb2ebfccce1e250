"""Routing modes: dense tables memory-mapped from the cache, on-demand rows with a bounded cache.

On-demand and dense must give the same times, distances and paths to the bit (the world drives
the planner's paths): checked on random graphs with stop-only nodes and on the TNTP network.
"""

from __future__ import annotations

import mmap
from pathlib import Path

import numpy as np
import pytest

from services.network import NetworkArrays, build_network, load_tntp_chicago
from services.network.core import parse_routing, resolve_routing, row_capacity
from services.network.rows import RowCache

REPO = Path(__file__).resolve().parents[1]


def random_arrays(n: int, m: int, seed: int, *, stops: bool = False) -> NetworkArrays:
    """A random directed graph: a ring (strongly connected) plus m random edges, some parallel,
    integer-ish times so ties between paths are common; optionally some stop-only nodes."""
    rng = np.random.default_rng(seed)
    ring_from = np.arange(n)
    ring_to = (ring_from + 1) % n
    extra_from = rng.integers(0, n, m)
    extra_to = rng.integers(0, n, m)
    edge_from = np.concatenate([ring_from, extra_from, extra_from[: m // 10]])
    edge_to = np.concatenate([ring_to, extra_to, extra_to[: m // 10]])
    k = edge_from.shape[0]
    times = rng.integers(1, 6, k).astype(np.float64) * 7.3
    lengths = rng.uniform(10, 500, k)
    stop_only = None
    if stops:
        stop_only = np.zeros(n, dtype=bool)
        stop_only[rng.choice(n, n // 8, replace=False)] = True
    return NetworkArrays(
        external_ids=np.arange(n) + 1000,
        lon=rng.uniform(0, 1, n),
        lat=rng.uniform(0, 1, n),
        edge_from=edge_from,
        edge_to=edge_to,
        edge_time_s=times,
        edge_length_m=lengths,
        access=np.ones(n, dtype=bool),
        stop_only=stop_only,
    )


def assert_same_rows(dense, lazy, sources: np.ndarray) -> None:
    lazy.ensure_rows(sources)
    for name in ("time_s", "distance_m", "predecessor"):
        a = getattr(dense, name)[sources]
        b = getattr(lazy, name)[sources]
        assert a.dtype == b.dtype, name
        assert np.array_equal(a, b), name  # bit for bit (inf == inf)


@pytest.mark.parametrize("stops", [False, True])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_on_demand_equals_dense_on_random_graphs(seed: int, stops: bool) -> None:
    arrays = random_arrays(60, 150, seed, stops=stops)
    dense = build_network(arrays, use_cache=False, routing="dense")
    lazy = build_network(arrays, use_cache=False, routing="on-demand")
    assert (dense.routing, lazy.routing) == ("dense", "on-demand")
    assert_same_rows(dense, lazy, np.arange(60))
    for factor in (1.0, 1.37):
        d, o = dense.with_time_factor(factor), lazy.with_time_factor(factor)
        assert o.routing == "on-demand"
        assert_same_rows(d, o, np.arange(60)[::-1])
        for a in range(0, 60, 7):
            for b in range(60):
                if np.isfinite(d.time_s[a, b]):
                    assert d.path(a, b) == o.path(a, b)
                assert d.travel_time_s(a, b) == o.travel_time_s(a, b)
                assert d.path_distance_m(a, b) == o.path_distance_m(a, b)
    raw = dense.raw_times_s(np.arange(60), np.arange(60)[::-1])
    assert np.array_equal(raw, lazy.raw_times_s(np.arange(60), np.arange(60)[::-1]))


def test_row_cache_is_bounded_and_rows_come_back_identical() -> None:
    arrays = random_arrays(3000, 6000, 5)
    dense = build_network(arrays, use_cache=False, routing="dense")
    lazy = build_network(arrays, use_cache=False, routing="on-demand")
    lazy.rows = RowCache(lazy.solver, time_factor=1.0, capacity=3)
    lazy.time_s, lazy.distance_m = lazy.rows.time_s, lazy.rows.distance_m
    lazy.predecessor = lazy.rows.predecessor
    cache = lazy.rows
    for node in [5, 9, 5, 11, 12, 13, 5, 40]:
        lazy.ensure_rows([node])
        assert len(cache) <= 3
        assert cache.present[node]
    assert sorted(np.flatnonzero(cache.present).tolist()) == [5, 13, 40]  # least recent gone
    assert cache.computed == 7  # 5 was held when asked again
    # a dropped row's pages are returned: reading them gives zeros until asked again
    row = np.asarray(cache.time_s[9])
    inner = slice(mmap.PAGESIZE // 4 + 1, row.shape[0] - mmap.PAGESIZE // 4 - 1)
    assert not row[inner].any()
    assert_same_rows(dense, lazy, np.array([9]))
    # a dropped row's pages shared with a held neighbour row are kept (12,000-byte rows)
    for node in (20, 21, 22, 30):  # 20 is dropped when 30 comes; 21 shares a page with it
        lazy.ensure_rows([node])
    assert not cache.present[20] and cache.present[21]
    assert_same_rows(dense, lazy, np.array([21]))
    # one call asking for more rows than the capacity gets all of them, held ones included
    lazy.ensure_rows([21, 22, 30, 1])
    assert all(cache.present[[21, 22, 30, 1]])
    assert_same_rows(dense, lazy, np.array([21, 22, 30, 1]))
    lazy.ensure_rows([1, 2, 3, 4, 5])
    assert all(cache.present[[1, 2, 3, 4, 5]])
    assert_same_rows(dense, lazy, np.array([1, 2, 3]))
    with pytest.raises(ValueError, match="node 3000 is not a node index"):
        lazy.ensure_rows([3000])


def test_dense_tables_are_memory_mapped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RIDEPOOL_CACHE_DIR", str(tmp_path))
    arrays = random_arrays(200, 400, 8, stops=True)
    built = build_network(arrays, routing="dense")  # builds, writes, maps the written entry
    again = build_network(arrays, routing="dense")
    for net in (built, again):
        for name in ("raw_time_s", "distance_m", "predecessor", "time_s"):
            table = getattr(net, name)
            assert isinstance(table, np.memmap), name
            assert not table.flags.owndata and not table.flags.writeable, name
    calibrated = again.with_time_factor(1.25)
    assert isinstance(calibrated.time_s, np.memmap)  # the calibrated table is cached too
    expected = (again.raw_time_s * np.float32(1.25)).astype(np.float32)
    assert np.array_equal(calibrated.time_s, expected)
    assert sorted(p.name.split("-")[0] for p in tmp_path.iterdir()) == ["network", "network"]


def test_routing_modes_and_validation() -> None:
    assert parse_routing("on-demand") == "on-demand"
    with pytest.raises(ValueError, match="routing must be one of dense, on-demand, auto, got 'x'"):
        parse_routing("x")
    assert resolve_routing("auto", 1000) == "dense"
    assert resolve_routing("auto", 50_000) == "on-demand"
    assert resolve_routing("dense", 50_000) == "dense"
    assert row_capacity(50_000) >= 1000 and row_capacity(10) >= 64
    with pytest.raises(ValueError, match="routing must be one of"):
        build_network(random_arrays(5, 5, 1), use_cache=False, routing="fast")


@pytest.mark.slow
def test_on_demand_equals_dense_on_the_tntp_network() -> None:
    folder = REPO / "data" / "chicago"
    files = (
        folder / "network_tntp" / "ChicagoRegional_net.tntp",
        folder / "network_tntp" / "ChicagoRegional_node_wgs84.csv",
        folder / "city_boundary.geojson",
    )
    dense = load_tntp_chicago(*files, routing="dense").with_time_factor(1.6)
    lazy = load_tntp_chicago(*files, routing="on-demand").with_time_factor(1.6)
    sources = np.random.default_rng(3).choice(dense.node_count, 120, replace=False)
    assert_same_rows(dense, lazy, np.sort(sources))
    for a, b in np.random.default_rng(4).integers(0, dense.node_count, size=(200, 2)):
        assert dense.path(int(a), int(b)) == lazy.path(int(a), int(b))
