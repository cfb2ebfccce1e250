"""argparse types of the numeric and date options: a value out of range is refused while the
command line is read, in argparse's one error line naming the option and the value (exit 2),
before any scenario is loaded. The models keep their own checks (a library caller gets a
ValueError); these say the same thing earlier, and name the option."""

from __future__ import annotations

import argparse
import datetime as dt
import math


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def fraction(text: str) -> float:
    """A share in (0, 1] (`--subsample`)."""
    value = _number(text)
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be in (0, 1]")
    return value


def unit_interval(text: str) -> float:
    """A number in [0, 1] (`--gamma`)."""
    value = _number(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be in [0, 1]")
    return value


def positive_seconds(text: str) -> float:
    """A duration > 0 s (`--horizon-s`)."""
    value = _number(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0 s")
    return value


def non_negative(text: str) -> float:
    """A finite number >= 0 (the objective's weights, `--value-of-time-ct-per-s`, ...)."""
    value = _number(text)
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def positive_count(text: str) -> int:
    """A whole number >= 1 (`--samples`)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


MAX_SEED = 2**32 - 1
"""The largest seed every generator seeded from it takes (numpy's MT19937 of FleetPy's draw)."""


def seed_number(text: str) -> int:
    """A whole number from 0 to 2**32 - 1 (`--seed`)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"{text!r} must be from 0 to {MAX_SEED} (2**32 - 1)")
    return value


def iso_date(text: str) -> str:
    """A calendar date YYYY-MM-DD (`--date`), kept as the text given."""
    try:
        dt.date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a date YYYY-MM-DD") from None
    if len(text) != 10:
        raise argparse.ArgumentTypeError(f"{text!r} is not a date YYYY-MM-DD")
    return text


def http_url(text: str) -> str:
    """An http:// or https:// URL with a host (`--dispatcher`), kept as the text given."""
    from urllib.parse import urlsplit

    url = text.strip()
    try:
        parts = urlsplit(url)
        parts.port  # noqa: B018  (a port out of range or not a number raises here)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r} is not a URL ({exc})") from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not an http:// or https:// URL with a host (e.g. http://127.0.0.1:8000)"
        )
    return url


__all__ = [
    "MAX_SEED",
    "http_url",
    "fraction",
    "iso_date",
    "non_negative",
    "positive_count",
    "positive_seconds",
    "seed_number",
    "unit_interval",
]
