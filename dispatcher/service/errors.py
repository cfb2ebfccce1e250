"""Errors the dispatcher service raises on purpose; the API maps each to one HTTP status.

    DispatcherError
     +-- BadInput      (also a ValueError)  422  a field's value is refused (unknown node, a time
     |                                           outside the slice or before the clock, ...)
     +-- NotFound      (also a KeyError)    404  no request / vehicle with that id
     +-- Conflict      (also a ValueError)  409  well-formed, but the current state refuses it
     |                                           (cancel after pick-up, a vehicle registered twice)
     +-- AckTimeout                         504  the repositioner did not acknowledge a tick
     +-- Busy                               503  try again in `retry_after_s` (Retry-After)

Messages name the field and the value. The store's own errors (`services.state.protocol`) pass
through unchanged; the API maps those too.
"""

from __future__ import annotations


class DispatcherError(Exception):
    """Base of every error the dispatcher service raises on purpose."""


class BadInput(DispatcherError, ValueError):
    pass


class NotFound(DispatcherError, KeyError):
    def __str__(self) -> str:  # KeyError would print the message in quotes
        return str(self.args[0]) if self.args else ""


class Conflict(DispatcherError, ValueError):
    pass


class AckTimeout(DispatcherError):
    def __init__(self, message: str, *, tick: int) -> None:
        super().__init__(message)
        self.tick = tick


class Busy(DispatcherError):
    """Not now: another call holds what this one needs; the answer says when to retry."""

    def __init__(self, message: str, *, retry_after_s: float = 1.0) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s
