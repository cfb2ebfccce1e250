"""Every Redis key name of the fleet store, under one prefix per run.

Several runs share a server by taking different prefixes (`Keys.for_run("exp-7")` gives
`ridepool:exp-7`). One run's prefix must not be another's followed by ':' (`ridepool:a` and
`ridepool:a:b`), or deleting `ridepool:a:*` would take the other run's keys too; `for_run`
refuses a ':' in the run name for that reason. Layout (`{p}` is the prefix):

    {p}:request:{id}            hash   json (the RequestRecord), status, client_request_id,
                                       revision (1 when added, + 1 on every write)
    {p}:requests:{status}       zset   request ids in that status, score = id (id order)
    {p}:request_revisions       hash   request id -> its revision (written with the request):
                                       what get_requests() reads to fetch only changed records
    {p}:request_counter         string INCR counter behind next_request_id()
    {p}:client:{client_id}      string request id stored under that client request id
    {p}:vehicle:{id}            string json (the VehicleRecord, with its revision)
    {p}:vehicles                zset   vehicle ids, score = id (id order)
    {p}:vehicle_revisions       hash   vehicle id -> its revision (written with the vehicle):
                                       the key every vehicle write WATCHes and checks, and
                                       what vehicles() reads to fetch only changed records
    {p}:batch:{n}               string batch n's answer (json), written with the batch: present
                                       once batch n is committed ("1" if stored without one)
    {p}:tick:{j}                string tick j's answer (json: the orders applied), written with
                                       the vehicles it sent: present once tick j is applied
    {p}:step                    string the last lockstep step answered: "from_s now_s" (reprs)
    {p}:clock                   string simulation clock, float repr
    {p}:ack:{process}           string last tick the process acknowledged
    {p}:orders                  stream orders per tick: entry id "{tick}-1", fields tick, orders
    {p}:orders:cursor           string the dispatcher's position in {p}:orders
    {p}:health:{process}        string heartbeat, SET with PX (expires by itself)
    {p}:run                     hash   the run's settings (name -> str value), written once, whole,
                                       by the first claim_run (WATCH, MULTI/EXEC), never changed;
                                       with the run's random `incarnation`, which every write of
                                       a store that claimed the run WATCHes and checks
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_PREFIX = re.compile(r"[A-Za-z0-9_.:{}-]+")
_RUN = re.compile(r"[A-Za-z0-9_.{}-]+")
DEFAULT_PREFIX = "ridepool:default"
RESERVED_RUNS = frozenset({"tokens"})


@dataclass(frozen=True, slots=True)
class Keys:
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        # no glob characters, so f"{prefix}:*" matches this run's keys and nothing else
        if not _PREFIX.fullmatch(self.prefix) or self.prefix.endswith(":"):
            raise ValueError(
                f"prefix={self.prefix!r}: use A-Z a-z 0-9 _ . : {{ }} - and no trailing ':'"
            )

    @staticmethod
    def for_run(run: str) -> Keys:
        if ":" in run:
            raise ValueError(f"run={run!r}: a run name may not contain ':'")
        if not _RUN.fullmatch(run):
            raise ValueError(f"run={run!r}: a run name is one or more of A-Z a-z 0-9 _ . {{ }} -")
        if run in RESERVED_RUNS:  # ridepool:tokens holds the API tokens (services.state.tokens)
            raise ValueError(f"run={run!r}: the name is reserved; choose another")
        return Keys(f"ridepool:{run}")

    @property
    def pattern(self) -> str:
        """SCAN pattern of every key of this prefix (to inspect or delete a run)."""
        return f"{self.prefix}:*"

    def request(self, request_id: int) -> str:
        return f"{self.prefix}:request:{int(request_id)}"

    def requests_in(self, status: str) -> str:
        return f"{self.prefix}:requests:{status}"

    @property
    def request_revisions(self) -> str:
        return f"{self.prefix}:request_revisions"

    @property
    def request_counter(self) -> str:
        return f"{self.prefix}:request_counter"

    def client(self, client_request_id: str) -> str:
        return f"{self.prefix}:client:{client_request_id}"

    def vehicle(self, vehicle_id: int) -> str:
        return f"{self.prefix}:vehicle:{int(vehicle_id)}"

    @property
    def vehicles(self) -> str:
        return f"{self.prefix}:vehicles"

    @property
    def vehicle_revisions(self) -> str:
        return f"{self.prefix}:vehicle_revisions"

    def batch(self, batch_no: int) -> str:
        return f"{self.prefix}:batch:{int(batch_no)}"

    def tick(self, tick: int) -> str:
        return f"{self.prefix}:tick:{int(tick)}"

    @property
    def step(self) -> str:
        return f"{self.prefix}:step"

    @property
    def clock(self) -> str:
        return f"{self.prefix}:clock"

    def ack(self, process: str) -> str:
        return f"{self.prefix}:ack:{process}"

    @property
    def orders(self) -> str:
        return f"{self.prefix}:orders"

    @property
    def orders_cursor(self) -> str:
        return f"{self.prefix}:orders:cursor"

    @property
    def run(self) -> str:
        return f"{self.prefix}:run"

    def health(self, process: str) -> str:
        return f"{self.health_prefix}{process}"

    @property
    def health_prefix(self) -> str:
        """The start of every heartbeat key (they keep their own time to live)."""
        return f"{self.prefix}:health:"
