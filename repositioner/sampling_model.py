"""The two-stage sampling ILP (ALGORITHMS.md "Sampling", paper eq. 11–18) as a sparse integer model.

Pure (no solver): `build_model` writes the model, `read_solution` turns solver values into moves
and tour choices; `repositioner.sampling_ilp` solves it. The model is the one of ALGORITHMS.md:
first-stage moves θ_do (d -> o now; θ_oo = vehicles that stay and serve a tour in their zone),
future moves θ̃_sTdo (T ≥ 1), tour choices φ_sjTd allowed only where start(T) + c_{d,o_j} ≤ τ_j
(the set A(t)); objective and constraints 1–4 as written there ("≤" carrying, one sub-tour per
tour, supply now, supply later A_sTo with all its terms: tours counted where they *end*, from the
bin after; vehicles sent *into* a zone counted there; every zone in every bin).

Exact aggregation of φ. Its zone index d appears only in constraint 1; the objective and
constraints 2 and 4 see only y_sjT = Σ_d φ_sjTd. For one (s, T, o) the zones that reach tour j
are a prefix of o's supply zones sorted by (c_do, d) (more slack reaches a superset), so by Hall's
theorem for nested neighbourhoods a φ with Σ_d φ = y exists under capacities x_d (θ_do or θ̃_sTdo)
iff for every prefix length p:  Σ_{j: prefix(j) ≤ p} y_sjT ≤ Σ_{i ≤ p} x_{d_i}. These are chained
through slack variables so that each x appears once, and constraint 4 is chained over bins
(A_s(T+1)o = A_sTo + what arrives in o during bin T − what leaves at T; A ≥ 0 in every feasible
solution, so its domain cuts nothing). φ is recovered after the solve: tours by ascending prefix,
each from the nearest zone with capacity left (by the same argument this never fails).

Pruning that leaves the optimum unchanged: from-zones at bin 0 only where V⁰_d > 0; at bin T ≥ 1
only where A_sTd can be positive (idle now, a first-stage target, freed en-route vehicles, an
earlier tour end, a θ̃ target at an earlier bin); sub-tours with ρ ≥ 0 dropped (only cost).
One restriction: θ / θ̃ exist only on (d, o) pairs that can carry a tour of some sample, so there
are no "staging" moves into a zone that serve nothing there. Staging could otherwise pay off only
through the discount (c_do now + γ c_oe later < c_de) or through the model's rule that a vehicle
sent now counts in its target from bin 1 whatever the drive takes; without it, first-stage moves
into a zone never exceed the largest number of its tours one sample serves (ALGORITHMS.md).

Integer coefficients: the objective is multiplied by N_S · SCALE_PER_S (centiseconds, N_S-fold)
and rounded, so the 1/N_S factor is exact.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from repositioner.forward_sim import SampleOutcome

SCALE_PER_S = 100
"""Objective units per second of travel or value (before the N_S factor)."""

Key = tuple[int, int, int]  # (sample, bin, start zone o)


@dataclass(frozen=True, slots=True)
class IlpInput:
    now_s: float
    bin_s: float
    bins: int
    gamma: float
    zone_time_s: np.ndarray
    """(Z, Z) c_od: travel time between zone centroids (c_oo = 0)."""
    idle_now: np.ndarray
    """int (Z,) V⁰_o: vehicles idle now in each zone."""
    samples: Sequence[SampleOutcome]


@dataclass(slots=True)
class LinearModel:
    """min cost·x s.t. lo ≤ Σ coef·x ≤ hi per row, lb ≤ x ≤ ub, x integer."""

    lb: list[int] = field(default_factory=list)
    ub: list[int] = field(default_factory=list)
    cost: list[int] = field(default_factory=list)
    rows: list[tuple[list[int], list[int], int | None, int | None]] = field(default_factory=list)

    def var(self, lb: int, ub: int, cost: int = 0) -> int:
        self.lb.append(lb)
        self.ub.append(ub)
        self.cost.append(cost)
        return len(self.lb) - 1

    def row(self, terms: list[tuple[int, int]], lo: int | None, hi: int | None) -> None:
        """Add lo ≤ Σ coef·x ≤ hi; repeated variables are merged (θ_oo leaves and enters o)."""
        merged: dict[int, int] = {}
        for v, a in terms:
            merged[v] = merged.get(v, 0) + a
        vs = [v for v, a in merged.items() if a]
        self.rows.append((vs, [merged[v] for v in vs], lo, hi))

    def matrix(self) -> Any:
        """The rows' coefficients as a sparse int64 matrix (rows × variables), terms in order."""
        import scipy.sparse as sp  # here: only a sampling step needs scipy.sparse

        lengths = np.fromiter((len(vs) for vs, _, _, _ in self.rows), np.int64, len(self.rows))
        indptr = np.zeros(len(self.rows) + 1, dtype=np.int64)
        np.cumsum(lengths, out=indptr[1:])
        total = int(indptr[-1])
        indices = np.fromiter((v for vs, _, _, _ in self.rows for v in vs), np.int64, total)
        data = np.fromiter((c for _, cs, _, _ in self.rows for c in cs), np.int64, total)
        return sp.csr_matrix((data, indices, indptr), shape=(len(self.rows), len(self.lb)))

    def row_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """float64 (rows,) lower and upper bounds, ±inf where a side is open."""
        lo = np.array([-np.inf if lo is None else lo for _, _, lo, _ in self.rows], np.float64)
        hi = np.array([np.inf if hi is None else hi for _, _, _, hi in self.rows], np.float64)
        return lo, hi

    def feasible(self, x: Sequence[int], matrix: Any = None) -> bool:
        """Exact integer check of bounds and rows (int64 sums; `matrix`: `self.matrix()`)."""
        xs = np.asarray(x, dtype=np.int64)
        if np.any(xs < np.asarray(self.lb)) or np.any(xs > np.asarray(self.ub)):
            return False
        a = self.matrix() if matrix is None else matrix
        total = a @ xs
        lo, hi = self.row_bounds()
        return not (np.any(total < lo) or np.any(total > hi))

    def objective(self, x: Sequence[int]) -> int:
        return int(np.dot(np.asarray(self.cost, np.int64), np.asarray(x, np.int64)))


@dataclass(slots=True)
class _Group:
    """Tours of one (s, T, o) and the zones that can reach them, nearest first."""

    zones: np.ndarray
    tours: list[tuple[int, int]]  # (tour index j, prefix length)


@dataclass(slots=True)
class SamplingModel:
    model: LinearModel
    groups: dict[Key, _Group]
    y: dict[tuple[int, int, int], int]  # (s, j, T) -> variable
    theta: dict[tuple[int, int], int]  # (d, o)
    theta_t: dict[tuple[int, int, int, int], int]  # (s, T, d, o)
    scale: int
    """Objective units per second of the unscaled objective."""


def build_model(inp: IlpInput) -> SamplingModel | None:
    """The model, or None when no sub-tour can be reached (nothing to decide)."""
    groups = _groups(inp)
    if not groups:
        return None
    n_s = max(1, len(inp.samples))
    c = np.asarray(inp.zone_time_s, dtype=np.float64)
    idle = np.asarray(inp.idle_now, dtype=np.int64)
    fleet = int(idle.sum() + max(int(sample.idle_gain.sum()) for sample in inp.samples))
    lm = LinearModel()
    sm = SamplingModel(lm, groups, {}, {}, {}, SCALE_PER_S * n_s)
    for (s, t, o), g in sorted(groups.items()):
        for j, _ in g.tours:
            sm.y[(s, j, t)] = lm.var(0, 1, _coef(inp.gamma**t * inp.samples[s].tours[j].value_s))
        for d in g.zones.tolist():
            if t == 0 and (d, o) not in sm.theta:
                sm.theta[(d, o)] = lm.var(0, int(idle[d]), _coef(n_s * c[d, o]))
            elif t > 0:
                sm.theta_t[(s, t, d, o)] = lm.var(0, fleet, _coef(inp.gamma**t * c[d, o]))
    for (s, t, o), g in sorted(groups.items()):  # 1. moves carry the tours they serve (Hall form)
        cap = [sm.theta[(d, o)] if t == 0 else sm.theta_t[(s, t, d, o)] for d in g.zones.tolist()]
        _prefix_chain(lm, g, [sm.y[(s, j, t)] for j, _ in g.tours], cap, fleet)
    per_vehicle: dict[tuple[int, int], list[int]] = defaultdict(list)
    for (s, j, _), var in sm.y.items():  # 2. one sub-tour per tour
        per_vehicle[(s, inp.samples[s].tours[j].vehicle)].append(var)
    for _, vs in sorted(per_vehicle.items()):
        if len(vs) > 1:
            lm.row([(v, 1) for v in vs], None, 1)
    theta_from: dict[int, list[int]] = defaultdict(list)
    theta_to: dict[int, list[int]] = defaultdict(list)
    for (d, o), var in sm.theta.items():
        theta_from[d].append(var)
        theta_to[o].append(var)
    for d, vs in sorted(theta_from.items()):  # 3. supply now
        lm.row([(v, 1) for v in vs], None, int(idle[d]))
    _supply_later(lm, inp, sm, theta_from, theta_to, fleet)  # 4. supply later
    return sm


def read_solution(
    sm: SamplingModel, inp: IlpInput, x: Sequence[int]
) -> tuple[dict[tuple[int, int], int], tuple[tuple[int, int, int, int, int], ...]]:
    """First-stage moves (o, d) -> n with o != d, and φ as sorted (s, u, k, T, d)."""
    moves = {(d, o): int(x[v]) for (d, o), v in sorted(sm.theta.items()) if d != o and x[v] > 0}
    served = []
    for (s, t, o), g in sorted(sm.groups.items()):
        cap = {
            d: int(x[sm.theta[(d, o)] if t == 0 else sm.theta_t[(s, t, d, o)]])
            for d in g.zones.tolist()
        }
        chosen = {j for j, _ in g.tours if x[sm.y[(s, j, t)]] > 0}
        for j, d in _recover_phi(g, cap, chosen):
            tour = inp.samples[s].tours[j]
            served.append((s, tour.vehicle, tour.k, t, d))
    return moves, tuple(sorted(served))


def _coef(value_s: float) -> int:
    return int(round(value_s * SCALE_PER_S))


def _prefix_chain(lm: LinearModel, g: _Group, ys: list[int], cap: list[int], ub: int) -> None:
    """Σ_{j: prefix(j) ≤ p} y_j ≤ Σ_{i < p} cap_i for every tour prefix p, each term used once."""
    by_level: dict[int, list[int]] = defaultdict(list)
    for (_, p), var in zip(g.tours, ys, strict=True):
        by_level[p].append(var)
    carry: int | None = None  # capacity left over from the nearer zones
    lo = 0
    for p in sorted(by_level):
        left = lm.var(0, ub)
        terms = [(v, 1) for v in cap[lo:p]] + [(v, -1) for v in by_level[p]] + [(left, -1)]
        if carry is not None:
            terms.append((carry, 1))
        lm.row(terms, 0, 0)
        carry, lo = left, p


def _recover_phi(g: _Group, cap: dict[int, int], chosen: set[int]) -> list[tuple[int, int]]:
    """(tour, from zone) for the chosen tours: by ascending prefix, nearest zone with capacity."""
    out = []
    for j, p in sorted(g.tours, key=lambda jp: (jp[1], jp[0])):
        if j not in chosen:
            continue
        for d in g.zones[:p].tolist():
            if cap[d] > 0:
                cap[d] -= 1
                out.append((j, d))
                break
    return out


def _supply_later(lm: LinearModel, inp: IlpInput, sm: SamplingModel, theta_from, theta_to, fleet):
    """Constraint 4: Σ_d θ̃_sTod ≤ A_sTo for every (s, T ≥ 1, o) with a future move out of o."""
    idle = np.asarray(inp.idle_now, dtype=np.int64)
    started: dict[Key, list[int]] = defaultdict(list)  # y of tours starting in o, by (s, T, o)
    ended: dict[Key, list[int]] = defaultdict(
        list
    )  # y of tours ending in e during bin b, (s, b, e)
    for (s, j, t), var in sm.y.items():
        tour = inp.samples[s].tours[j]
        started[(s, t, tour.start_zone)].append(var)
        ended[(s, tour.end_bin, tour.end_zone)].append(var)
    out_of: dict[Key, list[int]] = defaultdict(list)
    into: dict[Key, list[int]] = defaultdict(list)
    for (s, t, d, o), var in sm.theta_t.items():
        out_of[(s, t, d)].append(var)
        into[(s, t, o)].append(var)
    last: dict[tuple[int, int], int] = {}  # (s, o) -> last bin with a future move out of o
    for s, t, o in out_of:
        last[(s, o)] = max(t, last.get((s, o), 0))
    for (s, o), t_last in sorted(last.items()):
        gain = inp.samples[s].idle_gain
        # during bin 0: idle now, minus sent, plus sent in and not used, plus freed / ended
        const = int(idle[o]) + int(gain[0, o])
        terms = [(v, -1) for v in theta_from[o]] + [(v, 1) for v in theta_to[o]]
        terms += [(v, -1) for v in started[(s, 0, o)]] + [(v, 1) for v in ended[(s, 0, o)]]
        for t in range(1, t_last + 1):
            avail = lm.var(0, fleet)
            lm.row([*terms, (avail, -1)], -const, -const)  # avail = const + Σ terms
            if out_of[(s, t, o)]:
                lm.row([(v, 1) for v in out_of[(s, t, o)]] + [(avail, -1)], None, 0)
            const = int(gain[t, o]) if t < gain.shape[0] else 0
            terms = [(avail, 1)] + [(v, -1) for v in out_of[(s, t, o)]]
            terms += [(v, 1) for v in into[(s, t, o)]] + [(v, -1) for v in started[(s, t, o)]]
            terms += [(v, 1) for v in ended[(s, t, o)]]


def _groups(inp: IlpInput) -> dict[Key, _Group]:
    """Every (s, T, o) with a reachable tour: its supply zones (nearest first) and tour prefixes."""
    c = np.asarray(inp.zone_time_s, dtype=np.float64)
    starts = inp.now_s + np.arange(inp.bins) * inp.bin_s
    idle = np.asarray(inp.idle_now) > 0
    groups: dict[Key, _Group] = {}
    first_target = np.zeros(c.shape[0], dtype=bool)
    for s, sample in enumerate(inp.samples):
        for o in _place(groups, s, 0, sample, idle, c, starts[0], set()):
            first_target[o] = True
    for s, sample in enumerate(inp.samples):
        supply = idle | first_target
        gained = np.cumsum(sample.idle_gain, axis=0) > 0
        reachable = {
            j for (s2, t2, _), g in groups.items() if (s2, t2) == (s, 0) for j, _ in g.tours
        }
        for t in range(1, inp.bins):
            supply = supply | gained[t - 1]
            for j in sorted(reachable):
                if sample.tours[j].end_bin < t:
                    supply[sample.tours[j].end_zone] = True
            targets = _place(groups, s, t, sample, supply, c, starts[t], reachable)
            supply[sorted(targets)] = True
    return groups


def _place(groups, s, t, sample, supply, c, start_s: float, reachable: set[int]) -> set[int]:
    """Add sample s's tours reachable at bin t from `supply` zones (recorded in `reachable`);
    returns their start zones."""
    placed: set[int] = set()
    order: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for j, tour in enumerate(sample.tours):
        slack = tour.latest_start_s - start_s
        if tour.value_s >= 0 or slack < 0:
            continue
        o = tour.start_zone
        if o not in order:
            cand = np.flatnonzero(supply)
            ranked = cand[np.lexsort((cand, c[cand, o]))]
            order[o] = (ranked, c[ranked, o])
        ranked, times = order[o]
        p = int(np.searchsorted(times, slack, side="right"))
        if p == 0:
            continue
        groups.setdefault((s, t, o), _Group(ranked, [])).tours.append((j, p))
        placed.add(o)
        reachable.add(j)
    for o in placed:  # keep only the zones some tour reaches
        g = groups[(s, t, o)]
        g.zones = g.zones[: max(p for _, p in g.tours)]
    return placed
