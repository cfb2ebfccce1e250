"""Parsing and printing simulation times given on the command line ("7h", "9h30m", "25200")."""

from __future__ import annotations

import re

_PART = re.compile(r"(\d+(?:\.\d+)?)([hms])")
UNITS = ("h", "m", "s")
UNIT_S = {"h": 3600.0, "m": 60.0, "s": 1.0}
UNIT_NAMES = {"h": "hours", "m": "minutes", "s": "seconds"}


def parse_time_s(text: str) -> float:
    """Seconds from '7h', '7h30m', '90m', '45s', '7:30' or a plain number of seconds.

    The minutes after hours, and the seconds after minutes, are below 60 ('7:75' and '7h75m'
    are refused, not read as 08:15); the first part may be any size ('90m', '25h')."""
    value = text.strip().lower()
    if not value:
        raise ValueError("empty time: give e.g. 7h, 7h30m, 7:30 or 25200")
    if re.fullmatch(r"\d+(?:\.\d+)?", value):
        return float(value)
    if re.fullmatch(r"\d{1,2}:\d{2}(?::\d{2})?", value):
        hours, minutes, *rest = (int(p) for p in value.split(":"))
        seconds = rest[0] if rest else 0
        _below_60(text, minutes=minutes, seconds=seconds)
        return float(hours * 3600 + minutes * 60 + seconds)
    pos = 0
    parts: dict[str, float] = {}
    for match in _PART.finditer(value):
        if match.start() != pos:
            break
        unit = match.group(2)
        if parts and UNITS.index(unit) <= UNITS.index(list(parts)[-1]):
            raise ValueError(f"cannot read time {text!r}: give h, m and s once each, in this order")
        parts[unit] = float(match.group(1))
        pos = match.end()
    if pos != len(value) or pos == 0:
        raise ValueError(f"cannot read time {text!r}: give e.g. 7h, 7h30m, 7:30 or 25200")
    first = next(iter(parts))  # the first part may be any size
    _below_60(text, **{UNIT_NAMES[u]: v for u, v in parts.items() if u != first})
    return sum(v * UNIT_S[u] for u, v in parts.items())


def _below_60(text: str, *, minutes: float = 0.0, seconds: float = 0.0) -> None:
    """ValueError unless the minutes and seconds after a larger unit are below 60."""
    for name, amount in (("minutes", minutes), ("seconds", seconds)):
        if amount >= 60:
            raise ValueError(
                f"cannot read time {text!r}: {name} {amount:g} must be below 60 (e.g. 7:30, 7h30m)"
            )


def format_hhmm(seconds: float) -> str:
    minutes = int(seconds // 60)
    return f"{minutes // 60:02d}:{minutes % 60:02d}"
