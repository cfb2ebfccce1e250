"""Parsing and printing simulation times given on the command line ("7h", "9h30m", "25200")."""

from __future__ import annotations

import re

_PART = re.compile(r"(\d+(?:\.\d+)?)([hms])")


def parse_time_s(text: str) -> float:
    """Seconds from '7h', '7h30m', '90m', '45s', '7:30' or a plain number of seconds."""
    value = text.strip().lower()
    if not value:
        raise ValueError("empty time: give e.g. 7h, 7h30m, 7:30 or 25200")
    if re.fullmatch(r"\d+(?:\.\d+)?", value):
        return float(value)
    if re.fullmatch(r"\d{1,2}:\d{2}(?::\d{2})?", value):
        parts = [int(p) for p in value.split(":")]
        while len(parts) < 3:
            parts.append(0)
        return float(parts[0] * 3600 + parts[1] * 60 + parts[2])
    pos = 0
    total = 0.0
    for match in _PART.finditer(value):
        if match.start() != pos:
            break
        unit = {"h": 3600.0, "m": 60.0, "s": 1.0}[match.group(2)]
        total += float(match.group(1)) * unit
        pos = match.end()
    if pos != len(value) or pos == 0:
        raise ValueError(f"cannot read time {text!r}: give e.g. 7h, 7h30m, 7:30 or 25200")
    return total


def format_hhmm(seconds: float) -> str:
    minutes = int(seconds // 60)
    return f"{minutes // 60:02d}:{minutes % 60:02d}"
