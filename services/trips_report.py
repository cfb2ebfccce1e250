"""What a trips loader did with each row: per-reason counts, example rows, the errors that say so.

A loader gives every row a code (0 kept, k > 0 dropped for `reasons[k - 1]`, the first reason
that applies). `DropReport` holds the counts and the first malformed rows; when no row is kept,
`NoTripsError` names the count per reason and shows a few of the file's dropped lines.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.trips_csv import Check, TripFileError, line_texts
from services.trips_fields import item

REASON_TEXT = {
    "malformed_fields": "another number of fields than the header",
    "malformed_time": "an unreadable start time",
    "malformed_seconds": "unreadable trip seconds",
    "malformed_miles": "unreadable trip miles",
    "malformed_tract": "an unreadable census tract",
    "malformed_area": "an unreadable community area",
    "malformed_coordinates": "unreadable centroid coordinates",
    "other_date": "a start on another date than --date",
    "outside_city": "a start or end outside Chicago (or no place given)",
    "distance": "a distance outside 0.1-100 km",
    "duration": "a duration outside 60 s-5 h",
    "speed": "an average speed outside 5-130 km/h",
    "same_node": "origin and destination on the same node",
    "subsample": "left out by --subsample",
    "malformed_node": "an unreadable node number",
    "unknown_node": "a node that is not in the network",
}
"""What each drop reason means, for messages."""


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


class NoTripsError(TripFileError):
    """A trips file of which no row can be used."""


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
        value = item(raw, int(i))
        examples.append(MalformedRow(int(line[i]), reason, template.format(value=repr(value))))
    return examples


def _sample_rows(code: np.ndarray, per_reason: int, limit: int) -> list[int]:
    """Row positions: the first `per_reason` of each drop code, at most `limit`, in file order."""
    picked: list[int] = []
    for k in np.unique(code[code > 0]).tolist():
        picked += np.flatnonzero(code == k)[:per_reason].tolist()
    return sorted(picked)[:limit]


def require_trips(
    path: Path,
    report: DropReport,
    code: np.ndarray,
    line: np.ndarray,
    reasons: Iterable[str],
    *,
    hint: str = "",
) -> None:
    """Raise `NoTripsError` when no row was kept: the count per reason and a few lines."""
    if report.kept:
        return
    if report.read == 0:
        raise NoTripsError(f"{path}: the file has a header but no trip rows")
    names = tuple(reasons)
    counts = "; ".join(
        f"{n} with {REASON_TEXT.get(reason, reason)} ({reason})"
        for reason, n in report.dropped.items()
    )
    rows = _sample_rows(code, per_reason=2, limit=6)
    texts = line_texts(path, {int(line[i]) for i in rows})
    messages = {e.line: e.message for e in report.examples}
    shown = []
    for i in rows:
        number = int(line[i])
        reason = names[int(code[i]) - 1]
        why = messages.get(number, REASON_TEXT.get(reason, reason))
        shown.append(f"  line {number} ({why}): {texts.get(number, '')}")
    raise NoTripsError(
        f"{path}: none of the {report.read} rows is a usable trip: {counts}"
        + (f". {hint}" if hint else "")
        + "\n"
        + "\n".join(shown)
    )
