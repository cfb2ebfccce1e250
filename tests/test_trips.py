"""Trip loading and placement: Data Portal exports, FleetPy demand, geography, calibration.

The fake world is drawn in `trip_world`.
"""

from __future__ import annotations

import csv
import datetime as dt
from pathlib import Path

import numpy as np
import pytest
from trip_world import (
    TAXI_HEADER,
    TNC_HEADER,
    fake_geography,
    fake_network,
    network,
    taxi_row,
    write_csv,
)

from services.calibration import calibration_factor
from services.geo import Geography, default_geography, inside_city, polygon_nodes
from services.network.core import RoadNetwork
from services.trips import NoTripsError, TripFileError, TripTable, load_trips
from services.trips_fleetpy import load_fleetpy_demand

DATA = Path(__file__).resolve().parents[1] / "data" / "chicago"
_write, _taxi, _network = write_csv, taxi_row, network


@pytest.fixture
def geo() -> Geography:
    return fake_geography()


@pytest.fixture
def net() -> RoadNetwork:
    return fake_network()


def test_filters_count_each_reason_once(tmp_path: Path, net: RoadNetwork, geo: Geography) -> None:
    rows = [
        _taxi(),  # 2 kept
        _taxi(mi="0.06"),  # 3 distance: 0.097 km
        _taxi(mi="63", s="3600"),  # 4 distance: 101.4 km
        _taxi(s="59", mi="0.5"),  # 5 duration
        _taxi(s="60", mi="0.5"),  # 6 kept: 60 s, 48 km/h
        _taxi(s="18001", mi="20"),  # 7 duration
        _taxi(s="18000", mi="20"),  # 8 kept: 5 h, 6.4 km/h
        _taxi(mi="0.5"),  # 9 speed: 3.2 km/h
        _taxi(mi="50", s="1800"),  # 10 speed: 161 km/h
        _taxi(dt_="", da=""),  # 11 outside the city
        _taxi(pt="17031770700", pa="", mi="0.01"),  # 12 suburb tract: outside (not distance)
        _taxi(pt="17031770700", pa="1"),  # 13 kept: located by its community area
        _taxi(pt="201", dt_="201", pa="2"),  # 14 same node (tract 201 has one node)
    ]
    path = _write(tmp_path / "taxi.csv", TAXI_HEADER, rows)
    table, report = load_trips(path, net, geography=geo, seed=3)
    assert report.dropped == {
        "outside_city": 2,
        "distance": 2,
        "duration": 2,
        "speed": 2,
        "same_node": 1,
    }
    assert (report.read, report.kept, report.examples) == (13, 4, ())
    assert sorted(table.line.tolist()) == [2, 6, 8, 13]
    by_line = dict(zip(table.line.tolist(), table.origin.tolist(), strict=True))
    assert by_line[13] in {0, 1, 3}
    assert set(table.destination.tolist()) <= {5, 6}
    assert table.reported_m[table.line == 2][0] == pytest.approx(3 * 1609.344)
    assert table.reported_s[table.line == 8][0] == 18000.0


def test_malformed_rows_reported_with_line_numbers(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    def tnc(start="2019-10-05 07:45:00", s="900.0", mi="3.0", pt="101.0", pa="1.0", split="x"):
        return [start, s, mi, pt, "202.0", pa, "2.0", split]

    path = tmp_path / "tnc.csv"
    _write(path, TNC_HEADER, [tnc()])  # line 2
    with open(path, "a", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(tnc(start="2019-13-45 07:45:00"))  # 3
        fh.write("\n")  # 4: blank line, no record
        writer.writerow(tnc(s="abc"))  # 5
        writer.writerow(tnc(mi=""))  # 6
        writer.writerow(tnc(pt="17031x"))  # 7
        writer.writerow(tnc(pa="78.0"))  # 8
        writer.writerow(tnc(split="two\nlines"))  # 9-10: one record, kept
        writer.writerow(["2019-10-05 07:45:00", "900"])  # 11: too few fields
        writer.writerow(tnc(start="10/05/2019 07:52:13 AM"))  # 12: the other format, kept
    table, report = load_trips(path, net, geography=geo, seed=1, max_examples=5)
    assert report.dropped == {
        "malformed_fields": 1,
        "malformed_time": 1,
        "malformed_seconds": 1,
        "malformed_miles": 1,
        "malformed_tract": 1,
        "malformed_area": 1,
    }
    assert (report.read, report.kept, report.malformed) == (9, 3, 6)
    assert sorted(table.line.tolist()) == [2, 9, 12]
    assert [(e.line, e.reason) for e in report.examples] == [
        (3, "malformed_time"),
        (5, "malformed_seconds"),
        (6, "malformed_miles"),
        (7, "malformed_tract"),
        (8, "malformed_area"),
    ]
    messages = [e.message for e in report.examples]
    assert messages[1] == "Trip Seconds 'abc' is not a number"
    assert messages[3] == "Pickup Census Tract '17031x' is not a census tract number"
    assert messages[4] == "Pickup Community Area '78.0' is not a community area number"
    _, full = load_trips(path, net, geography=geo, seed=1)
    assert full.examples[-1].line == 11
    assert full.examples[-1].message == "the row has 2 fields, the header 8"


def test_missing_columns_named_in_both_spellings(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    header = [h for h in TNC_HEADER if h not in ("Trip Miles", "Trip Seconds")]
    path = _write(tmp_path / "bad.csv", header, [])
    with pytest.raises(
        TripFileError, match=r"'Trip Seconds' \(trip_seconds\), 'Trip Miles' \(trip_miles\);"
    ):
        load_trips(path, net, geography=geo)
    # An end needs its tract, its area or both centroid coordinates.
    header = [h for h in TNC_HEADER if not h.startswith("Dropoff")]
    path = _write(tmp_path / "no_dropoff.csv", header + ["dropoff_latitude"], [])
    with pytest.raises(TripFileError, match="missing column") as err:
        load_trips(path, net, geography=geo)
    message = str(err.value)
    assert "'Dropoff Census Tract' (dropoff_census_tract)" in message
    lon = "'Dropoff Centroid Longitude' (dropoff_centroid_longitude or dropoff_longitude)"
    assert lon in message
    assert "Pickup" not in message.split("; the header")[0]
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(TripFileError, match="no header"):
        load_trips(tmp_path / "empty.csv", net, geography=geo)


def test_header_only_and_crlf_bom(tmp_path: Path, net: RoadNetwork, geo: Geography) -> None:
    path = _write(tmp_path / "none.csv", TAXI_HEADER, [])
    with pytest.raises(NoTripsError, match="none.csv: the file has a header but no trip rows$"):
        load_trips(path, net, geography=geo)
    text = ",".join(TAXI_HEADER) + "\r\n" + ",".join(_taxi(s="x")) + "\r\n" + ",".join(_taxi())
    (tmp_path / "crlf.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    table, report = load_trips(tmp_path / "crlf.csv", net, geography=geo)
    assert table.line.tolist() == [3] and [e.line for e in report.examples] == [2]


def test_column_names_ignore_case_spaces_underscores(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    header = ["trip start_timestamp", "TripSeconds", *TAXI_HEADER[2:]]
    path = _write(tmp_path / "mixed.csv", header, [_taxi()])
    table, report = load_trips(path, net, geography=geo)
    assert (report.kept, len(table)) == (1, 1)


def test_request_time_in_the_15_min_interval(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    rows = [
        _taxi(start="05/16/2022 4:52:00 PM"),  # 2: interval 16:45
        _taxi(start="05/16/2022 12:00:00 AM"),  # 3: midnight
        _taxi(start="05/17/2022 12:10:00 PM"),  # 4: noon of the next day
        _taxi(start="2022-05-17 23:59:59"),  # 5: ISO form, interval 23:45
    ]
    path = _write(tmp_path / "times.csv", TAXI_HEADER, rows)
    with pytest.raises(TripFileError, match=r"2 dates: 2022-05-16 \(2\), 2022-05-17 \(2\);"):
        load_trips(path, net, geography=geo, seed=7)
    table, report = load_trips(path, net, geography=geo, seed=7, all_dates=True)
    assert report.kept == 4
    assert table.line.tolist() == [3, 4, 2, 5]  # sorted by time of day
    start = {2: 60300, 3: 0, 4: 43200, 5: 85500}
    for line, time_s in zip(table.line.tolist(), table.time_s.tolist(), strict=True):
        assert start[line] <= time_s < start[line] + 900
        assert time_s == int(time_s)
    assert table.time_s.dtype == np.float64 and table.line.dtype == np.int64
    assert table.origin.dtype == np.int32 and table.destination.dtype == np.int32

    one_day, report = load_trips(path, net, geography=geo, seed=7, date=dt.date(2022, 5, 17))
    assert report.dropped == {"other_date": 2}
    assert one_day.line.tolist() == [4, 5]
    same, _ = load_trips(path, net, geography=geo, seed=7, date="2022-05-17")
    assert same.equals(one_day)
    with pytest.raises(ValueError, match="'17.5.2022'"):
        load_trips(path, net, geography=geo, date="17.5.2022")


def _many(tmp_path: Path, n: int = 60) -> Path:
    rows = [_taxi(pt="102", dt_="", pa="1", da="2") for _ in range(n)]
    return _write(tmp_path / "many.csv", TAXI_HEADER, rows)


def test_seed_reproducible(tmp_path: Path, net: RoadNetwork, geo: Geography) -> None:
    path = _many(tmp_path)
    a, report_a = load_trips(path, net, geography=geo, seed=11)
    b, report_b = load_trips(path, net, geography=geo, seed=11)
    c, _ = load_trips(path, net, geography=geo, seed=12)
    assert a.equals(b) and report_a == report_b
    assert not np.array_equal(a.origin[np.argsort(a.line)], c.origin[np.argsort(c.line)])
    assert not np.array_equal(np.sort(a.time_s), np.sort(c.time_s))


def test_subsample_is_a_subset_with_the_same_placement(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    path = _many(tmp_path)
    full, _ = load_trips(path, net, geography=geo, seed=5)
    half, report = load_trips(path, net, geography=geo, seed=5, subsample=0.5)
    assert report.kept + report.dropped["subsample"] == 60
    assert 15 <= report.kept <= 45
    lines = np.isin(full.line, half.line)
    np.testing.assert_array_equal(full.origin[lines], half.origin)
    np.testing.assert_array_equal(full.time_s[lines], half.time_s)
    with pytest.raises(ValueError, match="subsample 0"):
        load_trips(path, net, geography=geo, subsample=0)


def test_placement_falls_back_tract_area_nearest(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    rows = [
        _taxi(pt="101", dt_="202"),  # tract with access nodes 0, 1 / 5, 6
        _taxi(pt="102", dt_="", pa="1", da="2"),  # tract without access nodes -> area 1 / area 2
        _taxi(pt="", dt_="301", pa="3", da="3", mi="1"),  # area 3 empty: nearest to it / to 301
        _taxi(pt="", dt_="301", pa="3", da="", mi="1"),  # tract 301 alone gives its area
    ]
    path = _write(tmp_path / "place.csv", TAXI_HEADER, rows * 30)
    table, report = load_trips(path, net, geography=geo, seed=2)
    assert report.read == report.kept == 120
    kind = (table.line - 2) % 4
    assert set(table.origin[kind == 0].tolist()) == {0, 1}
    assert set(table.destination[kind == 0].tolist()) == {5, 6}
    assert set(table.origin[kind == 1].tolist()) == {0, 1, 3}
    assert set(table.destination[kind == 1].tolist()) == {4, 5, 6}
    assert set(table.origin[kind >= 2].tolist()) == {1}  # nearest to area 3
    assert set(table.destination[kind >= 2].tolist()) == {3}  # nearest to tract 301


def test_polygon_nodes(net: RoadNetwork, geo: Geography) -> None:
    tracts = polygon_nodes(geo.tracts, net.lon, net.lat, net.access)
    assert [tracts.of(i).tolist() for i in range(5)] == [[0, 1], [], [4], [5, 6], []]
    assert tracts.nearest.tolist() == [0, 3, 4, 5, 3]
    areas = polygon_nodes(geo.areas, net.lon, net.lat, net.access)
    assert [areas.of(i).tolist() for i in range(3)] == [[0, 1, 3], [4, 5, 6], []]
    assert areas.nearest.tolist() == [0, 4, 1]
    assert geo.tracts.index_of(np.array([202, 5, 101])).tolist() == [3, -1, 0]
    assert inside_city(net.lon, net.lat, city=geo.city).tolist() == [True] * 8
    with pytest.raises(ValueError, match="no access nodes"):
        polygon_nodes(geo.tracts, net.lon, net.lat, np.zeros(8, dtype=bool))


def test_chicago_geography() -> None:
    geo = default_geography()
    assert (len(geo.tracts), len(geo.areas)) == (801, 77)
    assert geo.areas.keys.tolist() == list(range(1, 78))
    assert geo.areas.names[31] == "LOOP"
    assert geo.tract_area[geo.tracts.index_of(np.array([17031839100]))[0]] == 32
    # The Loop, O'Hare airport (in the city), Evanston and Oak Park (outside).
    lon = np.array([-87.6298, -87.9073, -87.6877, -87.7845])
    lat = np.array([41.8781, 41.9786, 42.0451, 41.8850])
    assert inside_city(lon, lat).tolist() == [True, True, False, False]
    areas = polygon_nodes(geo.areas, lon, lat, np.ones(4, dtype=bool))
    assert areas.of(31).tolist() == [0] and areas.of(75).tolist() == [1]


def test_a_fleetpy_demand_with_no_usable_row_is_an_error(tmp_path: Path, net: RoadNetwork) -> None:
    path = tmp_path / "demand.csv"
    path.write_text("rq_time,start,end,request_id\n")
    with pytest.raises(NoTripsError, match="the file has a header but no trip rows"):
        load_fleetpy_demand(path, net)
    path.write_text("rq_time,start,end,request_id\n-5,100,101,0\n")
    with pytest.raises(NoTripsError, match="none of the 1 rows is a usable trip"):
        load_fleetpy_demand(path, net)


def test_fleetpy_demand(tmp_path: Path, net: RoadNetwork) -> None:
    path = tmp_path / "demand.csv"
    path.write_text(
        "rq_time,start,end,request_id\n"
        "30,100,105,0\n"  # 2
        "10.5,101,104,1\n"  # 3
        "x,100,101,2\n"  # 4 malformed time
        "5,100.5,101,3\n"  # 5 malformed node
        "7,100,999,4\n"  # 6 unknown node
        "8,102,102,5\n"  # 7 same node
        "-1,100,101,6\n"  # 8 negative time
        "1,2\n"  # 9 too few fields
        "1e12,100,101,7\n"  # 10 beyond 48 h
    )
    table, report = load_fleetpy_demand(path, net)
    assert report.dropped == {
        "malformed_fields": 1,
        "malformed_time": 3,
        "malformed_node": 1,
        "unknown_node": 1,
        "same_node": 1,
    }
    assert (report.read, report.kept) == (9, 2)
    assert [e.line for e in report.examples] == [4, 5, 6, 8, 9, 10]
    assert report.examples[2].message == "end '999' is not a node of network 'test'"
    assert table.time_s.tolist() == [10.5, 30.0]
    assert table.origin.tolist() == [1, 0] and table.destination.tolist() == [4, 5]
    assert table.line.tolist() == [3, 2]
    assert np.isnan(table.reported_s).all() and np.isnan(table.reported_m).all()
    with pytest.raises(TripFileError, match="'end'"):
        path.write_text("rq_time,start,request_id\n1,100,0\n")
        load_fleetpy_demand(path, net)


def _trips(origin: list[int], destination: list[int], reported_s: list[float]) -> TripTable:
    n = len(origin)
    return TripTable(
        time_s=np.zeros(n),
        origin=np.array(origin, dtype=np.int32),
        destination=np.array(destination, dtype=np.int32),
        reported_s=np.array(reported_s),
        reported_m=np.full(n, np.nan),
        line=np.arange(2, 2 + n, dtype=np.int64),
    )


def test_calibration_factor(net: RoadNetwork) -> None:
    # raw times 10 * |a - b|: 50 s and 30 s, mean 40; reported 100 s and 60 s, mean 80.
    trips = _trips([0, 1, 2], [5, 4, 3], [100.0, 60.0, np.nan])
    assert calibration_factor(trips, net) == 2.0
    with pytest.raises(ValueError, match="none of the 1 trips"):
        calibration_factor(_trips([0], [5], [np.nan]), net)
    net.raw_time_s[0, 5] = np.inf
    with pytest.raises(ValueError, match="no path"):
        calibration_factor(trips, net)


def _standin_network() -> RoadNetwork:
    """TNTP street nodes inside the city, all access nodes (until the network loader lands)."""
    table = np.loadtxt(
        DATA / "network_tntp" / "ChicagoRegional_node_wgs84.csv", delimiter=",", skiprows=1
    )
    table = table[table[:, 0] > 1790]  # nodes 1-1790 are zone centroids
    table = table[inside_city(table[:, 1], table[:, 2])]
    return _network(table[:, 1], table[:, 2], np.ones(len(table), dtype=bool), "tntp-standin")


@pytest.mark.slow
def test_chicago_taxi_day() -> None:
    net = _standin_network()
    table, report = load_trips(DATA / "taxi_trips_2022-05-16.csv", net, seed=0)
    assert report.read == 14_610
    assert report.malformed == 0
    # 11,871 rows have both community areas; the others end (or start) outside the city.
    assert report.dropped["outside_city"] == 14_610 - 11_871
    assert set(report.dropped) <= {"outside_city", "same_node"}
    assert report.dropped.get("same_node", 0) < 0.01 * 11_871
    assert report.kept == 11_871 - report.dropped.get("same_node", 0)
    assert table.time_s.min() >= 5 * 3600 and table.time_s.max() < 24 * 3600
    assert np.all(np.diff(table.time_s) >= 0)
    again, _ = load_trips(DATA / "taxi_trips_2022-05-16.csv", net, seed=0)
    assert again.equals(table)
