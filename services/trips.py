"""Trips from Chicago Data Portal exports (Taxi Trips, TNC trips), filtered and placed on nodes.

The paper's rules (§5): drop trips starting or ending outside the city, with a distance outside
0.1–100 km, a duration outside 60 s–5 h or an average speed outside 5–130 km/h; an origin or
destination is a random access node in the trip's census tract, else in its community area,
else the access node nearest to the most specific polygon known; the request time is a random
whole second of the reported 15-min start interval, counted from midnight of the trip's date.

Every row read is either kept or counted under exactly one drop reason, checked in `REASONS`
order. A malformed row never stops the load: it is counted, and the first few are kept as
examples with their 1-based file line number (the header is line 1).

All randomness comes from `np.random.SeedSequence(seed)`: one stream per purpose, one draw per
row in file order, so a row's placement depends only on the seed and its position in the file.
"""

from __future__ import annotations

import csv
import datetime as dt
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path

import numpy as np
import pandas as pd

from services.geo import Geography, PolygonNodes, default_geography, polygon_nodes
from services.network.core import RoadNetwork

TIMESTAMP_FORMATS = ("%m/%d/%Y %I:%M:%S %p", "%Y-%m-%d %H:%M:%S")
"""Data Portal CSV export (`05/16/2022 4:45:00 PM`) and the ISO form (`2019-10-05 07:45:00`)."""

PORTAL_COLUMNS = {
    "start": "Trip Start Timestamp",
    "seconds": "Trip Seconds",
    "miles": "Trip Miles",
    "pickup_tract": "Pickup Census Tract",
    "dropoff_tract": "Dropoff Census Tract",
    "pickup_area": "Pickup Community Area",
    "dropoff_area": "Dropoff Community Area",
}
"""Columns needed, in the TNC export's spelling; matched ignoring case, spaces and underscores."""

REASONS = (
    "malformed_fields",
    "malformed_time",
    "malformed_seconds",
    "malformed_miles",
    "malformed_tract",
    "malformed_area",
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


class TripFileError(ValueError):
    """A trip file that cannot be read at all (no header, missing columns)."""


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


@dataclass(frozen=True)
class MalformedRow:
    line: int
    reason: str
    message: str


@dataclass(frozen=True)
class DropReport:
    """What happened to the rows of one file: `read == kept + sum(dropped.values())`."""

    source: str
    read: int
    kept: int
    dropped: dict[str, int]  # reason -> count, nonzero only, in check order
    examples: tuple[MalformedRow, ...]  # the first malformed rows, in file order

    @property
    def malformed(self) -> int:
        return sum(n for reason, n in self.dropped.items() if reason.startswith("malformed"))

    def summary(self) -> str:
        parts = ", ".join(f"{reason} {n}" for reason, n in self.dropped.items()) or "none"
        return f"{self.source}: read {self.read}, kept {self.kept}, dropped: {parts}"


Check = tuple[str, np.ndarray, str, np.ndarray]
"""(reason, bad-row mask, message template with `{value}`, raw values) of one malformation."""


@dataclass(frozen=True, eq=False)
class CsvColumns:
    """The wanted columns of a CSV file as arrays of str, one entry per non-blank record."""

    header: dict[str, str]  # key -> the column's name as spelled in the file
    values: dict[str, np.ndarray]  # key -> object array of str
    line: np.ndarray  # int64 first line of each record
    field_count: np.ndarray  # int64 fields of each record (values are "" where it is wrong)
    width: int  # fields in the header

    def check(self, reason: str, mask: np.ndarray, key: str, problem: str) -> Check:
        """Rows where `mask` holds are malformed: "<column> '<value>' <problem>"."""
        return (reason, mask, f"{self.header[key]} {{value}} {problem}", self.values[key])

    def field_check(self) -> Check:
        """Rows whose number of fields differs from the header's."""
        template = f"the row has {{value}} fields, the header {self.width}"
        return ("malformed_fields", self.field_count != self.width, template, self.field_count)


def normalize_column(name: str) -> str:
    return name.strip().lower().replace(" ", "").replace("_", "")


def read_columns(path: Path, wanted: dict[str, str]) -> CsvColumns:
    """Read the `wanted` columns (key -> column name) of a CSV file, tracking line numbers."""
    path = Path(path)
    with open(path, newline="", encoding="utf-8-sig", errors="replace") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if not header:
            raise TripFileError(f"{path}: empty file, no header line")
        index: dict[str, int] = {}
        for i, name in enumerate(header):
            index.setdefault(normalize_column(name), i)
        missing = [name for name in wanted.values() if normalize_column(name) not in index]
        if missing:
            raise TripFileError(
                f"{path}: missing column(s) {', '.join(map(repr, missing))}; "
                f"the header has {', '.join(map(repr, header))}"
            )
        positions = [index[normalize_column(name)] for name in wanted.values()]
        width = len(header)
        blank = [""] * width
        rows: list[list[str]] = []
        lines: list[int] = []
        counts: list[int] = []
        start = reader.line_num + 1
        try:
            for row in reader:
                if row:  # csv yields [] for a blank line; it is no record
                    lines.append(start)
                    counts.append(len(row))
                    rows.append(row if len(row) == width else blank)
                start = reader.line_num + 1
        except csv.Error as exc:
            raise TripFileError(f"{path}, line {start}: unreadable CSV ({exc})") from exc
    getter = itemgetter(*positions) if len(positions) > 1 else lambda r: (r[positions[0]],)
    picked = list(map(getter, rows))
    table = np.array(picked, dtype=object).reshape(len(rows), len(positions))
    return CsvColumns(
        header={key: header[pos] for key, pos in zip(wanted, positions, strict=True)},
        values={key: table[:, j] for j, key in enumerate(wanted)},
        line=np.array(lines, dtype=np.int64),
        field_count=np.array(counts, dtype=np.int64),
        width=width,
    )


def _stripped(values: np.ndarray) -> pd.Series:
    return pd.Series(values, dtype=object).astype(str).str.strip()


def parse_numbers(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(float64 values, blank mask); NaN where blank or not a finite number."""
    text = _stripped(values)
    if text.str.contains(",", regex=False).any():  # thousands separators ("1,234")
        text = text.str.replace(",", "", regex=False)
    numbers = pd.to_numeric(text, errors="coerce").to_numpy(
        dtype=np.float64, na_value=np.nan, copy=True
    )
    numbers[~np.isfinite(numbers)] = np.nan
    return numbers, (text == "").to_numpy()


def parse_timestamps(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(datetime64[D] date, float64 seconds of the day); NaT / NaN where no format matches."""
    text = _stripped(values)
    stamps = pd.Series(pd.NaT, index=text.index, dtype="datetime64[s]")
    for fmt in TIMESTAMP_FORMATS:
        todo = stamps.isna().to_numpy()
        if not todo.any():
            break
        parsed = pd.to_datetime(text[todo], format=fmt, errors="coerce")
        stamps[todo] = parsed.astype("datetime64[s]")
    seconds = stamps.to_numpy(dtype="datetime64[s]")
    day = seconds.astype("datetime64[D]")
    of_day = (seconds - day).astype("timedelta64[s]").astype(np.float64)
    of_day[np.isnat(seconds)] = np.nan
    return day, of_day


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


def drop_report(
    source: str,
    reasons: tuple[str, ...],
    code: np.ndarray,
    examples: list[MalformedRow],
) -> DropReport:
    """Report for per-row codes: 0 kept, k > 0 dropped for `reasons[k - 1]`."""
    counts = np.bincount(code, minlength=len(reasons) + 1)
    return DropReport(
        source=source,
        read=int(code.shape[0]),
        kept=int(counts[0]),
        dropped={r: int(counts[k + 1]) for k, r in enumerate(reasons) if counts[k + 1]},
        examples=tuple(examples),
    )


def mark(code: np.ndarray, mask: np.ndarray, reason: str, reasons: tuple[str, ...]) -> None:
    """Give rows not yet dropped the drop reason `reason` where `mask` holds."""
    code[(code == 0) & mask] = reasons.index(reason) + 1


def malformed_examples(checks: list[Check], line: np.ndarray, limit: int) -> list[MalformedRow]:
    """The first `limit` rows failing a check, in file order, each with its first failure."""
    bad = np.zeros(line.shape, dtype=bool)
    for _, mask, _, _ in checks:
        bad |= mask
    examples = []
    for i in np.flatnonzero(bad)[:limit]:
        reason, _, template, raw = next(c for c in checks if c[1][i])
        value = raw[i].item() if isinstance(raw[i], np.generic) else raw[i]
        examples.append(MalformedRow(int(line[i]), reason, template.format(value=repr(value))))
    return examples


@dataclass(frozen=True, eq=False)
class _Rows:
    """The parsed columns of a Data Portal file, one entry per record."""

    day: np.ndarray  # datetime64[D]
    of_day_s: np.ndarray  # float64, NaN if unparseable
    seconds: np.ndarray
    miles: np.ndarray
    ends: dict[str, tuple[np.ndarray, np.ndarray]]  # end -> (tract index, area index), -1 none
    checks: list[Check]


def _parse_rows(data: CsvColumns, geo: Geography) -> _Rows:
    col = data.values
    day, of_day_s = parse_timestamps(col["start"])
    seconds, _ = parse_numbers(col["seconds"])
    miles, _ = parse_numbers(col["miles"])
    formats = " nor ".join(map(repr, TIMESTAMP_FORMATS))
    checks = [
        data.field_check(),
        data.check("malformed_time", np.isnan(of_day_s), "start", f"matches neither {formats}"),
        data.check("malformed_seconds", np.isnan(seconds), "seconds", "is not a number"),
        data.check("malformed_miles", np.isnan(miles), "miles", "is not a number"),
    ]
    ends = {}
    for end in ("pickup", "dropoff"):
        tract_num, tract_blank = parse_numbers(col[f"{end}_tract"])
        area_num, area_blank = parse_numbers(col[f"{end}_area"])
        # A well-formed tract number that is not a Chicago tract (a suburb) locates nothing:
        # without a community area too, that end is outside the city.
        tract = geo.tracts.index_of(_as_int(tract_num))
        area = geo.areas.index_of(_as_int(area_num))
        bad_tract = ~tract_blank & ~_integral(tract_num)
        checks.append(
            data.check("malformed_tract", bad_tract, f"{end}_tract", "is not a census tract number")
        )
        checks.append(
            data.check(
                "malformed_area",
                ~area_blank & (area < 0),
                f"{end}_area",
                "is not a community area number",
            )
        )
        tract_area = geo.areas.index_of(geo.tract_area[np.where(tract >= 0, tract, 0)])
        ends[end] = (tract, np.where((area < 0) & (tract >= 0), tract_area, area))
    return _Rows(day, of_day_s, seconds, miles, ends, checks)


def _filter(rows: _Rows, code: np.ndarray, date: dt.date | str | None) -> None:
    """Mark malformed rows and the paper's filters, in `REASONS` order."""
    for reason, mask, _, _ in rows.checks:
        mark(code, mask, reason, REASONS)
    if date is not None:
        mark(code, rows.day != _day(date), "other_date", REASONS)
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
    subsample: float | None = None,
    seed: int = 0,
    max_examples: int = 20,
) -> tuple[TripTable, DropReport]:
    """Load, filter and place the trips of a Data Portal taxi or TNC export."""
    if subsample is not None and not 0.0 < subsample <= 1.0:
        raise ValueError(f"subsample {subsample!r} is not a fraction in (0, 1]")
    geo = default_geography() if geography is None else geography
    data = read_columns(path, PORTAL_COLUMNS)
    n = len(data.line)
    rng_time, rng_origin, rng_dest, rng_sub = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4)
    )
    jitter_s = rng_time.integers(0, INTERVAL_S, size=n)
    u_origin, u_dest, u_sub = (rng.random(size=n) for rng in (rng_origin, rng_dest, rng_sub))

    rows = _parse_rows(data, geo)
    code = np.zeros(n, dtype=np.int64)
    _filter(rows, code, date)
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
    return table, drop_report(str(path), REASONS, code, examples)
