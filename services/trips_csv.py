"""The wanted columns of a trips CSV file, read fast, from plain, gzip or zip files.

A file is recognised by its first bytes, not its name: gzip (`1f 8b`) and zip (one CSV member)
are read through; Parquet, Excel, UTF-16 and other binary files get one `TripFileError` line.

Fast path: pyarrow's CSV reader, only the wanted columns, as strings (a few arrays, not a
Python list per row). A record's 1-based line number is then its position + 2, which holds
when the file has one record per physical line: no blank line, no quoted line break, no row
with another number of fields than the header. That is checked by counting the line breaks;
a file that fails it (or has bytes that are not UTF-8) is read by the exact path instead: Python's
`csv` module, line by line, keeping only the wanted fields. Both give the same columns.
"""

from __future__ import annotations

import csv
import gzip
import io
import zipfile
import zlib
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv

Names = tuple[str, ...]
"""Spellings of one column (the Data Portal's first); matched ignoring case, spaces, `_`."""

GZIP_MAGIC = b"\x1f\x8b"
ZIP_MAGIC = b"PK\x03\x04"
PARQUET_MAGIC = b"PAR1"
OLE_MAGIC = b"\xd0\xcf\x11\xe0"  # old Excel (.xls) and other Office files
CHUNK_BYTES = 1 << 22


class TripFileError(ValueError):
    """A trip file that cannot be read at all (not CSV, no header, missing columns)."""


@dataclass(frozen=True, eq=False)
class CsvColumns:
    """The wanted columns of a CSV file as string arrays, one entry per non-blank record."""

    header: dict[str, str]  # key -> the column's name as spelled in the file (found keys only)
    values: dict[str, pa.Array]  # key -> string array ("" where the record has a wrong width)
    line: np.ndarray  # int64 first line of each record
    field_count: np.ndarray  # int64 fields of each record
    width: int  # fields in the header

    def check(self, reason: str, mask: np.ndarray, key: str, problem: str) -> Check:
        """Rows where `mask` holds are malformed: "<column> '<value>' <problem>"."""
        return (reason, mask, f"{self.header[key]} {{value}} {problem}", self.values[key])

    def field_check(self) -> Check:
        """Rows whose number of fields differs from the header's."""
        template = f"the row has {{value}} fields, the header {self.width}"
        return ("malformed_fields", self.field_count != self.width, template, self.field_count)


Check = tuple[str, np.ndarray, str, "pa.Array | np.ndarray"]
"""(reason, bad-row mask, message template with `{value}`, raw values) of one malformation."""


def normalize_column(name: str) -> str:
    return name.strip().lower().replace(" ", "").replace("_", "")


def snake_case(name: str) -> str:
    return name.strip().lower().replace(" ", "_")


def spellings(names: Names) -> str:
    """`'Trip Miles' (trip_miles)`: a column as the Data Portal export and its API spell it."""
    shown = [repr(names[0])]
    others = {snake_case(n) for n in names} - {names[0]}
    shown += sorted(others)
    return shown[0] + (f" ({' or '.join(shown[1:])})" if len(shown) > 1 else "")


def _sniff_binary(path: Path, head: bytes, inner: str = "") -> None:
    """Refuse, in one line, a file that is no CSV text."""
    what = None
    if head.startswith(PARQUET_MAGIC):
        what = "a Parquet file"
    elif head.startswith(OLE_MAGIC):
        what = "an Excel (.xls) or other Office file"
    elif head.startswith((b"\xff\xfe", b"\xfe\xff")):
        what = "UTF-16 text"
    elif b"\x00" in head:
        what = f"a binary file (it starts with bytes {head[:8].hex(' ')})"
    if what is not None:
        raise TripFileError(
            f"{path}{inner}: {what}, not a CSV file; export the trips as CSV (UTF-8), "
            "plain or as .csv.gz / .zip"
        )


def _zip_member(path: Path, archive: zipfile.ZipFile) -> str:
    names = [i.filename for i in archive.infolist() if not i.is_dir()]
    if "[Content_Types].xml" in names:
        raise TripFileError(f"{path}: an Excel (.xlsx) or other Office file, not a CSV file")
    csvs = [n for n in names if n.lower().endswith(".csv")] or names
    if len(csvs) != 1:
        found = ", ".join(map(repr, names)) or "nothing"
        raise TripFileError(f"{path}: a zip archive needs exactly one CSV file; it holds {found}")
    return csvs[0]


@contextmanager
def open_source(path: Path) -> Iterator[IO[bytes]]:
    """The file's bytes, decompressed if it is gzip or zip; refuses what is not CSV text."""
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if head.startswith(GZIP_MAGIC):
        with gzip.open(path, "rb") as inner:
            try:
                _sniff_binary(path, inner.read(4096), " (gunzipped)")
            except (OSError, EOFError) as exc:
                raise TripFileError(f"{path}: a damaged gzip file ({exc})") from exc
        with gzip.open(path, "rb") as stream:
            try:
                yield stream  # type: ignore[misc]
            except (EOFError, zlib.error, gzip.BadGzipFile) as exc:  # found past its head
                raise TripFileError(f"{path}: a damaged gzip file ({exc})") from exc
    elif head.startswith(ZIP_MAGIC):
        try:
            archive = zipfile.ZipFile(path)
        except zipfile.BadZipFile as exc:
            raise TripFileError(f"{path}: a damaged zip file ({exc})") from exc
        with archive:
            member = _zip_member(path, archive)
            with archive.open(member) as inner:
                _sniff_binary(path, inner.read(4096), f" ({member})")
            with archive.open(member) as stream:
                try:
                    yield stream
                except (EOFError, zlib.error, zipfile.BadZipFile) as exc:
                    raise TripFileError(f"{path}: a damaged zip file ({exc})") from exc
    else:
        _sniff_binary(path, head)
        with open(path, "rb") as stream:
            yield stream


def _header(path: Path) -> tuple[list[str], int]:
    """The header's fields and the number of physical lines it spans."""
    with open_source(path) as raw:
        text = io.TextIOWrapper(raw, encoding="utf-8-sig", errors="replace", newline="")
        reader = csv.reader(text)
        try:
            header = next(reader, None)
        except csv.Error as exc:
            raise TripFileError(f"{path}, line 1: unreadable CSV header ({exc})") from exc
        if not header:
            raise TripFileError(f"{path}: empty file, no header line")
        return header, reader.line_num


def _positions(
    path: Path, header: list[str], wanted: Mapping[str, Names | str], optional: frozenset[str]
) -> dict[str, int]:
    index: dict[str, int] = {}
    for i, name in enumerate(header):
        index.setdefault(normalize_column(name), i)
    found: dict[str, int] = {}
    missing = []
    for key, spelled in wanted.items():
        names = (spelled,) if isinstance(spelled, str) else spelled
        hit = next((index[n] for n in map(normalize_column, names) if n in index), None)
        if hit is not None:
            found[key] = hit
        elif key not in optional:
            missing.append(spellings(names))
    if missing:
        raise TripFileError(
            f"{path}: missing column(s) {', '.join(missing)}; "
            f"the header has {', '.join(map(repr, header))}"
        )
    return found


def _physical_lines(path: Path) -> int:
    """Lines of the (decompressed) file, a last line without a line break included."""
    count, last = 0, b"\n"
    with open_source(path) as raw:
        while chunk := raw.read(CHUNK_BYTES):
            count += chunk.count(b"\n")
            last = chunk[-1:]
    return count + (last != b"\n")


def _fast(path: Path, width: int, positions: dict[str, int]) -> dict[str, pa.Array] | None:
    """The wanted columns by pyarrow; None when the file needs the exact path."""
    invalid = []

    def on_invalid(row: pa_csv.InvalidRow) -> str:
        invalid.append(row)
        return "skip"

    names = [f"f{i}" for i in range(width)]
    include = sorted(set(positions.values()))
    try:
        with open_source(path) as raw:
            table = pa_csv.read_csv(
                raw,
                read_options=pa_csv.ReadOptions(column_names=names, skip_rows=1),
                parse_options=pa_csv.ParseOptions(
                    newlines_in_values=True, invalid_row_handler=on_invalid
                ),
                convert_options=pa_csv.ConvertOptions(
                    include_columns=[names[i] for i in include],
                    column_types={names[i]: pa.string() for i in include},
                    strings_can_be_null=False,
                    quoted_strings_can_be_null=False,
                ),
            )
    except pa.ArrowInvalid:
        return None  # not UTF-8, or a quoting pyarrow refuses: the csv module decides
    if invalid or _physical_lines(path) != table.num_rows + 1:
        return None
    return {key: table.column(f"f{pos}").combine_chunks() for key, pos in positions.items()}


def _exact(
    path: Path, width: int, positions: dict[str, int]
) -> tuple[dict[str, pa.Array], np.ndarray, np.ndarray]:
    """The wanted columns, line numbers and field counts by the csv module."""
    keys, picks = list(positions), list(positions.values())
    columns: list[list[str]] = [[] for _ in keys]
    lines: list[int] = []
    counts: list[int] = []
    with open_source(path) as raw:
        text = io.TextIOWrapper(raw, encoding="utf-8-sig", errors="replace", newline="")
        reader = csv.reader(text)
        next(reader)
        start = reader.line_num + 1
        try:
            for row in reader:
                span = reader.line_num - start + 1
                if row and len(row) != width and span > 1:
                    raise TripFileError(
                        f"{path}, line {start}: a quoted field runs on to line "
                        f"{reader.line_num} and leaves a row of {len(row)} fields, not {width} "
                        f"(a stray quote?): the {span} lines would be one bad row"
                    )
                if row:  # csv yields [] for a blank line; it is no record
                    lines.append(start)
                    counts.append(len(row))
                    ok = len(row) == width
                    for column, pos in zip(columns, picks, strict=True):
                        column.append(row[pos] if ok else "")
                start = reader.line_num + 1
        except csv.Error as exc:
            raise TripFileError(f"{path}, line {start}: unreadable CSV ({exc})") from exc
    values = {key: pa.array(col, type=pa.string()) for key, col in zip(keys, columns, strict=True)}
    return values, np.array(lines, dtype=np.int64), np.array(counts, dtype=np.int64)


def read_columns(
    path: Path, wanted: Mapping[str, Names | str], *, optional: frozenset[str] = frozenset()
) -> CsvColumns:
    """Read the `wanted` columns (key -> spellings) of a CSV file, tracking line numbers.

    A key in `optional` may be missing from the file (it is then absent from the result).
    """
    path = Path(path)
    header, header_lines = _header(path)
    width = len(header)
    positions = _positions(path, header, wanted, optional)
    values = _fast(path, width, positions) if header_lines == 1 else None
    if values is not None:
        n = len(next(iter(values.values()))) if values else _physical_lines(path) - 1
        line = np.arange(2, n + 2, dtype=np.int64)
        field_count = np.full(n, width, dtype=np.int64)
    else:
        values, line, field_count = _exact(path, width, positions)
    return CsvColumns(
        header={key: header[pos] for key, pos in positions.items()},
        values=values,
        line=line,
        field_count=field_count,
        width=width,
    )


def line_texts(path: Path, lines: set[int], *, max_chars: int = 160) -> dict[int, str]:
    """The text of some physical lines of a file (for error messages), shortened."""
    out: dict[int, str] = {}
    if not lines:
        return out
    last = max(lines)
    with open_source(path) as raw:
        text = io.TextIOWrapper(raw, encoding="utf-8-sig", errors="replace", newline="")
        for number, line in enumerate(text, start=1):
            if number in lines:
                line = line.rstrip("\r\n")
                out[number] = line if len(line) <= max_chars else line[: max_chars - 3] + "..."
            if number >= last:
                break
    return out
