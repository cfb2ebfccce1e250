"""From Redis responses to values, for the Redis store: the decode memo, and plain values.

Decode memo: the dispatcher reads the live requests every batch (and the records the caches of
`services.state.redis_cache` lack), most of them unchanged since the last read. Each store keeps
the records it decoded, keyed by their exact stored text, so an unchanged record is not decoded
again; a record any client rewrote has a new text and is decoded afresh, so the memo never serves
stale data. Records are frozen and nothing mutates one in place, so one decoded object serves
every reader. A write that decodes what it just encoded (to return the record as a read would)
files it under the text a read will return (`DecodeMemo.written`).

Responses may be bytes or str (either `decode_responses` setting works): `text`, `to_int` and
`int_or_none` take both. This module does not import redis.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Generic, TypeVar

R = TypeVar("R")
DEFAULT_MEMO_ENTRIES = 32_768
"""Records each decode memo holds (one for vehicles, one for requests; 65,536 together): far
above a day's fleet plus its live requests, so an unchanged record is decoded about once between
two emptyings. An entry (text and record) is ~1 KB, more with long schedules: ~32 MB a full memo.
"""


class DecodeMemo(Generic[R]):
    """Stored text -> its decoded record, so a record read again unchanged is not decoded again.

    Keyed by the exact text (bytes or str, as redis-py returns it): a rewritten record has a new
    text, so an entry never goes stale. Bounded: at `max_entries` it is emptied before the next
    entry goes in (O(1) a call amortized, no bookkeeping on a hit; the texts still in use are
    decoded once more). Each step is one dict operation, so threads may share it: at worst two
    threads decode the same text, or the bound is passed by an entry per thread.

    `as_read` turns a text a write stores into the text a read returns (bytes unless the client
    decodes responses).
    """

    def __init__(
        self, from_json: Callable[[Any], R], max_entries: int, as_read: Callable[[str], Any]
    ) -> None:
        self._from_json = from_json
        self._max_entries = max_entries
        self._as_read = as_read
        self._records: dict[Any, R] = {}

    def __len__(self) -> int:
        return len(self._records)

    def __call__(self, text: Any) -> R:
        record = self._records.get(text)
        if record is None:
            record = self._from_json(text)
            if len(self._records) >= self._max_entries:
                self._records.clear()
            self._records[text] = record
        return record

    def or_none(self, text: Any) -> R | None:
        return None if text is None else self(text)

    def written(self, text: str) -> R:
        """The record a write of `text` stores, as a read will return it (and filed for it)."""
        return self(self._as_read(text))

    def keep(self, text: str, record: R) -> R:
        """File `record` as what a read of `text` decodes to; the caller vouches that it is."""
        if len(self._records) >= self._max_entries:
            self._records.clear()
        self._records[self._as_read(text)] = record
        return record


def text(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def to_int(value: Any) -> int:
    return int(value)  # int() takes bytes as well as str


def int_or_none(value: Any) -> int | None:
    return None if value is None else to_int(value)
