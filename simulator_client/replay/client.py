"""The replay client: a scenario slice played through the dispatcher's REST API, in lockstep.

It does what the embedded loop (`simulator_client.run.embedded`) does, in the same order and with
the same world, except that assignment and repositioning happen in the services. Per batch time
t = start + 60 k (docs/SERVICES.md):
  1. `world.advance(t)`; the vehicles' reports: their events since the last report (pick-ups,
     drop-offs, repositioning ends) and each planning position the dispatcher does not have
     yet (a vehicle at rest is not reported again: it is planned as free at t);
  2. the requests with time in (t - 60, t] (and before the slice end), in scenario order;
  3. `POST /clock {now_s: t, vehicles: <1>, requests: <2>}` (one call a batch; `--sequential`
     posts 1 and 2 in their own calls first);
  4. apply the answer: `world.apply_schedules`, then (at a tick) `world.start_repositioning`.
After the last batch the world drains locally, as embedded (no clock steps), and what it did is
reported in one last bulk call; the event log, KPIs and tables come from the same `finish_run`.

Resuming (`resume=True`, `ridepool replay --resume`): a client that died leaves the run in the
store. A new one rebuilds the world to the store's clock by playing the same deterministic world
through the batches the dispatcher committed before its last one, applying the answers stored
with them (`GET /clock/answers`) instead of posting steps (its new requests are posted again:
their client request ids give back the stored ids); then it posts the last committed batch's
step again (the dispatcher answers a repeat as the first time) and goes on. The world, the log
and the reports are then those of a run that never stopped.

Ids: the world and the event log keep the scenario's request ids and dense node ids, so the log is
the embedded one; the wire carries the dispatcher's request ids and the network's external node
ids (`simulator_client.replay.wire_ids`).

Step timings: `assignment_step_s` is the dispatcher's own batch time when its answer gives one
(`duration_s` of a batch), else the client's round trip of `POST /clock`; at a tick the round trip
also holds the wait for the worker, whose part is `repositioning_step_s` when the answer gives it
(`repositioning_s`), else the tick's round trip minus the batch time.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from dispatcher.types import AssignmentConfig
from services.domain import Request, Schedule
from services.faults import fault_point
from services.ids import RequestId, VehicleId
from services.solver_counts import empty_block
from services.state.rules import settings_mismatch
from services.timefmt import format_hhmm
from simulator_client.replay.http_client import DispatcherClient, ReplayError, ReplayRefused
from simulator_client.replay.wire_ids import WireIds
from simulator_client.run.embedded import DEFAULT_MAX_DRAIN_S, finish_run, run_meta
from simulator_client.run.kpis import RunResult
from simulator_client.world.events import (
    Assigned,
    DroppedOff,
    Event,
    PickedUp,
    Reassigned,
    Rejected,
    RepositioningEnded,
    RequestReceived,
)
from simulator_client.world.world import World

if TYPE_CHECKING:
    from services.scenario import Scenario


def run_replay(
    scenario: Scenario,
    api: DispatcherClient,
    *,
    fleet_size: int,
    start_s: float,
    end_s: float,
    seed: int,
    repositioning_interval_s: float = 900.0,
    progress: bool = True,
    assignment_config: AssignmentConfig | None = None,
    repositioning_name: str = "none",
    repositioning_params: Mapping[str, Any] | None = None,
    forecast_name: str | None = None,
    max_drain_s: float = DEFAULT_MAX_DRAIN_S,
    overlap: bool = True,
    resume: bool = False,
) -> RunResult:
    """Play [start_s, end_s) of `scenario` through the dispatcher behind `api`.

    `overlap` (the fast path) makes one call a batch: `POST /clock` carrying the vehicles'
    reports and the new requests. False makes the three calls SERVICES.md lists, one after the
    other (`POST /vehicles/events`, `POST /requests/bulk`, `POST /clock`). Both give the same
    store: the reports and the new requests touch different records.

    The dispatcher (and its repositioner worker) must run the same scenario, slice and seed; the
    labels (`assignment_config`, `repositioning_*`, `forecast_name`) only go into the KPIs' meta,
    as `ridepool simulate` writes them. `resume` continues the run the services hold (see the
    module's docstring) instead of refusing a dispatcher that has run batches.
    """
    params = scenario.params
    batch_s = params.batch_interval_s
    if fleet_size < 1:
        raise ValueError(f"fleet_size must be at least 1, not {fleet_size}")
    if not end_s > start_s:
        raise ValueError(f"end_s ({end_s}) must be after start_s ({start_s})")
    per_tick = round(repositioning_interval_s / batch_s)
    world = World(
        scenario.network, fleet_size=fleet_size, params=params, start_s=start_s, seed=seed
    )
    run = _Replay(scenario, world, api, combined=overlap)
    if resume:
        replayed = run.stored_steps(run.check_resumable(start_s, end_s, repositioning_interval_s))
    else:
        run.check_fresh(start_s, end_s, repositioning_interval_s)
        replayed = []
    run.register_fleet(existing_ok=resume)
    batches = math.ceil((end_s - start_s) / batch_s) + 1  # the last one collects up to end_s
    bar = _progress_bar(batches, progress)
    try:
        for k in range(batches):
            now_s = start_s + k * batch_s
            tick = k % per_tick == 0 and now_s < end_s
            run.batch(now_s, end_s, tick=tick, stored=replayed[k] if k < len(replayed) else None)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(run.status(now_s), refresh=False)
        now_s = start_s + (batches - 1) * batch_s
        drained: list[Event] = []
        while not world.is_done() and now_s < end_s + max_drain_s:
            now_s += batch_s
            drained.extend(world.advance(now_s))
        run.events.extend(drained)
        fault_point("replay.drained", 0)
        # one last report, so the store ends as the world did (every request delivered)
        api.post_events(run._reports(run.unreported + drained))
    finally:
        if bar is not None:
            bar.close()
    meta = run_meta(  # the embedded run's meta, so the two kpis.json compare key by key
        scenario,
        fleet_size=fleet_size,
        seed=seed,
        start_s=start_s,
        end_s=end_s,
        params=params,
        config=assignment_config or AssignmentConfig(),
        repositioner=None,
        repositioning_name=repositioning_name,
        repositioning_params=repositioning_params or {},
        forecast=None,
        forecast_name=forecast_name,
        repositioning_interval_s=repositioning_interval_s,
    )
    return finish_run(
        run.events,
        world=world,
        final_s=now_s,
        scenario=scenario,
        assignment_step_s=run.assign_s,
        repositioning_step_s=run.reposition_s,
        meta=meta,
        solver=run.solver,
    )


class _Replay:
    """The mutable state of one replay: the log, the id maps, the events not yet reported."""

    def __init__(
        self,
        scenario: Scenario,
        world: World,
        api: DispatcherClient,
        *,
        combined: bool = True,
    ) -> None:
        self.scenario, self.world, self.api, self.combined = scenario, world, api, combined
        self.network = scenario.network
        self.ids = WireIds(self.network)
        self.external = self.ids.external
        self.requests = sorted(
            scenario.requests_between(world.start_s, math.inf), key=lambda r: (r.time_s, r.id)
        )
        self.next = 0
        self.events: list[Event] = world.initial_events()
        self.unreported: list[Event] = []
        """World events of the last `apply_schedules` / `start_repositioning` (reported next)."""
        self.vehicle_of: dict[RequestId, VehicleId] = {}
        self.assign_s: list[float] = []
        self.reposition_s: list[float] = []
        self.solver: dict[str, Any] = empty_block()
        """kpis.json's solver block, summed over the batches the dispatcher answered."""
        self.seen = self.assigned = 0
        self.reported: dict[int, tuple[int, float]] = {}
        """Each vehicle's planning position (dense node, time) as the dispatcher last heard it."""

    # -- set-up ----------------------------------------------------------------------------------

    def check_fresh(self, start_s: float, end_s: float, repositioning_interval_s: float) -> None:
        """The dispatcher runs in replay mode, on this replay's slice and repositioning interval
        (when its `GET /clock` says them), and has run no batch yet; else `ReplayRefused`."""
        clock = self.api.get_clock()
        mode, now_s = clock.get("mode"), clock.get("now_s")
        if mode is not None and mode != "replay":
            raise ReplayRefused(
                f"the dispatcher at {self.api.base_url} runs in {mode!r} mode; the replay needs "
                "a dispatcher in replay mode"
            )
        mine = {
            "start_s": start_s,
            "end_s": end_s,
            "repositioning_interval_s": repositioning_interval_s,
        }
        self._check_same_run(clock, mine)
        if clock.get("batch_no") is not None or (now_s is not None and now_s > start_s):
            raise ReplayRefused(
                f"the dispatcher at {self.api.base_url} has already run batches (clock "
                f"{now_s}, batch_no {clock.get('batch_no')}): replay into a fresh run "
                "(start the services with another --run, or `ridepool up --fresh`)"
            )

    def _check_same_run(self, clock: Mapping[str, Any], mine: Mapping[str, float]) -> None:
        """`ReplayRefused` naming each of `mine` that the dispatcher's clock answers otherwise."""
        theirs = {k: repr(float(clock[k])) for k in mine if clock.get(k) is not None}
        differ = settings_mismatch(
            theirs,
            {k: repr(float(v)) for k, v in mine.items()},
            who="this replay",
            theirs=f"the dispatcher at {self.api.base_url}",
        )
        if differ is not None:
            raise ReplayRefused(
                f"{differ}: replay with the dispatcher's --start, --end and "
                "--repositioning-interval-s (or start the services with the replay's)"
            )

    def check_resumable(self, start_s: float, end_s: float, repositioning_interval_s: float) -> int:
        """The dispatcher runs in replay mode on this replay's slice (`ReplayRefused` else); the
        number of batches to replay from their stored answers (those before its last one)."""
        clock = self.api.get_clock()
        mode = clock.get("mode")
        if mode is not None and mode != "replay":
            raise ReplayRefused(
                f"the dispatcher at {self.api.base_url} runs in {mode!r} mode; the replay needs "
                "a dispatcher in replay mode"
            )
        self._check_same_run(
            clock,
            {
                "start_s": start_s,
                "end_s": end_s,
                "repositioning_interval_s": repositioning_interval_s,
            },
        )
        last = clock.get("batch_no")
        return 0 if last is None else int(last)

    def stored_steps(self, count: int) -> list[dict[str, Any]]:
        """The stored answers of the first `count` batches (`ReplayError` if some are missing)."""
        out: list[dict[str, Any]] = []
        while len(out) < count:
            got = self.api.stored_answers(len(out), min(1000, count - len(out)))
            if not got:
                raise ReplayError(
                    f"the dispatcher at {self.api.base_url} has no stored answer of batch "
                    f"{len(out)} (committed by a dispatcher that did not store answers?): "
                    "cannot resume; replay into a fresh run"
                )
            out.extend(got)
        return out[:count]

    def register_fleet(self, *, existing_ok: bool = False) -> None:
        """Register the world's fleet (one call); `existing_ok`: a fleet the dispatcher holds
        already (a resumed run) is kept if its ids are this one's."""
        if existing_ok:
            have = sorted(int(v["vehicle_id"]) for v in self.api.vehicles())
            mine = sorted(int(p.id) for p in self.world.plans())
            if have and have != mine:
                raise ReplayRefused(
                    f"the dispatcher at {self.api.base_url} holds {len(have)} vehicles, not "
                    f"this replay's {len(mine)} (--fleet): cannot resume"
                )
            if have:
                for plan in self.world.plans():
                    self.reported[int(plan.id)] = (int(plan.node), plan.time_s)
                return
        items = []
        for plan in self.world.plans():
            self.reported[int(plan.id)] = (int(plan.node), plan.time_s)
            items.append(
                {
                    "vehicle_id": int(plan.id),
                    "node": self.external[plan.node],
                    "time_s": plan.time_s,
                    "capacity_seats": plan.capacity_seats,
                }
            )
        self.api.add_vehicles(items)  # one call

    # -- one batch -------------------------------------------------------------------------------

    def batch(
        self, now_s: float, end_s: float, *, tick: bool, stored: Mapping[str, Any] | None = None
    ) -> None:
        """One lockstep step; `stored`: its answer as the dispatcher stored it (a resumed run:
        nothing is posted but the new requests, again, for their ids)."""
        fault_point("replay.step.start", self._batch_no(now_s))
        world_events = self.world.advance(now_s)
        new: list[Request] = []
        while self.next < len(self.requests) and self.requests[self.next].time_s <= now_s:
            r = self.requests[self.next]
            self.next += 1
            if r.time_s < end_s:
                new.append(r)
        self.events.extend(sorted(world_events + [RequestReceived.of(r) for r in new], key=_t))
        reports = self._reports(self.unreported + world_events)
        items = self.ids.request_items(new)
        rids = [r.id for r in new]
        if stored is not None:
            self.ids.remember(rids, self.api.add_requests(items) if items else [])
            self._apply(now_s, new, dict(stored), 0.0, tick=tick)
            return
        if not self.combined:
            self.api.post_events(reports)  # step 1
            self.ids.remember(rids, self.api.add_requests(items) if items else [])  # step 2
        t0 = time.perf_counter()
        # step 3, carrying steps 1 and 2 when combined
        if self.combined:
            answer = self.api.advance_clock(now_s, vehicles=reports, requests=items or None)
            self.ids.remember(rids, answer.get("requests") or [])
        else:
            answer = self.api.advance_clock(now_s)
        round_trip_s = time.perf_counter() - t0
        fault_point("replay.step.answered", self._batch_no(now_s))
        self._apply(now_s, new, answer, round_trip_s, tick=tick)

    def _apply(
        self,
        now_s: float,
        new: list[Request],
        answer: Mapping[str, Any],
        round_trip_s: float,
        *,
        tick: bool,
    ) -> None:
        """Step 4: the answer's decisions into the log, its schedules and orders to the world."""
        new.sort(key=lambda r: r.id)
        table = self.world.active_requests()
        table.update((r.id, r) for r in new)
        assigned, batch_s, repo_s = self.ids.batches(answer, now_s, self.solver)
        schedules = self.ids.schedules(answer["schedules"])
        self.assign_s.append(round_trip_s if batch_s is None else batch_s)
        self.events.extend(self._decisions(now_s, new, assigned, schedules))
        self.unreported = self.world.apply_schedules(schedules, table)  # step 4
        self.events.extend(self.unreported)
        if tick:
            if repo_s is None:
                repo_s = max(0.0, round_trip_s - (batch_s or 0.0))
            self.reposition_s.append(repo_s)
            started = self.world.start_repositioning(self.ids.orders(answer["orders"]))
            self.events.extend(started)
            self.unreported = self.unreported + started

    def _batch_no(self, now_s: float) -> int:
        return round((now_s - self.world.start_s) / self.scenario.params.batch_interval_s)

    def _reports(self, events: Sequence[Event]) -> list[dict[str, Any]]:
        """Per vehicle: its pick-ups, drop-offs and repositioning ends, then its position.

        Only vehicles with news: a position the dispatcher already has (see `is_news`) is left
        out, and a vehicle with no events and no new position is not named.
        """
        per_vehicle: dict[int, list[dict[str, Any]]] = {}
        for e in events:
            if isinstance(e, PickedUp | DroppedOff | RepositioningEnded):
                item = self.ids.event_item(e)
                if item is not None:
                    per_vehicle.setdefault(int(e.vehicle_id), []).append(item)
        now_s = self.world.now_s
        out = []
        for plan in self.world.plans():
            vid = int(plan.id)
            items = per_vehicle.get(vid, [])
            if is_news(self.reported[vid], int(plan.node), plan.time_s, now_s):
                self.reported[vid] = (int(plan.node), plan.time_s)
                node = self.external[plan.node]
                items = [*items, {"kind": "position", "node": node, "time_s": plan.time_s}]
            if items:
                out.append({"vehicle_id": vid, "events": items})
        return out

    def _decisions(
        self,
        now_s: float,
        new: list[Request],
        assigned: Mapping[RequestId, VehicleId],
        schedules: Mapping[VehicleId, Schedule],
    ) -> list[Event]:
        """Assigned / rejected for the new requests, reassigned for moved pick-ups (as embedded)."""
        out: list[Event] = []
        new_ids = {r.id for r in new}
        for rid in sorted(assigned):
            if rid in new_ids:
                out.append(Assigned(now_s, rid, assigned[rid]))
                self.vehicle_of[rid] = assigned[rid]
        for r in new:
            if r.id not in assigned:
                out.append(Rejected(now_s, r.id))
        for vid in sorted(schedules):
            for stop in schedules[vid]:
                prev = self.vehicle_of.get(stop.request_id)
                if stop.is_pickup and prev is not None and prev != vid:
                    out.append(Reassigned(now_s, stop.request_id, vid, prev))
                    self.vehicle_of[stop.request_id] = vid
        self.seen += len(new)
        self.assigned += sum(1 for rid in assigned if rid in new_ids)
        return out

    def status(self, now_s: float) -> str:
        share = f"{100.0 * self.assigned / self.seen:.1f}%" if self.seen else "-"
        return f"{format_hhmm(now_s)} requests={self.seen} served={share}"


def is_news(last: tuple[int, float], node: int, time_s: float, now_s: float) -> bool:
    """Is the planning position (node, time_s) at `now_s` news to a dispatcher that last heard
    `last` = (node, time)? Not if it heard exactly that, nor if the vehicle rests where it was
    heard of, free since then: the dispatcher plans such a vehicle as free at the batch time
    (`VehiclePlan.at`). A world never gives a planning time before now."""
    last_node, last_s = last
    if node != last_node:
        return True
    return not (time_s == last_s or (time_s == now_s and last_s <= now_s))


def _t(event: Event) -> float:
    return event.time_s


def _progress_bar(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, file=sys.stderr, unit="batch", dynamic_ncols=True)
