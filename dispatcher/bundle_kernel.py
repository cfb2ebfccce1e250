"""The V2RB enumeration of a whole batch, compiled (numba): `dispatcher.bundles` states the rules.

One call enumerates every vehicle's bundles (`enumerate_bundles_kernel`). Inputs are rows of
arrays; a vehicle v has two schedule rows (`services.schedule_kernel`'s layout plus `codes`, a
stop's request id × 2 + 1 for a pick-up): row 2v its grade-0 ("base") schedule, row 2v + 1 its
current one (the same schedule unless reassignment takes its unpicked requests out of the base).
Its optional candidates are `cand[v, :k]` (k = `veh_i[v, 3]`), indices into the pool, by id;
a bundle's key is the bit mask of its candidates (bit q: the vehicle's q-th candidate), and
`cur_mask[v]` is the current bundle's key (its unpicked requests; 0 without reassignment).

The output lists every vehicle's bundles in `vehicle_bundles`' order (the current bundle first,
then by grade and key), each with its kept schedules best first: see `BundleTable`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dispatcher.bundle_store import (
    lex_less,
    mask_keys,
    out_room,
    put_inserted,
    same_schedule,
    sorted_kept,
    store_bundle,
    store_room,
    vehicle_store,
)
from services.objective import SYSTEM_TIME, best_insertion_cost_kernel
from services.objective import schedule_cost as _schedule_cost
from services.schedule_kernel import (
    F_LATEST,
    F_MAX_RIDE,
    F_RQ_TIME,
    PICKUP,
    TIME_EPS_S,
    best_insertion_kernel,
    stop_times_kernel,
)

MAX_CANDIDATES = 62
"""Candidates of one vehicle the bit-mask keys can hold (`AssignmentConfig` checks the cap)."""


@njit(cache=True)
def _rank(code, vot, dc, node0, t0, nodes, pick_of, floats, tt, dist, n, boarding_s):
    """(rank, end): the end time (eq. 5) or the objective's value, and the end time."""
    m = nodes.shape[0]
    if m == 0:
        return (t0 if code == SYSTEM_TIME else 0.0), t0
    times = stop_times_kernel(node0, t0, nodes, pick_of, floats, tt, n, boarding_s)
    end = times[2, m - 1]
    if code == SYSTEM_TIME:
        return end, end
    return _schedule_cost(code, vot, dc, node0, t0, times, nodes, pick_of, floats, dist, n), end


@njit(cache=True)
def _insertion(code, vot, dc, node0, t0, load0, cap, nodes, pick_of, floats, rq, tt, dist, n, bs):
    """(i, j, end, rank) of `best_insertion` (the objective's kernel), i < 0 if none."""
    origin, destination, rq_time, latest, ride = rq
    if code == SYSTEM_TIME:
        i, j, end = best_insertion_kernel(
            node0, t0, load0, cap, nodes, pick_of, floats,
            origin, destination, rq_time, latest, ride, tt, n, bs,
        )  # fmt: skip
        return i, j, end, end
    i, j, end, cost = best_insertion_cost_kernel(
        code, vot, dc, node0, t0, load0, cap, nodes, pick_of, floats,
        origin, destination, rq_time, latest, ride, tt, dist, n, bs,
    )  # fmt: skip
    return i, j, end, cost


@njit(cache=True)
def shareable_kernel(a, b, pool_f, pool_i, capacity, obj, tables):
    """The grade-2 condition of pool requests a and b (`bundles.shareable`): a hypothetical
    vehicle at one origin at the later request time, `capacity` seats, serves both."""
    code, vot, dc = obj
    tt, dist, n, bs = tables
    t0 = max(pool_f[a, 0], pool_f[b, 0])
    for first, second in ((a, b), (b, a)):
        if t0 > pool_f[first, 1] + TIME_EPS_S:
            continue
        drive = tt[pool_i[first, 0] * n + pool_i[second, 0]]
        if t0 + drive > pool_f[second, 1] + TIME_EPS_S:
            continue
        nodes = np.array([pool_i[first, 0], pool_i[first, 1]], dtype=np.int64)
        pick_of = np.array([PICKUP, 0], dtype=np.int64)
        floats = np.zeros((2, 4), dtype=np.float64)
        floats[0, F_RQ_TIME] = pool_f[first, 0]
        floats[0, F_LATEST] = pool_f[first, 1]
        floats[1, F_RQ_TIME] = pool_f[first, 0]
        floats[1, F_MAX_RIDE] = pool_f[first, 2]
        rq = (pool_i[second, 0], pool_i[second, 1], pool_f[second, 0], pool_f[second, 1],
              pool_f[second, 2])  # fmt: skip
        i = _insertion(
            code, vot, dc, pool_i[first, 0], t0, 0, capacity, nodes, pick_of, floats, rq,
            tt, dist, n, bs,
        )[0]  # fmt: skip
        if i >= 0:
            return True
    return False


@njit(cache=True)
def _with_current(k_rank, k_row, cur_rank, cur_row, ws_code, ws_len, keep):
    """`kept` with the current schedule among them (`bundles._with_current`)."""
    for k in range(k_row.shape[0]):
        if same_schedule(ws_code, ws_len, k_row[k], cur_row):
            return k_rank, k_row
    rank = np.append(k_rank, cur_rank)
    row = np.append(k_row, cur_row)
    rank, row = sorted_kept(rank, row, rank.shape[0], rank.shape[0])
    if rank.shape[0] > keep:
        others = np.flatnonzero(row != cur_row)[: keep - 1]
        rank = np.append(rank[others], cur_rank)
        row = np.append(row[others], cur_row)
        rank, row = sorted_kept(rank, row, rank.shape[0], rank.shape[0])
    return rank, row


@njit(cache=True)
def _admissible(mask, r, parent, grade, b_keys, index, cand, pool, capacity, obj, tables):
    """`bundles._subsets_exist`: the grade-2 shareability, or every (n-1)-subset exists."""
    pool_f, pool_i, share = pool
    if grade == 2:
        if (np.int64(1) << r) not in index:
            return False
        a, b = cand[b_keys[parent, 0]], cand[r]
        if share[a, b] < 0:
            ok = shareable_kernel(a, b, pool_f, pool_i, capacity, obj, tables)
            share[a, b] = share[b, a] = 1 if ok else 0
        return share[a, b] == 1
    for i in range(grade - 1):  # dropping the last id gives the parent (it exists)
        if (mask & ~(np.int64(1) << b_keys[parent, i])) not in index:
            return False
    return True


@njit(cache=True)
def _insert_all(mask, r, parent, grade, bundles, index, ws, ns, veh, cand, pool, obj, tables, keep):
    """`bundles._insert_all`: each request of the key into the kept schedules of the bundle
    without it; the distinct results, best `keep` first. Returns (ranks, rows, ws, ns)."""
    node0, t0, load0, cap = veh
    code, vot, dc = obj
    tt, dist, n, bs = tables
    pool_f, pool_i, _ = pool
    _, b_keys, b_n, b_sched, _, _ = bundles
    f_rank = np.empty(grade * keep, np.float64)
    f_row = np.empty(grade * keep, np.int64)
    nf = 0
    for i in range(grade):
        ki = b_keys[parent, i] if i < grade - 1 else r
        sub = index[mask & ~(np.int64(1) << ki)]
        p = cand[ki]
        rq = (pool_i[p, 0], pool_i[p, 1], pool_f[p, 0], pool_f[p, 1], pool_f[p, 2])
        for k in range(b_n[sub]):
            s = b_sched[sub, k]
            m = ws[4][s]
            ii, jj, _, rank = _insertion(
                code, vot, dc, node0, t0, load0, cap,
                ws[0][s, :m], ws[1][s, :m], ws[2][s, :m], rq, tt, dist, n, bs,
            )  # fmt: skip
            if ii < 0:
                continue
            ws = store_room(ws, ns + 1)
            put_inserted(ws, ns, s, ii, jj, rq, pool_i[p, 2])
            dup = False
            for f in range(nf):
                dup = dup or same_schedule(ws[3], ws[4], f_row[f], ns)
            if not dup:
                f_rank[nf], f_row[nf] = rank, ns
                nf += 1
                ns += 1
    k_rank, k_row = sorted_kept(f_rank, f_row, nf, keep)
    return k_rank, k_row, ws, ns


@njit(cache=True)
def _grade(grade, lev, bundles, nb, index, ws, ns, ctx, cur, total):
    """Grow grade `grade` from the previous level `order[lev[0]:lev[1]]` (`bundles._grow`'s
    loop). Returns (bundles, nb, ws, ns, total, full)."""
    veh, cand, k_n, pool, capacity, obj, tables, max_bundles, keep = ctx
    cur_mask, cur_rank = cur
    keys = np.zeros(max(k_n, 1), np.int64)
    for pi in range(lev[0], lev[1]):
        parent = bundles[5][pi]
        keys[: grade - 1] = bundles[1][parent, : grade - 1]
        last = keys[grade - 2] if grade > 1 else -1
        for r in range(last + 1, k_n):
            mask = bundles[0][parent] | (np.int64(1) << r)
            b_keys = bundles[1]
            if not _admissible(mask, r, parent, grade, b_keys, index, cand, pool, capacity, obj,
                               tables):  # fmt: skip
                continue
            k_rank, k_row, ws, ns = _insert_all(
                mask, r, parent, grade, bundles, index, ws, ns, veh, cand, pool, obj, tables, keep
            )
            if mask == cur_mask:
                k_rank, k_row = _with_current(k_rank, k_row, cur_rank, 1, ws[3], ws[4], keep)
            if k_row.shape[0] == 0:
                continue
            keys[grade - 1] = r
            bundles = store_bundle(bundles, nb, mask, keys, grade, k_rank, k_row)
            index[mask] = nb
            nb += 1
            total += mask != cur_mask
            if total >= max_bundles:
                return bundles, nb, ws, ns, total, True
    return bundles, nb, ws, ns, total, False


@njit(cache=True)
def _store_current(bundles, nb, cur, k_n, grade, level_start):
    """The current bundle with the current schedule alone, placed in key order in its level."""
    cur_mask, cur_rank = cur
    keys, _ = mask_keys(cur_mask, k_n)
    one = np.ones(1, np.int64)
    bundles = store_bundle(bundles, nb, cur_mask, keys, grade, np.full(1, cur_rank), one)
    order = bundles[5]
    pos = nb
    while pos > level_start and lex_less(bundles[1], nb, order[pos - 1], grade):
        order[pos] = order[pos - 1]
        pos -= 1
    order[pos] = nb
    return bundles


@njit(cache=True)
def _enumerate(ws, ctx, cur_mask):
    """One vehicle's bundles (`bundles.fleet_bundles`): (bundle arrays, the emitted ids in
    order, the working store, cap hit). Rows 0 and 1 of `ws` hold the base and current schedule."""
    veh, cand, k_n, pool, capacity, obj, tables, max_bundles, keep = ctx
    code, vot, dc = obj
    tt, dist, n, bs = tables
    ranks = np.zeros(2, np.float64)
    for q in range(2):
        m = ws[4][q]
        ranks[q] = _rank(code, vot, dc, veh[0], veh[1], ws[0][q, :m], ws[1][q, :m],
                         ws[2][q, :m], tt, dist, n, bs)[0]  # fmt: skip
    cur = (cur_mask, ranks[1])
    start = min(max_bundles + 2, 64)
    bundles = (
        np.zeros(start, np.int64), np.zeros((start, max(k_n, 1)), np.int64),
        np.zeros(start, np.int64), np.zeros((start, keep), np.int64),
        np.zeros((start, keep), np.float64), np.zeros(start, np.int64),
    )  # fmt: skip
    first = 1 if cur_mask == 0 else 0  # grade 0: the current schedule, or the base one
    keys = np.zeros(1, np.int64)
    bundles = store_bundle(bundles, 0, 0, keys, 0, ranks[first : first + 1], np.full(1, first))
    index = {np.int64(0): np.int64(0)}
    nb, ns = 1, 2
    lev = [0, 1]
    cur_grade = mask_keys(cur_mask, k_n)[1]
    total = 1 if cur_mask == 0 else 2
    cap_hit = total >= max_bundles and k_n > 0
    grade = 0
    while total < max_bundles:
        grade += 1
        level_start = nb
        bundles, nb, ws, ns, total, full = _grade(
            grade, (lev[-2], lev[-1]), bundles, nb, index, ws, ns, ctx, cur, total
        )
        if cur_grade == grade and cur_mask not in index:
            bundles = _store_current(bundles, nb, cur, k_n, grade, level_start)
            index[cur_mask] = nb
            nb += 1
        if nb > level_start:
            lev.append(nb)
        if full or nb == level_start:
            cap_hit = full
            break
    return _emit(bundles, nb, index, lev[-1], cur, max_bundles), ws, cap_hit


@njit(cache=True)
def _emit(bundles, nb, index, end, cur, max_bundles):
    """(bundles, ids): the current bundle, then every other by grade and key, at most
    `max_bundles`; the current one is made from the current schedule if it was not grown."""
    cur_mask, cur_rank = cur
    c = index.get(cur_mask, np.int64(-1))
    if c < 0:
        keys, one = np.zeros(1, np.int64), np.ones(1, np.int64)
        bundles = store_bundle(bundles, nb, cur_mask, keys, 0, np.full(1, cur_rank), one)
        c = nb
    out = np.empty(min(nb + 1, max_bundles), np.int64)
    out[0] = c
    q = 1
    for pos in range(end):
        b = bundles[5][pos]
        if q < out.shape[0] and bundles[0][b] != cur_mask:
            out[q] = b
            q += 1
    return bundles, out[:q]


@njit(cache=True)
def _copy_out(acc, counts, bundles, out, ws, veh, obj, tables):
    """Append the emitted bundles and their kept schedules to the output arrays."""
    code, vot, dc = obj
    tt, dist, n, bs = tables
    nb, ns, nf = counts
    b_mask, _, b_n, b_sched, b_rank, _ = bundles
    for b in out:
        stops = 0
        for k in range(b_n[b]):
            stops += ws[4][b_sched[b, k]]
        acc = out_room(acc, nb + 1, ns + b_n[b], nf + stops)
        o_mask, o_first, o_end, o_value, s_off, f_code, f_node = acc
        o_mask[nb], o_first[nb] = b_mask[b], ns
        for k in range(b_n[b]):
            s = b_sched[b, k]
            m = ws[4][s]
            f_code[nf : nf + m] = ws[3][s, :m]
            f_node[nf : nf + m] = ws[0][s, :m]
            nf += m
            ns += 1
            s_off[ns] = nf
        s = b_sched[b, 0]
        m = ws[4][s]
        if code == SYSTEM_TIME:
            o_end[nb] = b_rank[b, 0]
        else:
            o_value[nb], o_end[nb] = _rank(code, vot, dc, veh[0], veh[1], ws[0][s, :m],
                                           ws[1][s, :m], ws[2][s, :m], tt, dist, n, bs)  # fmt: skip
        nb += 1
        o_first[nb] = ns
    return acc, (nb, ns, nf)


@njit(cache=True)
def enumerate_bundles_kernel(veh_i, veh_t, cur_mask, rows, cand, pool, capacity, obj, tables,
                             limits):  # fmt: skip
    """Every vehicle's bundles (module docstring): (bundles per vehicle, cap hit per vehicle,
    and per bundle its key mask, first schedule, end time and value (the distance-and-user-times
    objective's; 0 under eq. 5), the schedules' stop offsets, stop codes and nodes).

    `veh_i` (V, 4): planning node, load, capacity, candidate count; `veh_t` (V,) planning time;
    `rows` = (nodes, pick_of, floats, codes, lens) with 2 rows per vehicle; `pool` = (floats
    (P, 3): time, latest pick-up, max ride time; ints (P, 3): origin, destination, id; the
    shareability memo (P, P) int8, -1 unknown, filled in place); `limits` = (max bundles, max
    schedules per bundle)."""
    n_v = veh_i.shape[0]
    acc = (
        np.zeros(64, np.int64), np.zeros(65, np.int64), np.zeros(64, np.float64),
        np.zeros(64, np.float64), np.zeros(65, np.int64), np.zeros(256, np.int64),
        np.zeros(256, np.int64),
    )  # fmt: skip
    counts = (0, 0, 0)
    v_cap_hit = np.zeros(n_v, np.bool_)
    v_count = np.zeros(n_v, np.int64)
    for v in range(n_v):
        k_n = veh_i[v, 3]
        width = max(rows[4][2 * v], rows[4][2 * v + 1]) + 2 * k_n + 2
        ws = vehicle_store(rows, v, width)
        veh = (veh_i[v, 0], veh_t[v], veh_i[v, 1], veh_i[v, 2])
        ctx = (veh, cand[v], k_n, pool, capacity, obj, tables, limits[0], limits[1])
        (bundles, out), ws, cap_hit = _enumerate(ws, ctx, cur_mask[v])
        v_cap_hit[v], v_count[v] = cap_hit, out.shape[0]
        acc, counts = _copy_out(acc, counts, bundles, out, ws, veh, obj, tables)
    nb, ns, nf = counts
    o_mask, o_first, o_end, o_value, s_off, f_code, f_node = acc
    return (
        v_count, v_cap_hit, o_mask[:nb], o_first[: nb + 1], o_end[:nb], o_value[:nb],
        s_off[: ns + 1], f_code[:nf], f_node[:nf],
    )  # fmt: skip
