"""Trips from Chicago Data Portal exports (Taxi Trips, TNC trips), filtered and placed on nodes.

The paper's rules (§5): drop trips starting or ending outside the city, with a distance outside
0.1–100 km, a duration outside 60 s–5 h or an average speed outside 5–130 km/h; an origin or
destination is a random access node in the trip's census tract, else in its community area,
else the access node nearest to the most specific polygon known; the request time is a random
whole second of the reported 15-min start interval, counted from midnight of the trip's date
(Chicago local time; see `services.trips_fields` for the timestamp forms read). A row with
neither census tract nor community area is placed by its centroid coordinates, if it has them:
in the tract and community area whose polygons hold that point.

A file whose trips start on several dates is refused unless `date` picks one or `all_dates`
stacks them on one day; a file of which no row is kept raises `NoTripsError` with the count per
reason and a few of the dropped lines. Reading (plain, gzip, zip; fast for big files) is
`services.trips_csv`; parsing `services.trips_fields`; counting `services.trips_report`.

Every row read is either kept or counted under exactly one drop reason, checked in `REASONS`
order. A malformed row never stops the load: it is counted, and the first few are kept as
examples with their 1-based file line number (the header is line 1).

All randomness comes from `np.random.SeedSequence(seed)`: one stream per purpose, one draw per
row in file order, so a row's placement depends only on the seed and its position in the file.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.geo import Geography, PolygonNodes, default_geography, polygon_nodes
from services.network.core import RoadNetwork
from services.trips_csv import (
    Check,
    CsvColumns,
    Names,
    TripFileError,
    normalize_column,
    read_columns,
    spellings,
)
from services.trips_fields import (
    TIMESTAMP_FORMS,
    locate_points,
    parse_numbers,
    parse_timestamps,
)
from services.trips_report import (
    DropReport,
    MalformedRow,
    NoTripsError,
    drop_report,
    malformed_examples,
    mark,
    require_trips,
)

__all__ = [
    "SeveralDates",
    "load_trip_days",
    "Check",
    "CsvColumns",
    "DropReport",
    "MalformedRow",
    "NoTripsError",
    "TripFileError",
    "TripTable",
    "drop_report",
    "load_trips",
    "malformed_examples",
    "mark",
    "normalize_column",
    "parse_numbers",
    "parse_timestamps",
    "place",
    "read_columns",
]

ENDS = ("pickup", "dropoff")
PORTAL_COLUMNS: dict[str, Names] = {
    "start": ("Trip Start Timestamp",),
    "seconds": ("Trip Seconds",),
    "miles": ("Trip Miles",),
    **{
        f"{end}_{key}": (f"{end.title()} {name}",)
        for end in ENDS
        for key, name in (("tract", "Census Tract"), ("area", "Community Area"))
    },
    **{
        f"{end}_{key}": (f"{end.title()} Centroid {name}", f"{end}_{name.lower()}")
        for end in ENDS
        for key, name in (("lat", "Latitude"), ("lon", "Longitude"))
    },
}
"""Columns read, in the Data Portal CSV export's spelling (its API and BigQuery use snake_case,
`trip_start_timestamp`; BigQuery says `pickup_latitude`); matched ignoring case, spaces, `_`.
Each end needs its census tract, its community area or its centroid latitude and longitude."""
PLACE_KEYS = tuple(k for k in PORTAL_COLUMNS if k.endswith(("_tract", "_area", "_lat", "_lon")))

REASONS = (
    "malformed_fields",
    "malformed_time",
    "malformed_seconds",
    "malformed_miles",
    "malformed_tract",
    "malformed_area",
    "malformed_coordinates",
    "other_date",
    "outside_city",
    "distance",
    "duration",
    "speed",
    "same_node",
    "subsample",
)
MIN_KM, MAX_KM = 0.1, 100.0
MIN_S, MAX_S = 60.0, 5 * 3600.0
MIN_KMH, MAX_KMH = 5.0, 130.0
INTERVAL_S = 900
M_PER_MILE = 1609.344


_TABLE_FIELDS = ("time_s", "origin", "destination", "reported_s", "reported_m", "line")


@dataclass(frozen=True, eq=False)
class TripTable:
    """Requests on network nodes, sorted by (time_s, line)."""

    time_s: np.ndarray  # float64: seconds since midnight of the trip's date
    origin: np.ndarray  # int32 node index
    destination: np.ndarray  # int32 node index
    reported_s: np.ndarray  # float64 reported trip seconds (NaN if unknown)
    reported_m: np.ndarray  # float64 reported trip metres (NaN if unknown)
    line: np.ndarray  # int64 1-based line of the row in its source file

    def __post_init__(self) -> None:
        if len({getattr(self, name).shape for name in _TABLE_FIELDS}) != 1:
            raise ValueError("TripTable arrays must all have one length")

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    def equals(self, other: TripTable) -> bool:
        return all(
            np.array_equal(getattr(self, name), getattr(other, name), equal_nan=True)
            for name in _TABLE_FIELDS
        )


def _integral(numbers: np.ndarray) -> np.ndarray:
    return np.isfinite(numbers) & (np.floor(numbers) == numbers)


def _as_int(numbers: np.ndarray) -> np.ndarray:
    return np.where(_integral(numbers), numbers, -1).astype(np.int64)


def _pick(index: np.ndarray, nodes: PolygonNodes, u: np.ndarray) -> np.ndarray:
    """The node at fraction `u` of each row's polygon (-1: no polygon, or no node in it)."""
    known = index >= 0
    safe = np.where(known, index, 0)
    count = nodes.counts[safe]
    pick = nodes.offsets[safe] + np.minimum((u * count).astype(np.int64), np.maximum(count - 1, 0))
    ok = known & (count > 0)
    node = np.full(index.shape, -1, dtype=np.int32)
    node[ok] = nodes.nodes[pick[ok]]
    return node


def place(
    tract: np.ndarray,
    area: np.ndarray,
    u: np.ndarray,
    in_tract: PolygonNodes,
    in_area: PolygonNodes,
) -> np.ndarray:
    """Node of each row: at fraction `u` of its tract's access nodes, else of its area's, else
    the access node nearest to its tract (or, without a tract, to its area); -1 if neither."""
    node = _pick(tract, in_tract, u)
    todo = node < 0
    node[todo] = _pick(area, in_area, u)[todo]
    todo = node < 0
    near_tract = todo & (tract >= 0)
    node[near_tract] = in_tract.nearest[tract[near_tract]]
    near_area = todo & (tract < 0) & (area >= 0)
    node[near_area] = in_area.nearest[area[near_area]]
    return node


def _day(value: dt.date | str) -> np.datetime64:
    if isinstance(value, str):
        try:
            value = dt.date.fromisoformat(value)
        except ValueError:
            raise ValueError(f"date {value!r} is not an ISO date (YYYY-MM-DD)") from None
    return np.datetime64(value, "D")


@dataclass(frozen=True, eq=False)
class _Rows:
    """The parsed columns of a Data Portal file, one entry per record."""

    day: np.ndarray  # datetime64[D]
    of_day_s: np.ndarray  # float64, NaN if unparseable
    seconds: np.ndarray
    miles: np.ndarray
    ends: dict[str, tuple[np.ndarray, np.ndarray]]  # end -> (tract index, area index), -1 none
    checks: list[Check]


def _require_places(path: Path, data: CsvColumns) -> None:
    """Each end needs a tract, an area or both centroid coordinates."""
    missing = []
    for end in ENDS:
        has = {key: f"{end}_{key}" in data.header for key in ("tract", "area", "lat", "lon")}
        if not (has["tract"] or has["area"] or (has["lat"] and has["lon"])):
            names = [spellings(PORTAL_COLUMNS[f"{end}_{key}"]) for key in ("tract", "area")]
            lat, lon = (spellings(PORTAL_COLUMNS[f"{end}_{k}"]) for k in ("lat", "lon"))
            missing.append(f"{' or '.join(names)} or {lat} with {lon}")
    if missing:
        raise TripFileError(f"{path}: missing column(s) {'; '.join(missing)}")


def _numbers(data: CsvColumns, key: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Parsed column `key`; an absent column reads as blank."""
    if key not in data.values:
        return np.full(n, np.nan), np.ones(n, dtype=bool)
    return parse_numbers(data.values[key])


def _parse_end(
    data: CsvColumns, geo: Geography, end: str, checks: list[Check]
) -> tuple[np.ndarray, np.ndarray]:
    """(tract index, area index) of one end, -1 where unknown; appends its checks."""
    n = len(data.line)
    tract_num, tract_blank = _numbers(data, f"{end}_tract", n)
    area_num, area_blank = _numbers(data, f"{end}_area", n)
    # A well-formed tract number that is not a Chicago tract (a suburb) locates nothing:
    # without a community area too, that end is outside the city.
    tract = geo.tracts.index_of(_as_int(tract_num))
    area = geo.areas.index_of(_as_int(area_num))
    if f"{end}_tract" in data.values:
        bad = ~tract_blank & ~_integral(tract_num)
        problem = "is not a census tract number"
        checks.append(data.check("malformed_tract", bad, f"{end}_tract", problem))
    if f"{end}_area" in data.values:
        bad = ~area_blank & (area < 0)
        problem = "is not a community area number"
        checks.append(data.check("malformed_area", bad, f"{end}_area", problem))
    tract_area = geo.areas.index_of(geo.tract_area[np.where(tract >= 0, tract, 0)])
    area = np.where((area < 0) & (tract >= 0), tract_area, area)
    if f"{end}_lat" in data.values and f"{end}_lon" in data.values:
        # Only rows without tract and area need their coordinates (others are not checked).
        need = tract_blank & area_blank
        lat, lat_blank = parse_numbers(data.values[f"{end}_lat"])
        lon, lon_blank = parse_numbers(data.values[f"{end}_lon"])
        for key, value, blank in ((f"{end}_lat", lat, lat_blank), (f"{end}_lon", lon, lon_blank)):
            bad = need & ~blank & np.isnan(value)
            checks.append(data.check("malformed_coordinates", bad, key, "is not a number"))
        use = need & np.isfinite(lat) & np.isfinite(lon)
        if use.any():
            at_tract, at_area = locate_points(geo, lon[use], lat[use])
            tract[use], area[use] = at_tract, at_area
    return tract, area


def _parse_rows(data: CsvColumns, geo: Geography) -> _Rows:
    col = data.values
    day, of_day_s = parse_timestamps(col["start"])
    seconds, _ = parse_numbers(col["seconds"])
    miles, _ = parse_numbers(col["miles"])
    checks = [
        data.field_check(),
        data.check("malformed_time", np.isnan(of_day_s), "start", f"is not {TIMESTAMP_FORMS}"),
        data.check("malformed_seconds", np.isnan(seconds), "seconds", "is not a number"),
        data.check("malformed_miles", np.isnan(miles), "miles", "is not a number"),
    ]
    ends = {end: _parse_end(data, geo, end, checks) for end in ENDS}
    return _Rows(day, of_day_s, seconds, miles, ends, checks)


class SeveralDates(TripFileError):
    """A trips file of several dates, loaded with neither a date nor all_dates."""

    def __init__(self, message: str, dates: list[str]) -> None:
        super().__init__(message)
        self.dates = dates
        """The dates (YYYY-MM-DD) that hold usable trips, in order."""


def _check_dates(path: Path, rows: _Rows, code: np.ndarray) -> None:
    """Refuse trips on several dates (the caller passed neither a date nor all_dates)."""
    days, counts = np.unique(rows.day[(code == 0) & ~np.isnat(rows.day)], return_counts=True)
    if len(days) > 1:
        listed = ", ".join(f"{d} ({n})" for d, n in zip(days[:10], counts[:10], strict=True))
        more = f" and {len(days) - 10} more" if len(days) > 10 else ""
        raise SeveralDates(
            f"{path}: the trips start on {len(days)} dates: {listed}{more}; pick one with "
            "--date YYYY-MM-DD, or stack them on one day with --all-dates",
            [str(d) for d in days],
        )


def load_trip_days(
    path: Path, network: RoadNetwork, *, geography: Geography | None = None, seed: int = 0
) -> list[TripTable]:
    """The trips of each date of a file, one table a date (a file of one date: one table);
    history days for the historical and learned forecasts."""
    try:
        return [load_trips(path, network, geography=geography, seed=seed)[0]]
    except SeveralDates as several:
        return [
            load_trips(path, network, geography=geography, date=day, seed=seed)[0]
            for day in several.dates
        ]


def _filter(rows: _Rows, code: np.ndarray, date: np.datetime64 | None) -> None:
    """Mark malformed rows and the paper's filters, in `REASONS` order."""
    for reason, mask, _, _ in rows.checks:
        mark(code, mask, reason, REASONS)
    if date is not None:
        mark(code, rows.day != date, "other_date", REASONS)
    (o_tract, o_area), (d_tract, d_area) = rows.ends["pickup"], rows.ends["dropoff"]
    located = ((o_tract >= 0) | (o_area >= 0)) & ((d_tract >= 0) | (d_area >= 0))
    mark(code, ~located, "outside_city", REASONS)
    km = rows.miles * (M_PER_MILE / 1000.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        kmh = km / rows.seconds * 3600.0
    mark(code, ~((km >= MIN_KM) & (km <= MAX_KM)), "distance", REASONS)
    mark(code, ~((rows.seconds >= MIN_S) & (rows.seconds <= MAX_S)), "duration", REASONS)
    mark(code, ~((kmh >= MIN_KMH) & (kmh <= MAX_KMH)), "speed", REASONS)


def load_trips(
    path: Path,
    network: RoadNetwork,
    *,
    geography: Geography | None = None,
    date: dt.date | str | None = None,
    all_dates: bool = False,
    subsample: float | None = None,
    seed: int = 0,
    max_examples: int = 20,
) -> tuple[TripTable, DropReport]:
    """Load, filter and place the trips of a Data Portal taxi or TNC export (or its API's)."""
    if subsample is not None and not 0.0 < subsample <= 1.0:
        raise ValueError(f"subsample {subsample!r} is not a fraction in (0, 1]")
    if date is not None and all_dates:
        raise ValueError("date and all_dates exclude each other: pick one date, or stack all")
    day = _day(date) if date is not None else None
    geo = default_geography() if geography is None else geography
    path = Path(path)
    data = read_columns(path, PORTAL_COLUMNS, optional=frozenset(PLACE_KEYS))
    _require_places(path, data)
    n = len(data.line)
    rng_time, rng_origin, rng_dest, rng_sub = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4)
    )
    jitter_s = rng_time.integers(0, INTERVAL_S, size=n)
    u_origin, u_dest, u_sub = (rng.random(size=n) for rng in (rng_origin, rng_dest, rng_sub))

    rows = _parse_rows(data, geo)
    code = np.zeros(n, dtype=np.int64)
    _filter(rows, code, day)
    if day is None and not all_dates:
        _check_dates(path, rows, code)
    in_tract = polygon_nodes(geo.tracts, network.lon, network.lat, network.access)
    in_area = polygon_nodes(geo.areas, network.lon, network.lat, network.access)
    if in_area.nodes.size == 0:
        raise ValueError(
            f"no access node of network {network.name!r} lies in a community area; "
            "are its coordinates WGS84 lon/lat?"
        )
    origin = place(*rows.ends["pickup"], u_origin, in_tract, in_area)
    destination = place(*rows.ends["dropoff"], u_dest, in_tract, in_area)
    mark(code, origin == destination, "same_node", REASONS)
    if subsample is not None:
        mark(code, u_sub >= subsample, "subsample", REASONS)

    keep = np.flatnonzero(code == 0)
    time_s = (rows.of_day_s[keep] // INTERVAL_S) * INTERVAL_S + jitter_s[keep]
    order = np.lexsort((data.line[keep], time_s))
    rows_out = keep[order]
    table = TripTable(
        time_s=time_s[order].astype(np.float64),
        origin=origin[rows_out].astype(np.int32),
        destination=destination[rows_out].astype(np.int32),
        reported_s=rows.seconds[rows_out],
        reported_m=rows.miles[rows_out] * M_PER_MILE,
        line=data.line[rows_out],
    )
    examples = malformed_examples(rows.checks, data.line, max_examples)
    report = drop_report(str(path), REASONS, code, examples)
    hint = f"Dates in the file: {_date_counts(rows)}" if "other_date" in report.dropped else ""
    require_trips(path, report, code, data.line, REASONS, hint=hint)
    return table, report


def _date_counts(rows: _Rows) -> str:
    days, counts = np.unique(rows.day[~np.isnat(rows.day)], return_counts=True)
    return ", ".join(f"{d} ({n})" for d, n in zip(days[:10], counts[:10], strict=True))
