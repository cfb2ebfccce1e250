"""Snapping WGS84 points to access nodes (services/network/snap.py): the KD-tree's answer is the
brute-force nearest by haversine distance, with that distance."""

from __future__ import annotations

import numpy as np
import pytest

from services.network.snap import EARTH_RADIUS_M, Snapper, haversine_m


def brute_force(
    lat: np.ndarray, lon: np.ndarray, access: np.ndarray, p_lat: float, p_lon: float
) -> tuple[int, float]:
    nodes = np.flatnonzero(access)
    d = haversine_m(p_lat, p_lon, lat[nodes], lon[nodes])
    best = int(np.argmin(d))
    return int(nodes[best]), float(d[best])


def city_nodes(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`n` nodes scattered over a Chicago-sized box, about a third not access nodes."""
    lat = rng.uniform(41.64, 42.02, n)
    lon = rng.uniform(-87.85, -87.52, n)
    return lat, lon, rng.random(n) > 0.3


def test_haversine_of_known_distances() -> None:
    quarter = np.pi / 2 * EARTH_RADIUS_M  # equator to pole
    assert haversine_m(0.0, 0.0, 90.0, 0.0) == pytest.approx(quarter)
    one_degree = EARTH_RADIUS_M * np.pi / 180
    assert haversine_m(0.0, 10.0, 0.0, 11.0) == pytest.approx(one_degree)
    assert haversine_m(41.9, -87.6, 41.9, -87.6) == 0.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_tree_finds_the_brute_force_nearest_access_node(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lat, lon, access = city_nodes(rng, 2000)
    snapper = Snapper(lat, lon, access)
    p_lat = rng.uniform(41.6, 42.06, 500)  # the box and a margin around it
    p_lon = rng.uniform(-87.9, -87.47, 500)
    many = snapper.nearest_many(p_lat, p_lon)
    for j in range(len(p_lat)):
        node, distance_m = brute_force(lat, lon, access, p_lat[j], p_lon[j])
        assert (int(many.nodes[j]), many.distance_m[j]) == (node, pytest.approx(distance_m))
        assert snapper.nearest(p_lat[j], p_lon[j]) == (node, pytest.approx(distance_m))
        assert access[node]


def test_the_nearest_by_haversine_not_by_degrees() -> None:
    # at 60 N a degree of longitude is half a degree of latitude: in degrees node 0 looks
    # nearer (0.7 vs 0.9), on the ground node 1 is (0.45 vs 0.7 degrees of latitude's length)
    lat = np.array([60.7, 60.0])
    lon = np.array([10.0, 10.9])
    snapper = Snapper(lat, lon, np.array([True, True]))
    node, distance_m = snapper.nearest(60.0, 10.0)
    assert node == 1
    assert distance_m == pytest.approx(haversine_m(60.0, 10.0, 60.0, 10.9))


def test_points_across_the_antimeridian_and_at_a_pole() -> None:
    lat = np.array([0.0, 0.0, 89.9])
    lon = np.array([179.9, 170.0, 0.0])
    snapper = Snapper(lat, lon, np.ones(3, dtype=bool))
    assert snapper.nearest(0.0, -179.95)[0] == 0  # 0.15 degrees away across the 180th meridian
    assert snapper.nearest(90.0, 123.0)[0] == 2


def test_only_access_nodes_are_snapped_to() -> None:
    lat = np.array([41.0, 41.001, 41.01])
    lon = np.array([-87.0, -87.0, -87.0])
    snapper = Snapper(lat, lon, np.array([False, True, True]))
    node, distance_m = snapper.nearest(41.0, -87.0)
    assert node == 1
    assert distance_m == pytest.approx(haversine_m(41.0, -87.0, 41.001, -87.0))
    assert distance_m == pytest.approx(111.2, abs=0.1)
    with pytest.raises(ValueError, match="no access nodes"):
        Snapper(lat, lon, np.zeros(3, dtype=bool))
