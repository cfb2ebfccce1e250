"""The assignment ILP's model, written straight into its proto (`dispatcher.ilp.build_model`).

`build_model` must produce exactly the `CpModelProto` that the plain `CpModel` API builds one
call at a time (`reference_model` below: the variables, constraints, objective and hint of eq.
6–10, in the same order), so that CP-SAT sees the same model and returns the same answer.
Compared on an empty batch, on random bundle sets (made here, with the corner cases: mandatory
requests, the current bundle anywhere or absent, zero and negative costs, costs on a rounding
tie, requests no bundle holds) and on random grid batches enumerated by `fleet_bundles`
(`test_bundle_kernel.random_batch`), with and without reassignment.
"""

from __future__ import annotations

import random
from dataclasses import replace

import pytest
from ortools.sat.python import cp_model
from test_bundle_kernel import grid_bundles

from dispatcher.bundles import Bundle, BundleList, VehicleBundles
from dispatcher.ilp import OBJECTIVE_SCALE, _solve, build_model, current_choice, solve_assignment
from services.ids import RequestId, VehicleId


def reference_model(per_vehicle, *, new_requests, assigned_requests) -> cp_model.CpModel:
    """Eq. 6–10 built with the ordinary `CpModel` calls, one variable at a time."""
    model = cp_model.CpModel()
    hint = {}  # each vehicle's first bundle flagged current (`current_choice`, written out)
    for vb in per_vehicle:
        flagged = [m for m, b in enumerate(vb.bundles) if b.is_current]
        if flagged:
            hint[vb.vehicle_id] = flagged[0]
    by_request: dict[RequestId, list[cp_model.IntVar]] = {}
    terms = []
    for vb in per_vehicle:
        zs = []
        for m, b in enumerate(vb.bundles):
            z = model.new_bool_var(f"z_{vb.vehicle_id}_{m}")
            model.add_hint(z, hint.get(vb.vehicle_id) == m)
            terms.append(round(b.objective_s * OBJECTIVE_SCALE) * z)
            zs.append(z)
            for rid in b.request_ids:
                by_request.setdefault(rid, []).append(z)
        if vb.mandatory_ids:
            model.add_exactly_one(zs)
        else:
            model.add_at_most_one(zs)
    for rid in sorted(set(new_requests)):
        if rid in by_request:
            model.add_at_most_one(by_request[rid])
    for rid in sorted(set(assigned_requests)):
        model.add_exactly_one(by_request.get(rid, []))
    model.minimize(sum(terms))
    return model


def random_bundles(seed: int):
    """(per_vehicle, new request ids, assigned request ids) of a made-up batch."""
    rng = random.Random(seed)
    ids = list(range(rng.randint(1, 12)))
    per_vehicle = []
    assigned: list[int] = []
    for vid in sorted(rng.sample(range(100), rng.randint(1, 8))):
        free = [r for r in ids if r not in assigned]
        must = tuple(sorted(rng.sample(free, min(len(free), rng.choice((0, 0, 1, 2))))))
        assigned += must
        bundles = []
        count = rng.randint(1, 6)
        current = rng.choice([*range(count), None])  # anywhere, or none: no hint of 1
        for m in range(count):
            extra = rng.sample(ids, min(len(ids), rng.randint(0, 3)))
            rids = tuple(sorted(set(must) | set(extra)))
            # costs: plain, zero, negative, and on a rounding tie (x.x5 s: round half to even)
            value = rng.choice((rng.uniform(-900.0, 900.0), 0.0, -0.04, 0.25, 12.35, -7.05))
            key = tuple(r for r in rids if r not in must)
            bundles.append(Bundle(VehicleId(vid), rids, key, 0.0, value, m == current))
        per_vehicle.append(VehicleBundles(VehicleId(vid), tuple(bundles), must))
    new = [r for r in ids if r not in assigned and rng.random() < 0.7]
    new += rng.sample(new, min(2, len(new)))  # duplicates: one constraint each all the same
    assigned += [max(ids) + 1] * (rng.random() < 0.2)  # held by no bundle: an empty exactly-one
    return per_vehicle, new, assigned


def grid_batch(seed: int, reassign: bool):
    _tm, vehicles, requests, per_vehicle = grid_bundles(seed, reassign)
    assigned = sorted(s.request_id for v in vehicles for s in v.schedule if s.is_pickup)
    new = sorted(rid for rid in requests if rid < 100)  # random_batch: new ids 0..7
    return per_vehicle, new, assigned


CASES = (
    [("empty", 0, False)]
    + [("made-up", seed, False) for seed in range(40)]
    + [("grid", seed, reassign) for seed in range(8) for reassign in (False, True)]
)


def case(kind: str, seed: int, reassign: bool):
    if kind == "empty":
        return [], [0, 1], []
    return random_bundles(seed) if kind == "made-up" else grid_batch(seed, reassign)


@pytest.mark.parametrize(("kind", "seed", "reassign"), CASES)
def test_the_bulk_model_is_the_reference_models_proto(kind: str, seed: int, reassign: bool):
    per_vehicle, new, assigned = case(kind, seed, reassign)
    built = build_model(per_vehicle, new_requests=new, assigned_requests=assigned)
    ref = reference_model(per_vehicle, new_requests=new, assigned_requests=assigned)
    assert str(built.model.proto) == str(ref.proto)
    assert [(v, m) for v, m in zip(built.vehicle_of, built.bundle_of, strict=True)] == [
        (vb.vehicle_id, m) for vb in per_vehicle for m in range(len(vb.bundles))
    ]


@pytest.mark.parametrize(("kind", "seed", "reassign"), CASES[::3])
def test_solve_assignment_answers_what_the_reference_model_answers(kind, seed, reassign):
    per_vehicle, new, assigned = case(kind, seed, reassign)
    sol = solve_assignment(per_vehicle, new_requests=new, assigned_requests=assigned,
                           time_limit_s=10.0)  # fmt: skip
    ref = reference_model(per_vehicle, new_requests=new, assigned_requests=assigned)
    status, solver = _solve(ref, 10.0, 0)  # the same parameters, on the reference proto
    if status == cp_model.OPTIMAL:
        assert sol.status == "OPTIMAL"
        zs = [(vb.vehicle_id, m) for vb in per_vehicle for m in range(len(vb.bundles))]
        assert sol.chosen == dict(zs[k] for k, x in enumerate(solver.response_proto.solution) if x)
    else:
        assert status == cp_model.INFEASIBLE and sol.status == "FALLBACK:INFEASIBLE"
        assert sol.chosen == current_choice(per_vehicle)


@pytest.mark.parametrize(("seed", "reassign"), [(s, r) for s in range(8) for r in (False, True)])
def test_fleet_bundles_lists_build_what_their_bundles_build(seed: int, reassign: bool):
    """`fleet_bundles`' lazy lists (read as columns) and tuples of the same bundles: one model."""
    per_vehicle, new, assigned = grid_batch(seed, reassign)
    assert all(isinstance(vb.bundles, BundleList) for vb in per_vehicle)
    as_tuples = [replace(vb, bundles=tuple(vb.bundles)) for vb in per_vehicle]
    fresh, _, _ = grid_batch(seed, reassign)  # no bundle made yet
    built = build_model(fresh, new_requests=new, assigned_requests=assigned)
    plain = build_model(as_tuples, new_requests=new, assigned_requests=assigned)
    assert str(built.model.proto) == str(plain.model.proto)
    assert current_choice(fresh) == current_choice(as_tuples) == built.current
    assert fresh == as_tuples
