"""Parsing the fields of a trips file: numbers, start timestamps, centroid coordinates.

Columns arrive as pyarrow string arrays (`services.trips_csv`); results are numpy arrays with
NaN / NaT / -1 where a value is blank or unreadable, so the caller counts each row's problem.

Timestamps: the Data Portal CSV export (`05/16/2022 4:45:00 PM`) and the ISO form without a
zone (`2019-10-05 07:45:00`, `2022-05-16T17:30:00.000`, the portal API's floating timestamps) are
Chicago local time already; a time with a zone (`2022-05-16 22:30:00 UTC`, BigQuery's form, or
`...Z`, `...+00:00`) and integer epoch seconds (UTC) are converted to Chicago local time
(daylight saving time included).

pandas (the unusual number and timestamp forms) and shapely (centroid coordinates) are imported
where they are needed: a file of plain numbers and the two common timestamp forms needs neither.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

if TYPE_CHECKING:
    from services.geo import Geography

LOCAL_FORMATS = ("%m/%d/%Y %I:%M:%S %p", "%Y-%m-%d %H:%M:%S")
"""The two common forms, parsed fast by pyarrow; anything else goes through ISO 8601 / epoch."""
TIME_ZONE = "America/Chicago"
TIMESTAMP_FORMS = (
    "a timestamp (MM/DD/YYYY hh:mm:ss AM, ISO 8601 with or without a zone, or epoch seconds)"
)
_ZONE = r"(?:\s*UTC|Z|[+-]\d\d:?\d\d)$"
_ISO = r"\d{4}-\d\d-\d\d[T ]\d\d?:\d\d(?::\d\d(?:\.\d+)?)?"
_EPOCH = r"\d{9,10}(?:\.0*)?"


def as_arrow(values: pa.Array | np.ndarray) -> pa.Array:
    if isinstance(values, pa.ChunkedArray):
        return values.combine_chunks()
    if isinstance(values, pa.Array):
        return values
    return pa.array(np.asarray(values, dtype=object).astype(str), type=pa.string())


def item(values: pa.Array | np.ndarray, i: int) -> object:
    """Entry `i` as a plain Python value (for messages)."""
    value = values[i]
    if isinstance(value, pa.Scalar):
        return value.as_py()
    return value.item() if isinstance(value, np.generic) else value


def stripped(values: pa.Array | np.ndarray) -> pa.Array:
    return pc.utf8_trim_whitespace(as_arrow(values))


def parse_numbers(values: pa.Array | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(float64 values, blank mask); NaN where blank or not a finite number."""
    text = stripped(values)
    blank = pc.equal(text, "").to_numpy(zero_copy_only=False)
    try:  # the common case: every non-blank entry is a plain number
        numbers = pc.cast(pc.if_else(pc.equal(text, ""), None, text), pa.float64())
        out = numbers.to_numpy(zero_copy_only=False).astype(np.float64, copy=True)
    except pa.ArrowInvalid:  # some are not: pandas decides each one (thousands separators too)
        import pandas as pd

        series = pd.Series(text.to_pylist(), dtype=object)
        if series.str.contains(",", regex=False).any():  # "1,234"
            series = series.str.replace(",", "", regex=False)
        out = pd.to_numeric(series, errors="coerce").to_numpy(
            dtype=np.float64, na_value=np.nan, copy=True
        )
    out[~np.isfinite(out)] = np.nan
    return out, blank


def _other_timestamps(text: pa.Array) -> np.ndarray:
    """datetime64[s] Chicago local time of ISO 8601 (zoned or not) and epoch-second entries."""
    import pandas as pd

    series = pd.Series(text.to_pylist(), dtype=object)
    out = np.full(len(series), np.datetime64("NaT"), dtype="datetime64[s]")
    epoch = series.str.fullmatch(_EPOCH).to_numpy(dtype=bool)
    zoned = series.str.fullmatch(_ISO + _ZONE).to_numpy(dtype=bool)
    naive = series.str.fullmatch(_ISO).to_numpy(dtype=bool)
    if epoch.any():
        utc = pd.to_datetime(series[epoch].astype(float), unit="s", utc=True)
        out[epoch] = utc.dt.tz_convert(TIME_ZONE).dt.tz_localize(None).to_numpy("datetime64[s]")
    if zoned.any():
        iso = series[zoned].str.replace(r"\s*UTC$", "+00:00", regex=True)
        stamps = pd.to_datetime(iso, format="ISO8601", utc=True, errors="coerce")
        local = stamps.dt.tz_convert(TIME_ZONE).dt.tz_localize(None)
        out[zoned] = local.to_numpy("datetime64[s]")
    if naive.any():
        stamps = pd.to_datetime(series[naive], format="ISO8601", errors="coerce")
        out[naive] = stamps.to_numpy("datetime64[s]")
    return out


def parse_timestamps(values: pa.Array | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(datetime64[D] local date, float64 local seconds of the day); NaT / NaN if unreadable."""
    text = stripped(values)
    seconds = np.full(len(text), np.datetime64("NaT"), dtype="datetime64[s]")
    todo = np.ones(len(text), dtype=bool)
    for fmt in LOCAL_FORMATS:
        if not todo.any():
            break
        parsed = pc.strptime(text.filter(pa.array(todo)), format=fmt, unit="s", error_is_null=True)
        seconds[todo] = parsed.to_numpy(zero_copy_only=False).astype("datetime64[s]")
        todo = np.isnat(seconds)
    if todo.any():
        seconds[todo] = _other_timestamps(text.filter(pa.array(todo)))
    day = seconds.astype("datetime64[D]")
    of_day = (seconds - day).astype("timedelta64[s]").astype(np.float64)
    of_day[np.isnat(seconds)] = np.nan
    return day, of_day


def locate_points(
    geo: Geography, lon: np.ndarray, lat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(tract index, area index) of the polygons holding each point (boundary included), -1
    where none or where a coordinate is NaN. Distinct points are located once."""
    import shapely

    tract = np.full(lon.shape, -1, dtype=np.int64)
    area = np.full(lon.shape, -1, dtype=np.int64)
    ok = np.isfinite(lon) & np.isfinite(lat)
    if not ok.any():
        return tract, area
    points, inverse = np.unique(np.column_stack([lon[ok], lat[ok]]), axis=0, return_inverse=True)
    geoms = shapely.points(points)
    for layer, out in ((geo.tracts, tract), (geo.areas, area)):
        if len(layer) == 0:
            continue
        hit = np.full(len(points), -1, dtype=np.int64)
        pairs = shapely.STRtree(layer.geometries).query(geoms, predicate="intersects")
        pairs = pairs[:, np.lexsort((pairs[1], pairs[0]))]
        # a point on a shared boundary goes to the polygon with the lowest key
        first = np.unique(pairs[0], return_index=True)[1]
        hit[pairs[0][first]] = pairs[1][first]
        out[ok] = hit[inverse.reshape(-1)]
    return tract, area
