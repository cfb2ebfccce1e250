"""`StreamHub`: one producer fed by the batch listener, fanned out to bounded client queues.

    batch thread          event loop                               clients
    on_batch(event) --call_soon_threadsafe--> events queue --> produce(): read the store (in a
    (O(1), never blocks)  (bounded: a full one drops the event)    thread), one JSON text -->
                                                                   each client's queue (bounded:
                                                                   a full one drops the client)

The batch only pays for `call_soon_threadsafe`: a slow reader fills its own queue and is dropped
(its stream ends; an `EventSource` reconnects and starts again from a snapshot), and the
producer reads the store only while somebody listens. A new client gets a snapshot of the
current state first (`subscribe`).
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass, field
from typing import Any

import orjson

from dispatcher.api.fleet_message import MessageBuilder, Picture
from dispatcher.service import DispatcherCore
from dispatcher.service.events import BatchEvent
from services.state.records import RequestStatus

log = logging.getLogger(__name__)

CLIENT_QUEUE = 32
"""Messages a client may fall behind by before it is dropped."""
EVENT_QUEUE = 256
"""Batch events waiting for the producer; beyond, an event is dropped (the next message still
carries the whole picture)."""
OPEN = (RequestStatus.PENDING, RequestStatus.ASSIGNED, RequestStatus.PICKED_UP)

Item = tuple[str, str] | None
"""(event name, JSON text); None ends the client's stream."""


@dataclass(eq=False)
class Client:
    queue: asyncio.Queue[Item]
    dropped: bool = False


@dataclass
class HubStats:
    messages: int = 0
    clients_dropped: int = 0
    events_dropped: int = 0
    last_size_bytes: int = 0


@dataclass(eq=False)
class StreamHub:
    core: DispatcherCore
    client_queue: int = CLIENT_QUEUE
    stats: HubStats = field(default_factory=HubStats)

    def __post_init__(self) -> None:
        zone_of_node = self.core.scenario.zoning.zone_of_node
        self.builder = MessageBuilder(self.core.network, zone_of_node)
        self.clients: set[Client] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._events: asyncio.Queue[BatchEvent | None] | None = None
        self._task: asyncio.Task[None] | None = None
        self.last_orders: list[dict[str, Any]] = []
        """The last set of orders applied, as messages list them (a snapshot shows them)."""

    def start(self) -> None:
        """In the event loop: start the producer and listen to the batches."""
        self._loop = asyncio.get_running_loop()
        self._events = asyncio.Queue(EVENT_QUEUE)
        self._task = self._loop.create_task(self._produce(), name="stream-producer")
        self.core.add_batch_listener(self.on_batch)

    async def close(self) -> None:
        """End every client's stream and the producer."""
        self._end_all()
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    def end_streams(self) -> None:
        """From any thread: end every client's stream (before a server stops)."""
        if self._loop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._end_all)

    def _end_all(self) -> None:
        for client in list(self.clients):
            self._drop(client, counted=False)

    # -- the batch's side ------------------------------------------------------------------------

    def on_batch(self, event: BatchEvent) -> None:
        """The batch listener (in the batch's thread): hand the event to the loop, nothing else."""
        loop = self._loop
        if loop is None or (not self.clients and event.decisions is not None):
            return  # nobody listens: the batch pays nothing more (orders: kept for snapshots)
        try:
            loop.call_soon_threadsafe(self._enqueue, event)
        except RuntimeError:  # the loop closed (shutdown)
            pass

    def _enqueue(self, event: BatchEvent) -> None:
        assert self._events is not None
        try:
            self._events.put_nowait(event)
        except asyncio.QueueFull:
            self.stats.events_dropped += 1
            log.warning("stream: the producer is behind; batch %d not sent", event.batch_no)

    # -- the producer ----------------------------------------------------------------------------

    async def _produce(self) -> None:
        assert self._events is not None
        while True:
            event = await self._events.get()
            if event is None:
                continue
            kind = "batch" if event.decisions is not None else "orders"
            try:
                if not self.clients:
                    if kind == "orders":
                        await asyncio.to_thread(self._keep_orders, event)
                    continue
                text = await asyncio.to_thread(self.build, kind, event)
            except Exception:  # a failed read: skip this message, the next one has it all
                log.exception("stream: message of batch %d not built", event.batch_no)
                continue
            self._fan_out(kind, text)

    def picture(self) -> Picture:
        core = self.core
        clock = core.clock()
        requests = [r for status in OPEN for r in core.store.requests(status)]
        requests.sort(key=lambda r: r.id)
        return Picture(
            clock={
                "now_s": clock.now_s,
                "mode": clock.mode,
                "batch_no": clock.batch_no,
                "start_s": clock.start_s,
                "end_s": clock.end_s,
                "repositioning_interval_s": clock.repositioning_interval_s,
            },
            vehicles=core.vehicles(),
            requests=requests,
            counts=core.counters.snapshot().requests,
        )

    def _keep_orders(self, event: BatchEvent) -> None:
        self.last_orders = self.builder.orders(event.orders, self.core.vehicles())

    def build(self, kind: str, event: BatchEvent | None) -> str:
        """One message's JSON text (reads the store: call it off the event loop)."""
        picture = self.picture()
        orders = self.last_orders
        if event is not None:
            orders = self.builder.orders(event.orders, picture.vehicles)
            if event.orders:
                self.last_orders = orders
        message = self.builder.message(kind, picture, event, orders)
        text = orjson.dumps(message, option=orjson.OPT_NON_STR_KEYS).decode()
        self.stats.last_size_bytes = len(text)
        return text

    def _fan_out(self, kind: str, text: str) -> None:
        self.stats.messages += 1
        for client in list(self.clients):
            try:
                client.queue.put_nowait((kind, text))
            except asyncio.QueueFull:
                self._drop(client)

    def _drop(self, client: Client, *, counted: bool = True) -> None:
        """End a client's stream: its queue emptied, then the end mark."""
        self.clients.discard(client)
        if client.dropped:
            return
        client.dropped = True
        if counted:
            self.stats.clients_dropped += 1
            log.info("stream: a client fell %d messages behind; dropped", self.client_queue)
        while not client.queue.empty():
            client.queue.get_nowait()
        client.queue.put_nowait(None)

    # -- the clients' side -----------------------------------------------------------------------

    async def subscribe(self) -> Client:
        """A new client, its queue holding a snapshot of the current state."""
        text = await asyncio.to_thread(self.build, "snapshot", None)
        client = Client(asyncio.Queue(self.client_queue))
        client.queue.put_nowait(("snapshot", text))
        self.clients.add(client)
        return client

    def unsubscribe(self, client: Client) -> None:
        self.clients.discard(client)
