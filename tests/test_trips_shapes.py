"""Every common shape of a Chicago trips file, and the errors that explain a file that fails.

Each test writes its small files; the fake geography and network are `trip_world`'s.
"""

from __future__ import annotations

import gzip
import zipfile
from pathlib import Path

import numpy as np
import pytest
from trip_world import DATA, TAXI_HEADER, fake_geography, fake_network, taxi_row, write_csv

from services.geo import Geography
from services.network.core import RoadNetwork
from services.trips import NoTripsError, TripFileError, TripTable, load_trips
from services.trips_csv import _exact, _fast, _header, _positions

API_HEADER = [
    "trip_id",
    "trip_start_timestamp",
    "trip_seconds",
    "trip_miles",
    "pickup_census_tract",
    "dropoff_census_tract",
    "pickup_community_area",
    "dropoff_community_area",
]
TIMES = ["05/16/2022 4:52:00 PM", "05/16/2022 12:10:00 AM", "05/16/2022 11:59:59 PM"]


@pytest.fixture
def geo() -> Geography:
    return fake_geography()


@pytest.fixture
def net() -> RoadNetwork:
    return fake_network()


def _portal(tmp_path: Path, times: list[str] = TIMES) -> Path:
    rows = [taxi_row(start=t, pt=pt) for t, pt in zip(times, ["101", "", "102"], strict=True)]
    return write_csv(tmp_path / "portal.csv", TAXI_HEADER, rows)


def _api(tmp_path: Path, name: str, times: list[str]) -> Path:
    rows = [
        [f"id{k}", t, "900", "3", pt, "202", "1", "2"]
        for k, (t, pt) in enumerate(zip(times, ["101", "", "102"], strict=True))
    ]
    return write_csv(tmp_path / name, API_HEADER, rows)


def _same(a: TripTable, b: TripTable) -> None:
    assert len(a) == len(b) == 3
    assert a.equals(b)


@pytest.mark.parametrize(
    "times",
    [
        # the portal API's floating timestamps (local time), with or without milliseconds
        ["2022-05-16T16:52:00.000", "2022-05-16T00:10:00", "2022-05-16T23:59:59.999"],
        # BigQuery's public copy: UTC (CDT is UTC-5 in May), the last one past midnight UTC
        ["2022-05-16 21:52:00 UTC", "2022-05-16 05:10:00 UTC", "2022-05-17 04:59:59 UTC"],
        ["2022-05-16T21:52:00Z", "2022-05-16T05:10:00+00:00", "2022-05-17T06:59:59+02:00"],
        # epoch seconds (UTC)
        ["1652737920", "1652677800", "1652763599"],
    ],
)
def test_api_and_bigquery_shapes_give_the_portal_trips(
    tmp_path: Path, net: RoadNetwork, geo: Geography, times: list[str]
) -> None:
    portal, _ = load_trips(_portal(tmp_path), net, geography=geo, seed=4)
    other, report = load_trips(_api(tmp_path, "api.csv", times), net, geography=geo, seed=4)
    assert report.kept == 3 and report.source.endswith("api.csv")
    _same(portal, other)


def test_daylight_saving_time_and_the_local_date(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    # January: CST is UTC-6; 03:30 UTC of the 11th is 21:30 of the 10th in Chicago.
    times = ["2022-01-10 23:52:00 UTC", "2022-01-11 03:30:00 UTC", "1641794400"]
    table, _ = load_trips(
        _api(tmp_path, "winter.csv", times), net, geography=geo, date="2022-01-10", seed=1
    )
    expected = {2: 17 * 3600 + 45 * 60, 3: 21 * 3600 + 30 * 60, 4: 0}  # 1641794400: 06:00 UTC
    for line, time_s in zip(table.line.tolist(), table.time_s.tolist(), strict=True):
        assert expected[line] <= time_s < expected[line] + 900


def test_gzip_zip_bom_crlf_read_like_the_plain_file(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    plain = _portal(tmp_path)
    expected, _ = load_trips(plain, net, geography=geo, seed=2)
    text = plain.read_bytes()
    crlf_bom = b"\xef\xbb\xbf" + text.replace(b"\r\n", b"\n").replace(b"\n", b"\r\n")
    shapes = {
        "trips.csv.gz": gzip.compress(text),
        "named_wrongly.csv": gzip.compress(text),  # recognised by its bytes, not its name
        "bom_crlf.csv": crlf_bom,
        "bom_crlf.csv.gz": gzip.compress(crlf_bom),
    }
    for name, data in shapes.items():
        (tmp_path / name).write_bytes(data)
    with zipfile.ZipFile(tmp_path / "trips.zip", "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("README.txt", "Taxi trips of 2022-05-16")
        archive.writestr("Taxi_Trips.csv", text)
    for name in [*shapes, "trips.zip"]:
        table, report = load_trips(tmp_path / name, net, geography=geo, seed=2)
        assert report.read == 3, name
        _same(expected, table)


def test_centroid_coordinates_place_rows_without_tract_and_area(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    header = ["Trip Start Timestamp", "Trip Seconds", "Trip Miles"]
    header += ["pickup_latitude", "pickup_longitude", "dropoff_latitude", "dropoff_longitude"]
    rows = [
        ["2022-05-16 08:00:00", "900", "3", "0.5", "0.5", "0.4", "3.5"],  # 2: tract 101 -> 202
        ["2022-05-16 08:00:00", "900", "3", "0.75", "1.5", "0.5", "2.5"],  # 3: area 1 only -> 201
        ["2022-05-16 08:00:00", "900", "3", "5", "5", "0.5", "2.5"],  # 4: outside
        ["2022-05-16 08:00:00", "900", "3", "", "", "0.5", "2.5"],  # 5: no place
        ["2022-05-16 08:00:00", "900", "3", "north", "0.5", "0.5", "2.5"],  # 6: malformed
    ]
    path = write_csv(tmp_path / "centroids.csv", header, rows * 20)
    table, report = load_trips(path, net, geography=geo, seed=3)
    assert report.dropped == {"malformed_coordinates": 20, "outside_city": 40}
    assert report.examples[0].message == "pickup_latitude 'north' is not a number"
    kind = (table.line - 2) % 5
    assert set(table.origin[kind == 0].tolist()) == {0, 1}
    assert set(table.destination[kind == 0].tolist()) == {5, 6}
    assert set(table.origin[kind == 1].tolist()) == {0, 1, 3}  # area 1's access nodes
    assert set(table.destination[kind == 1].tolist()) == {4}

    # Beside tract and area columns, coordinates count only where both are blank.
    header = [*TAXI_HEADER, "Pickup Centroid Latitude", "Pickup Centroid Longitude"]
    rows = [
        [*taxi_row(pt="", pa=""), "0.5", "2.5"],  # placed by its coordinates, in tract 201
        [*taxi_row(pt="101", pa=""), "north", "x"],  # its tract wins, coordinates not read
    ]
    table, report = load_trips(write_csv(tmp_path / "mixed.csv", header, rows), net, geography=geo)
    assert report.kept == 2 and report.examples == ()
    assert table.origin[table.line == 2].tolist() == [4]
    assert table.origin[table.line == 3].tolist() in ([0], [1])


@pytest.mark.parametrize(
    ("name", "data", "what"),
    [
        ("trips.parquet", b"PAR1\x15\x04\x15\x10" + bytes(64) + b"PAR1", "a Parquet file"),
        ("trips.xls", b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1" + bytes(64), "an Excel"),
        ("trips.csv", "Trip Start".encode("utf-16"), "UTF-16 text"),
        ("trips.bin", b"\x89PNG\r\n\x1a\n\x00\x00", "a binary file"),
        ("trips.csv.gz", gzip.compress(b"PAR1" + bytes(64)), "(gunzipped): a Parquet file"),
        ("trips.gz", b"\x1f\x8b\x08\x00broken", "a damaged gzip file"),
    ],
)
def test_files_that_are_not_csv_get_one_line(
    tmp_path: Path, net: RoadNetwork, geo: Geography, name: str, data: bytes, what: str
) -> None:
    (tmp_path / name).write_bytes(data)
    with pytest.raises(TripFileError) as err:
        load_trips(tmp_path / name, net, geography=geo)
    message = str(err.value)
    assert what in message and "\n" not in message and len(message) < 300


@pytest.mark.parametrize("damage", ["cut short", "bytes flipped"])
def test_a_gzip_damaged_past_its_head_gets_one_line(
    tmp_path: Path, net: RoadNetwork, geo: Geography, damage: str
) -> None:
    rows = [taxi_row(start=TIMES[k % 3], pt="101") for k in range(3000)]
    plain = write_csv(tmp_path / "plain.csv", TAXI_HEADER, rows).read_bytes()
    packed = bytearray(gzip.compress(plain))
    if damage == "cut short":
        packed = packed[: len(packed) * 2 // 3]
    else:
        middle = len(packed) * 2 // 3
        packed[middle : middle + 8] = bytes(b ^ 0xFF for b in packed[middle : middle + 8])
    (tmp_path / "trips.csv.gz").write_bytes(bytes(packed))
    with pytest.raises(TripFileError) as err:
        load_trips(tmp_path / "trips.csv.gz", net, geography=geo)
    message = str(err.value)
    assert "a damaged gzip file" in message and "\n" not in message


def test_a_stray_quote_that_swallows_lines_is_one_error_naming_them(tmp_path: Path) -> None:
    from services.trips_csv import read_columns

    path = tmp_path / "quote.csv"
    path.write_text('a,b,c\n1,2,3\n"4,5,6\n7,8,9\n10,11,12\n')
    with pytest.raises(TripFileError, match=r"line 3: a quoted field runs on to line 5"):
        read_columns(path, {"a": "a", "c": "c"})


def test_zip_archives_that_hold_no_single_csv(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    with zipfile.ZipFile(tmp_path / "two.zip", "w") as archive:
        archive.writestr("a.csv", "x\n")
        archive.writestr("b.csv", "y\n")
    with zipfile.ZipFile(tmp_path / "book.xlsx", "w") as archive:
        archive.writestr("[Content_Types].xml", "<Types/>")
        archive.writestr("xl/workbook.xml", "<workbook/>")
    with pytest.raises(TripFileError, match="exactly one CSV file; it holds 'a.csv', 'b.csv'"):
        load_trips(tmp_path / "two.zip", net, geography=geo)
    with pytest.raises(TripFileError, match=r"book.xlsx: an Excel \(.xlsx\)"):
        load_trips(tmp_path / "book.xlsx", net, geography=geo)


def test_all_rows_dropped_says_why_with_counts_and_lines(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    path = _portal(tmp_path)
    with pytest.raises(NoTripsError) as err:
        load_trips(path, net, geography=geo, date="2022-05-17")
    message = str(err.value)
    assert "none of the 3 rows is a usable trip: 3 with a start on another date" in message
    assert "Dates in the file: 2022-05-16 (3)" in message
    assert "  line 2 (a start on another date than --date): 05/16/2022 4:52:00 PM,900," in message

    rows = [taxi_row(start="16.05.2022 16:45")] * 3 + [taxi_row(dt_="", da="")]
    bad = write_csv(tmp_path / "bad_times.csv", TAXI_HEADER, rows)
    with pytest.raises(NoTripsError) as err:
        load_trips(bad, net, geography=geo)
    first, *lines = str(err.value).splitlines()
    assert first.endswith(
        "none of the 4 rows is a usable trip: 3 with an unreadable start time (malformed_time); "
        "1 with a start or end outside Chicago (or no place given) (outside_city)"
    )
    assert lines[0].startswith("  line 2 (TRIP_START_TIMESTAMP '16.05.2022 16:45' is not a")
    assert lines[0].endswith("): 16.05.2022 16:45,900,3,101,202,1,2,Flash Cab")
    assert [line.split(" (")[0] for line in lines] == ["  line 2", "  line 3", "  line 5"]


def test_several_dates_refused_unless_picked_or_stacked(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    times = ["05/16/2022 4:52:00 PM", "05/17/2022 4:52:00 PM", "05/17/2022 8:00:00 AM"]
    path = _portal(tmp_path, times)
    with pytest.raises(TripFileError) as err:
        load_trips(path, net, geography=geo)
    assert "the trips start on 2 dates: 2022-05-16 (1), 2022-05-17 (2);" in str(err.value)
    assert "--date YYYY-MM-DD" in str(err.value) and "--all-dates" in str(err.value)
    picked, report = load_trips(path, net, geography=geo, date="2022-05-17")
    assert report.dropped == {"other_date": 1} and picked.line.tolist() == [4, 3]
    stacked, _ = load_trips(path, net, geography=geo, all_dates=True)
    assert stacked.line.tolist() == [4, 2, 3]
    with pytest.raises(ValueError, match="exclude each other"):
        load_trips(path, net, geography=geo, date="2022-05-17", all_dates=True)


def test_a_file_of_several_dates_gives_one_history_day_a_date(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    from services.trips import load_trip_days

    times = ["05/16/2022 4:52:00 PM", "05/17/2022 4:52:00 PM", "05/17/2022 8:00:00 AM"]
    days = load_trip_days(_portal(tmp_path, times), net, geography=geo)
    assert [d.line.tolist() for d in days] == [[2], [4, 3]]
    one = load_trip_days(_portal(tmp_path), net, geography=geo)
    assert len(one) == 1 and len(one[0]) == 3


@pytest.mark.parametrize(
    "name", ["taxi_trips_2022-05-16.csv", "tnc_shared_trips_2019_saturdays.csv"]
)
def test_fast_and_exact_readers_agree(name: str) -> None:
    """The bundled files (the taxi days have quoted fields) read the same both ways."""
    from services.trips import PLACE_KEYS, PORTAL_COLUMNS

    path = DATA / name
    header, _ = _header(path)
    positions = _positions(path, header, PORTAL_COLUMNS, frozenset(PLACE_KEYS))
    fast = _fast(path, len(header), positions)
    exact, line, count = _exact(path, len(header), positions)
    assert fast is not None and set(fast) == set(exact)
    for key in fast:
        assert fast[key].equals(exact[key]), key
    np.testing.assert_array_equal(line, np.arange(2, len(line) + 2))
    assert (count == len(header)).all()


def test_exact_path_for_blank_lines_and_quoted_line_breaks(tmp_path: Path) -> None:
    from services.trips_csv import read_columns

    path = tmp_path / "odd.csv"
    path.write_text('a,b,c\n1,2,3\n\n4,"x\ny",6\n7,8\n9,10,11\n')
    data = read_columns(path, {"a": "a", "c": "c"})
    assert data.values["a"].to_pylist() == ["1", "4", "", "9"]
    assert data.values["c"].to_pylist() == ["3", "6", "", "11"]
    assert data.line.tolist() == [2, 4, 6, 7]
    assert data.field_count.tolist() == [3, 3, 2, 3]


def test_the_command_line_shows_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from simulator_client.cli.main import main

    (tmp_path / "trips.parquet").write_bytes(b"PAR1" + bytes(32) + b"PAR1")
    code = main(["scenario", "show", "--trips", str(tmp_path / "trips.parquet")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err[-1].startswith("ridepool: error: ") and "a Parquet file, not a CSV" in err[-1]
    assert not any("Traceback" in line for line in err)


def test_bytes_that_are_not_utf8_are_replaced_not_fatal(
    tmp_path: Path, net: RoadNetwork, geo: Geography
) -> None:
    plain = _portal(tmp_path)
    expected, _ = load_trips(plain, net, geography=geo, seed=2)
    latin1 = plain.read_bytes().replace(b"Flash Cab", b"Caf\xe9 Cab")  # a Latin-1 byte
    (tmp_path / "latin1.csv").write_bytes(latin1)
    table, report = load_trips(tmp_path / "latin1.csv", net, geography=geo, seed=2)
    assert report.read == 3 and report.examples == ()
    _same(expected, table)
    # In a column that is read, the byte becomes U+FFFD and the row is reported, not fatal.
    bad = plain.read_bytes().replace(b"4:52:00 PM", b"4:52:00 P\xe9")
    (tmp_path / "bad_byte.csv").write_bytes(bad)
    table, report = load_trips(tmp_path / "bad_byte.csv", net, geography=geo, seed=2)
    assert report.dropped == {"malformed_time": 1} and report.examples[0].line == 2
    assert "'05/16/2022 4:52:00 P\ufffd'" in report.examples[0].message


def test_scenario_config_refuses_a_date_with_all_dates() -> None:
    from services.scenario_build import ScenarioConfig

    with pytest.raises(ValueError, match="--date and --all-dates exclude each other"):
        ScenarioConfig(date="2019-10-05", all_dates=True)
    assert ScenarioConfig(all_dates=True).all_dates
