"""The embedded runner: world, dispatcher and repositioner in one process, in lockstep.

Batches run at start_s + k * batch interval. Each batch moves the world up to its time, hands the
requests that arrived since the previous batch (time in (previous batch, this batch], and in
[start_s, end_s)) to the assignment function, and applies the new schedules. Every repositioning
interval (at start_s + j * interval, while before end_s) the repositioner then sees a snapshot
and its orders are applied; its generator is derived from (seed, "repositioning", j). After
end_s no request is accepted and the world runs until every vehicle has finished (bounded).

Only the step timings read the clock (`time.perf_counter`, less the kernels' compiling and cache
loading: `services.step_clock`); they go into the timing KPIs alone, so the same inputs and seed
give the same events and KPIs.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dispatcher.types import AssignmentConfig, BatchInput, BatchResult
from repositioner.base import Context, call_counted, recent_since_s
from services.domain import Request
from services.ids import NodeId, RequestId, VehicleId
from services.rng import derive_rng
from services.solver_counts import empty_block, merge
from services.step_clock import compiled_s, step_seconds, step_started
from services.timefmt import format_hhmm
from simulator_client.run.kpis import (
    RunResult,
    compute_kpis,
    fleet_state_table,
    peak_memory_mb,
    zone_table,
)
from simulator_client.run.rules import rules_record
from simulator_client.world.events import Assigned, Event, Reassigned, Rejected, RequestReceived
from simulator_client.world.world import World

if TYPE_CHECKING:
    from repositioner.base import Forecast, Repositioner
    from services.domain import ServiceParams
    from services.scenario import Scenario

AssignFn = Callable[..., BatchResult]
"""`assign(inp, *, timing, params, config) -> BatchResult`, as `dispatcher.batch.assign_batch`."""

DEFAULT_MAX_DRAIN_S = 4 * 3600.0
"""How long after end_s the world may run to let vehicles finish (a safety bound)."""


def run_embedded(
    scenario: Scenario,
    *,
    fleet_size: int,
    repositioner: Repositioner | None,
    forecast: Forecast | None,
    assignment_config: AssignmentConfig,
    start_s: float,
    end_s: float,
    seed: int,
    repositioning_interval_s: float = 900.0,
    progress: bool = True,
    assign: AssignFn | None = None,
    repositioning_name: str | None = None,
    repositioning_params: Mapping[str, Any] | None = None,
    forecast_name: str | None = None,
    max_drain_s: float = DEFAULT_MAX_DRAIN_S,
    start_nodes: Sequence[NodeId] | None = None,
    rules_profile: str = "paper",
    initial_positions: Path | None = None,
    fleet_placement: str = "uniform",
) -> RunResult:
    """Simulate [start_s, end_s) of `scenario` with `fleet_size` vehicles; events, KPIs, tables.

    `assign` defaults to `dispatcher.batch.assign_batch`. `repositioner=None` runs without
    repositioning. The `*_name` / `repositioning_params` arguments only label the KPIs.
    `start_nodes`: the fleet's start nodes (default: seeded, `world.initial_nodes`).
    """
    params = scenario.params
    batch_s = params.batch_interval_s
    _check_run_args(fleet_size, start_s, end_s, batch_s, repositioning_interval_s)
    if assign is None:
        from dispatcher.batch import assign_batch  # imported here: it pulls in the solver

        assign = assign_batch
    world = World(
        scenario.network,
        fleet_size=fleet_size,
        params=params,
        start_s=start_s,
        seed=seed,
        start_nodes=start_nodes,
    )
    run = _Loop(scenario, world, assign, assignment_config, repositioner, forecast, seed)
    batches = math.ceil((end_s - start_s) / batch_s) + 1  # the last one collects up to end_s
    per_tick = round(repositioning_interval_s / batch_s)
    bar = _progress_bar(batches, progress)
    try:
        for k in range(batches):
            now_s = start_s + k * batch_s
            run.batch(now_s, end_s)
            tick = repositioner is not None and k % per_tick == 0 and now_s < end_s
            if tick:
                run.reposition(k // per_tick, repositioning_interval_s)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(run.status(now_s), refresh=False)
        now_s = start_s + (batches - 1) * batch_s
        while not world.is_done() and now_s < end_s + max_drain_s:
            now_s += batch_s
            run.events.extend(world.advance(now_s))
    finally:
        if bar is not None:
            bar.close()
    meta = run_meta(
        scenario,
        fleet_size=fleet_size,
        seed=seed,
        start_s=start_s,
        end_s=end_s,
        params=params,
        config=assignment_config,
        repositioner=repositioner,
        repositioning_name=repositioning_name,
        repositioning_params=repositioning_params,
        forecast=forecast,
        forecast_name=forecast_name,
        repositioning_interval_s=repositioning_interval_s,
        rules_profile=rules_profile,
        initial_positions=initial_positions,
        fleet_placement=fleet_placement,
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


def finish_run(
    events: list[Event],
    *,
    world: World,
    final_s: float,
    scenario: Scenario,
    assignment_step_s: list[float],
    repositioning_step_s: list[float],
    meta: Mapping[str, Any],
    solver: Mapping[str, Any] | None = None,
) -> RunResult:
    """KPIs and tables of a finished event log of `world` (shared with the replay client);
    `meta` gains the count of vehicles the drain left unfinished, the KPIs the `solver` block
    (`services.solver_counts`; every count zero if None)."""
    zoning = scenario.zoning
    return RunResult(
        events=events,
        kpis=compute_kpis(
            events,
            fleet_size=world.fleet_size,
            final_s=final_s,
            assignment_step_s=assignment_step_s,
            repositioning_step_s=repositioning_step_s,
            meta={
                **meta,
                "unfinished_vehicles": world.busy_vehicles(),
                "routing": scenario.network.routing,
                "peak_memory_mb": peak_memory_mb(),
                "kernel_compile_s": compiled_s(),
            },
            solver=merge(empty_block(), solver or {}),
        ),
        fleet_states=fleet_state_table(
            events,
            capacity_seats=world.params.capacity_seats,
            start_s=world.start_s,
            final_s=final_s,
        ),
        zones=zone_table(
            events,
            zone_of_node=zoning.zone_of_node,
            zone_count=zoning.zone_count,
            final_s=final_s,
            centroids=getattr(zoning, "centroids", None),
        ),
        scenario=scenario,
    )


class _Loop:
    """The mutable state of one embedded run: the log, pending requests, step timings."""

    def __init__(
        self,
        scenario: Scenario,
        world: World,
        assign: AssignFn,
        config: AssignmentConfig,
        repositioner: Repositioner | None,
        forecast: Forecast | None,
        seed: int,
    ) -> None:
        self.scenario, self.world, self.assign, self.config = scenario, world, assign, config
        self.repositioner, self.forecast, self.seed = repositioner, forecast, seed
        self.timing = world.timing
        self.requests = sorted(
            scenario.requests_between(world.start_s, math.inf), key=lambda r: (r.time_s, r.id)
        )
        self.next = 0
        """Index in `requests` of the first request not yet handed to a batch."""
        self.events: list[Event] = world.initial_events()
        self.rejected_since_last: list[Request] = []
        self.assign_s: list[float] = []
        self.reposition_s: list[float] = []
        self.seen = self.assigned = 0
        self.solver: dict[str, Any] = empty_block()
        """The solver block of kpis.json, summed over the batches and repositioning calls."""
        self.vehicle_of: dict[RequestId, VehicleId] = {}
        """The vehicle each assigned request was last given to."""

    def batch(self, now_s: float, end_s: float) -> None:
        world_events = self.world.advance(now_s)
        new: list[Request] = []
        while self.next < len(self.requests) and self.requests[self.next].time_s <= now_s:
            r = self.requests[self.next]
            self.next += 1
            if r.time_s < end_s:
                new.append(r)
        arrivals: list[Event] = [RequestReceived.of(r) for r in new]
        self.events.extend(sorted(world_events + arrivals, key=lambda e: e.time_s))
        new.sort(key=lambda r: r.id)
        table = self.world.active_requests()
        table.update((r.id, r) for r in new)
        inp = BatchInput(now_s=now_s, vehicles=self.world.plans(), new_requests=new, requests=table)
        started = step_started()
        result = self.assign(
            inp, timing=self.timing, params=self.scenario.params, config=self.config
        )
        self.assign_s.append(step_seconds(started))
        merge(self.solver, result.stats.solver_counts())
        self.events.extend(self._decisions(now_s, new, result))
        self.events.extend(self.world.apply_schedules(result.schedules, table))

    def _decisions(self, now_s: float, new: list[Request], result: BatchResult) -> list[Event]:
        """Assigned / rejected for the new requests, reassigned for moved pick-ups."""
        out: list[Event] = []
        new_ids = {r.id for r in new}
        for rid in sorted(result.assigned):
            if rid in new_ids:  # the contract names only new requests; moved ones are found below
                out.append(Assigned(now_s, rid, result.assigned[rid]))
                self.vehicle_of[rid] = result.assigned[rid]
        for r in new:  # not assigned in its first batch: rejected (also if the result forgot it)
            if r.id not in result.assigned:
                out.append(Rejected(now_s, r.id))
                self.rejected_since_last.append(r)
        for vid in sorted(result.schedules):
            for stop in result.schedules[vid]:
                prev = self.vehicle_of.get(stop.request_id)
                if stop.is_pickup and prev is not None and prev != vid:
                    out.append(Reassigned(now_s, stop.request_id, vid, prev))
                    self.vehicle_of[stop.request_id] = vid
        self.seen += len(new)
        self.assigned += sum(1 for rid in result.assigned if rid in new_ids)
        return out

    def reposition(self, tick: int, interval_s: float) -> None:
        assert self.repositioner is not None
        now_s = self.world.now_s
        since_s = recent_since_s(now_s, interval_s)
        recent = [r for r in self.requests[: self.next] if since_s <= r.time_s < now_s]
        snapshot = self.world.snapshot(
            rejected_since_last=self.rejected_since_last, recent_requests=recent
        )
        context = Context(self.scenario.network, self.scenario.zoning, self.scenario.params)
        rng = derive_rng(self.seed, "repositioning", tick)
        started = step_started()
        orders, counts = call_counted(
            self.repositioner,
            snapshot,
            self.forecast,  # type: ignore[arg-type]
            context,
            rng,
        )
        self.reposition_s.append(step_seconds(started))
        merge(self.solver, counts)
        self.events.extend(self.world.start_repositioning(orders))
        self.rejected_since_last = []

    def status(self, now_s: float) -> str:
        # "served" here is the share assigned so far: an assignment is a commitment to serve
        share = f"{100.0 * self.assigned / self.seen:.1f}%" if self.seen else "-"
        return f"{format_hhmm(now_s)} requests={self.seen} served={share}"


def _check_run_args(
    fleet_size: int, start_s: float, end_s: float, batch_s: float, interval_s: float
) -> None:
    if fleet_size < 1:
        raise ValueError(f"fleet_size must be at least 1, not {fleet_size}")
    if not end_s > start_s:
        raise ValueError(f"end_s ({end_s}) must be after start_s ({start_s})")
    if batch_s <= 0:
        raise ValueError(f"batch_interval_s must be positive, not {batch_s}")
    ratio = interval_s / batch_s
    if interval_s <= 0 or abs(ratio - round(ratio)) > 1e-9:
        raise ValueError(
            f"repositioning_interval_s ({interval_s}) must be a positive multiple of the batch "
            f"interval ({batch_s})"
        )


def _progress_bar(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, file=sys.stderr, unit="batch", dynamic_ncols=True)


def run_meta(
    scenario: Scenario,
    *,
    fleet_size: int,
    seed: int,
    start_s: float,
    end_s: float,
    params: ServiceParams,
    config: AssignmentConfig,
    repositioner: Repositioner | None,
    repositioning_name: str | None,
    repositioning_params: Mapping[str, Any] | None,
    forecast: Forecast | None,
    forecast_name: str | None,
    repositioning_interval_s: float,
    rules_profile: str = "paper",
    initial_positions: Path | None = None,
    fleet_placement: str = "uniform",
) -> dict[str, Any]:
    """The labels of a run in kpis.json (scenario, fleet, seed, parameters, the rules in
    force); shared by the embedded runner and the replay client so their kpis.json compare key
    by key."""
    if repositioning_name is None:
        repositioning_name = "none" if repositioner is None else _name_of(repositioner)
    if forecast_name is None:
        forecast_name = "none" if forecast is None else _name_of(forecast)
    if repositioning_params is None and is_dataclass(repositioner):
        repositioning_params = asdict(repositioner)  # type: ignore[arg-type]
        # an execution detail, not a parameter: results do not depend on the worker count
        repositioning_params.pop("workers", None)
    return {
        "scenario": scenario.name,
        "fleet": fleet_size,
        "seed": seed,
        "start_s": start_s,
        "end_s": end_s,
        "params": asdict(params),
        "assignment_config": asdict(config),
        "repositioning": repositioning_name,
        "repositioning_params": dict(repositioning_params or {}),
        "repositioning_interval_s": repositioning_interval_s,
        "forecast": forecast_name,
        "rules": rules_record(rules_profile, params, config, initial_positions, fleet_placement),
    }


def _name_of(obj: Any) -> str:
    name = getattr(obj, "name", None) or getattr(obj, "__name__", None)
    return str(name) if name else type(obj).__name__
