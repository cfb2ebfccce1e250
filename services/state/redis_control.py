"""The Redis store's control keys: the clock, the lockstep acks, the orders stream, the run's
settings and the health keys (`RedisControl`, the base class of `RedisFleetStore`).

Each method is one call or one optimistic transaction of `redis_tx`, with the checks of
`services.state.rules`, as in `redis_store`; Redis errors are re-raised as `BackendError`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Concatenate, ParamSpec, TypeVar

import redis
from redis.client import Pipeline
from redis.exceptions import RedisError

from services.state import rules
from services.state.keys import Keys
from services.state.protocol import BackendError
from services.state.records import (
    OrderBatch,
    OrderLike,
    orders_from_json,
    orders_to_json,
    solver_from_json,
    solver_to_json,
)
from services.state.redis_codec import int_or_none, text
from services.state.redis_tx import Body, Transactions, Writer

T = TypeVar("T")
P = ParamSpec("P")
S = TypeVar("S", bound="RedisControl")


def backend(method: Callable[Concatenate[S, P], T]) -> Callable[Concatenate[S, P], T]:
    """Re-raise the method's Redis errors as `BackendError`, naming the method."""

    @functools.wraps(method)
    def wrapper(self: S, *args: P.args, **kwargs: P.kwargs) -> T:
        try:
            return method(self, *args, **kwargs)
        except RedisError as exc:
            raise BackendError(f"{method.__name__}: Redis failed: {exc}") from exc

    return wrapper


class RedisControl:
    """The control-key methods; `RedisFleetStore` sets `_r`, `keys` and `_tx`."""

    _r: redis.Redis
    keys: Keys
    _tx: Transactions

    def _atomic(self, what: str, watch: Sequence[str], body: Body[T]) -> T:
        """One transaction of `body` (see `Transactions.run`)."""
        return self._tx.run(what, watch, body)

    # -- clock and lockstep ----------------------------------------------------------------------

    @backend
    def get_clock(self) -> float | None:
        value = self._r.get(self.keys.clock)
        return None if value is None else float(value)

    @backend
    def set_clock(self, now_s: float) -> None:
        key = self.keys.clock

        def body(pipe: Pipeline) -> tuple[None, Writer | None]:
            value = pipe.get(key)
            new = rules.next_clock(None if value is None else float(value), now_s)
            if new is None:
                return None, None
            return None, lambda p: p.set(key, repr(new))

        self._atomic("set_clock", [key], body)

    @backend
    def ack_tick(self, process: str, tick: int) -> None:
        key = self.keys.ack(rules.check_process(process))

        def body(pipe: Pipeline) -> tuple[None, Writer | None]:
            value = pipe.get(key)
            new = rules.next_ack(process, None if value is None else int(value), tick)
            if new is None:
                return None, None
            return None, lambda p: p.set(key, new)

        self._atomic("ack_tick", [key], body)

    @backend
    def acked_tick(self, process: str) -> int | None:
        value = self._r.get(self.keys.ack(rules.check_process(process)))
        return None if value is None else int(value)

    # -- repositioning orders --------------------------------------------------------------------

    @backend
    def push_orders(
        self,
        tick: int,
        orders: Iterable[OrderLike],
        *,
        solver: Mapping[str, float] | None = None,
        ack: str | None = None,
    ) -> bool:
        stream_id = rules.orders_stream_id(tick)
        orders_text = orders_to_json(orders)
        solver_text = solver_to_json(solver or {})
        stream = self.keys.orders
        ack_key = None if ack is None else self.keys.ack(rules.check_process(ack))

        def body(pipe: Pipeline) -> tuple[bool, Writer | None]:
            new_ack = None
            if ack is not None and ack_key is not None:
                new_ack = rules.next_ack(ack, int_or_none(pipe.get(ack_key)), tick)
            pushed = not pipe.xrange(stream, stream_id, stream_id)
            if pushed:
                last = pipe.xrevrange(stream, count=1)
                last_tick = rules.parse_stream_id(text(last[0][0]))[0] if last else None
                rules.check_push_tick(tick, last_tick)
            if not pushed and new_ack is None:
                return False, None
            fields: dict[Any, Any] = {"tick": tick, "orders": orders_text}
            if solver:  # no field for a tick without counts (the key layout stays as it was)
                fields["solver"] = solver_text

            def write(p: Pipeline) -> None:
                if pushed:
                    p.xadd(stream, fields, id=stream_id)
                if new_ack is not None and ack_key is not None:
                    p.set(ack_key, new_ack)

            return pushed, write

        watch = [stream] if ack_key is None else [stream, ack_key]
        return self._atomic("push_orders", watch, body)

    @backend
    def read_orders(self, after_id: str | None = None) -> list[OrderBatch]:
        after = self.orders_cursor() if after_id is None else after_id
        rules.parse_stream_id(after)
        entries: Any = self._r.xrange(self.keys.orders, min=f"({after}", max="+")
        batches = []
        for entry_id, raw in entries:
            fields = {text(k): v for k, v in raw.items()}
            batches.append(
                OrderBatch(
                    text(entry_id),
                    int(fields["tick"]),
                    orders_from_json(fields["orders"]),
                    solver_from_json(fields.get("solver", b"{}")),  # absent: no counts
                )
            )
        return batches

    @backend
    def ack_orders(self, stream_id: str) -> None:
        position = rules.parse_stream_id(stream_id)
        keys = self.keys

        def body(pipe: Pipeline) -> tuple[None, Writer | None]:
            if not pipe.xrange(keys.orders, stream_id, stream_id):
                raise ValueError(f"ack_orders: stream_id={stream_id!r} is not in the orders stream")
            current = pipe.get(keys.orders_cursor)
            if current is not None and position <= rules.parse_stream_id(text(current)):
                return None, None
            return None, lambda p: p.set(keys.orders_cursor, stream_id)

        self._atomic("ack_orders", [keys.orders_cursor], body)

    @backend
    def orders_cursor(self) -> str:
        value = self._r.get(self.keys.orders_cursor)
        return rules.START_CURSOR if value is None else text(value)

    # -- the run's settings ----------------------------------------------------------------------

    @backend
    def claim_run(self, settings: Mapping[str, str]) -> dict[str, str]:
        """WATCH the run's hash, read it, and write the names of `settings` it lacks in the
        MULTI/EXEC: of two claims at once one EXEC aborts, and that claim reads again (so a
        stored value is never overwritten, and a claim's names are added together or not)."""
        mine = rules.check_run_settings(settings)
        key = self.keys.run

        def body(pipe: Pipeline) -> tuple[dict[str, str], Writer | None]:
            stored = {text(k): text(v) for k, v in pipe.hgetall(key).items()}
            new = {k: v for k, v in mine.items() if k not in stored}
            if not new:
                return stored, None
            if not stored:
                new = {**mine, rules.INCARNATION: rules.new_incarnation()}
            return {**new, **stored}, lambda p: p.hset(key, mapping=new)

        self._tx.incarnation = None  # (re)joining: the claim itself checks nothing
        stored = self._tx.run("claim_run", [key], body)
        self._tx.incarnation = stored.get(rules.INCARNATION)
        left_ms = int(self._r.pttl(key))
        if left_ms > 0:  # joining a finished run: its keys expire, so do the ones we write
            from services.state.runs import expiry_ms

            self._tx.expire_at_ms = expiry_ms(self._r, left_ms / 1000.0)
        return stored

    @backend
    def expire_run(self, keep_s: float) -> int:
        """The run finished: every key of it expires `keep_s` from now, and so does every key
        a later write of this store touches; how many keys got the time."""
        from services.state.runs import expire_run, expiry_ms

        at_ms = expiry_ms(self._r, keep_s)
        self._tx.expire_at_ms = at_ms  # first: a write racing the sweep gets the time either way
        return expire_run(self._r, rules.run_name(self.keys.prefix), at_ms)

    @backend
    def check_run(self) -> None:
        if self._tx.incarnation is not None:
            self._tx.check_run(self._r.hget(self.keys.run, rules.INCARNATION))

    @backend
    def run_settings(self) -> dict[str, str]:
        stored = {text(k): text(v) for k, v in self._r.hgetall(self.keys.run).items()}
        if self._tx.incarnation is not None:
            self._tx.check_run(stored.get(rules.INCARNATION))
        return stored

    # -- health ----------------------------------------------------------------------------------

    @backend
    def heartbeat(self, process: str, *, ttl_s: float) -> None:
        ttl_ms = max(1, round(rules.check_ttl(ttl_s) * 1000.0))
        key = self.keys.health(rules.check_process(process))
        if self._tx.incarnation is None:
            self._r.set(key, "1", px=ttl_ms)
            return
        # checked: a heartbeat does not write into a store that lost the run
        self._atomic("heartbeat", [], lambda pipe: (None, lambda p: p.set(key, "1", px=ttl_ms)))

    @backend
    def alive(self, process: str) -> bool:
        return bool(self._r.exists(self.keys.health(rules.check_process(process))))
