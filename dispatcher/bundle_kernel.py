"""The V2RB enumeration of a whole batch, compiled (numba): `dispatcher.bundles` states the rules.

One call enumerates every vehicle's bundles (`enumerate_bundles_kernel`). Inputs are rows of
arrays; a vehicle v has two schedule rows (`services.schedule_kernel`'s layout plus `codes`, a
stop's request id × 2 + 1 for a pick-up): row 2v its grade-0 ("base") schedule, row 2v + 1 its
current one (the same schedule unless reassignment takes its unpicked requests out of the base).
Its optional candidates are `cand[v, :cand_n[v]]`, indices into the batch's pool, sorted by id;
a bundle's key is the bit mask of its candidates (bit k: the vehicle's k-th candidate), and
`cur_mask[v]` is the current bundle's key (its unpicked requests; 0 without reassignment).

The output lists every vehicle's bundles in `vehicle_bundles`' order (the current bundle first,
then by grade and key), each with its kept schedules best first: see `BundleTable`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from services.objective import SYSTEM_TIME, _inserted_arrays, best_insertion_cost_kernel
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
def _grow_rows(arr, rows):
    out = np.zeros((rows,) + arr.shape[1:], dtype=arr.dtype)
    out[: arr.shape[0]] = arr
    return out


@njit(cache=True)
def _grow_flat(arr, size):
    out = np.zeros(size, dtype=arr.dtype)
    out[: arr.shape[0]] = arr
    return out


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
def _same(ws_code, ws_len, a, b):
    if ws_len[a] != ws_len[b]:
        return False
    for k in range(ws_len[a]):
        if ws_code[a, k] != ws_code[b, k]:
            return False
    return True


@njit(cache=True)
def _sorted_kept(rank, row, count, keep):
    """The first `keep` (rank, row)s by rank, ties in their order (a stable sort)."""
    order = np.argsort(rank[:count], kind="mergesort")[:keep]
    return rank[:count][order], row[:count][order]


@njit(cache=True)
def _with_current(k_rank, k_row, cur_rank, cur_row, ws_code, ws_len, keep):
    """`kept` with the current schedule among them (`bundles._with_current`)."""
    for k in range(k_row.shape[0]):
        if _same(ws_code, ws_len, k_row[k], cur_row):
            return k_rank, k_row
    rank = np.append(k_rank, cur_rank)
    row = np.append(k_row, cur_row)
    rank, row = _sorted_kept(rank, row, rank.shape[0], rank.shape[0])
    if rank.shape[0] > keep:
        others = np.flatnonzero(row != cur_row)[: keep - 1]
        rank = np.append(rank[others], cur_rank)
        row = np.append(row[others], cur_row)
        rank, row = _sorted_kept(rank, row, rank.shape[0], rank.shape[0])
    return rank, row


@njit(cache=True)
def _lex_less(keys, a, b, grade):
    for k in range(grade):
        if keys[a, k] != keys[b, k]:
            return keys[a, k] < keys[b, k]
    return False


@njit(cache=True)
def _room(ws, need):
    """The working store `ws` with room for `need` schedule rows."""
    nodes, pick, floats, codes, lens = ws
    if need <= nodes.shape[0]:
        return ws
    rows = max(need, 2 * nodes.shape[0])
    return (
        _grow_rows(nodes, rows),
        _grow_rows(pick, rows),
        _grow_rows(floats, rows),
        _grow_rows(codes, rows),
        _grow_flat(lens, rows),
    )


@njit(cache=True)
def _put_inserted(ws, dst, src, i, j, rq, rid):
    """Row `dst` of `ws`: row `src` with request `rid`'s pick-up before stop i, drop-off before j."""
    nodes, pick, floats, codes, lens = ws
    m = lens[src]
    origin, destination, rq_time, latest, ride = rq
    a_nodes, a_pick, a_floats = _inserted_arrays(
        i, j, nodes[src, :m], pick[src, :m], floats[src, :m],
        origin, destination, rq_time, latest, ride,
    )  # fmt: skip
    nodes[dst, : m + 2] = a_nodes
    pick[dst, : m + 2] = a_pick
    floats[dst, : m + 2] = a_floats
    q = 0
    for k in range(m + 1):
        if k == i:
            codes[dst, q] = 2 * rid + 1
            q += 1
        if k == j:
            codes[dst, q] = 2 * rid
            q += 1
        if k < m:
            codes[dst, q] = codes[src, k]
            q += 1
    lens[dst] = m + 2


@njit(cache=True)
def _bundle_room(bs, need):
    """The bundle arrays `bs` with room for `need` bundles."""
    b_mask, b_keys, b_n, b_sched, b_rank, order = bs
    if need <= b_mask.shape[0]:
        return bs
    rows = max(need, 2 * b_mask.shape[0])
    return (
        _grow_flat(b_mask, rows),
        _grow_rows(b_keys, rows),
        _grow_flat(b_n, rows),
        _grow_rows(b_sched, rows),
        _grow_rows(b_rank, rows),
        _grow_flat(order, rows),
    )


@njit(cache=True)
def _enumerate(veh, ws, cand, k_n, cur_mask, pool_f, pool_i, share, capacity, obj, tables, limits):
    """One vehicle's bundles: (bundle arrays, their count, the emitted ids in order, the
    working store, cap hit). Rows 0 and 1 of `ws` hold the base and the current schedule."""
    node0, t0, load0, cap = veh
    code, vot, dc = obj
    tt, dist, n, bs = tables
    max_bundles, keep = limits
    nodes, pick, floats, codes, lens = ws
    base_rank = _rank(code, vot, dc, node0, t0, nodes[0, : lens[0]], pick[0, : lens[0]],
                      floats[0, : lens[0]], tt, dist, n, bs)[0]  # fmt: skip
    cur_rank = _rank(code, vot, dc, node0, t0, nodes[1, : lens[1]], pick[1, : lens[1]],
                     floats[1, : lens[1]], tt, dist, n, bs)[0]  # fmt: skip
    kk = max(k_n, 1)
    start = min(max_bundles + 2, 64)
    bundles = (
        np.zeros(start, np.int64), np.zeros((start, kk), np.int64), np.zeros(start, np.int64),
        np.zeros((start, keep), np.int64), np.zeros((start, keep), np.float64),
        np.zeros(start, np.int64),
    )  # fmt: skip
    index = dict()
    index[np.int64(0)] = np.int64(0)
    b_mask, b_keys, b_n, b_sched, b_rank, order = bundles
    b_n[0] = 1
    if cur_mask == 0:
        b_sched[0, 0], b_rank[0, 0] = 1, cur_rank
    else:
        b_sched[0, 0], b_rank[0, 0] = 0, base_rank
    nb, ns = 1, 2
    lev_start = [0, 1]
    cur_grade = 0
    for k in range(k_n):
        if (cur_mask >> k) & 1:
            cur_grade += 1
    total = 1 if cur_mask == 0 else 2
    cap_hit = False
    if total >= max_bundles:
        cap_hit = k_n > 0
    else:
        grade = 0
        full = False
        while True:
            grade += 1
            p_lo, p_hi = lev_start[-2], lev_start[-1]
            for pi in range(p_lo, p_hi):
                parent = order[pi]
                last = b_keys[parent, grade - 2] if grade > 1 else -1
                for r in range(last + 1, k_n):
                    mask = b_mask[parent] | (np.int64(1) << r)
                    if grade == 2:
                        if (np.int64(1) << r) not in index:
                            continue
                        a, b = cand[b_keys[parent, 0]], cand[r]
                        if share[a, b] < 0:
                            ok = shareable_kernel(a, b, pool_f, pool_i, capacity, obj, tables)
                            share[a, b] = share[b, a] = 1 if ok else 0
                        if share[a, b] == 0:
                            continue
                    elif grade > 2:
                        exists = True
                        for i in range(grade - 1):
                            if (mask & ~(np.int64(1) << b_keys[parent, i])) not in index:
                                exists = False
                                break
                        if not exists:
                            continue
                    # _insert_all: each request of the key into its subset's kept schedules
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
                            ws = _room(ws, ns + 1)
                            _put_inserted(ws, ns, s, ii, jj, rq, pool_i[p, 2])
                            dup = False
                            for f in range(nf):
                                if _same(ws[3], ws[4], f_row[f], ns):
                                    dup = True
                                    break
                            if dup:
                                continue
                            f_rank[nf], f_row[nf] = rank, ns
                            nf += 1
                            ns += 1
                    k_rank, k_row = _sorted_kept(f_rank, f_row, nf, keep)
                    if mask == cur_mask:
                        k_rank, k_row = _with_current(k_rank, k_row, cur_rank, 1, ws[3], ws[4],
                                                      keep)  # fmt: skip
                    if k_row.shape[0] == 0:
                        continue
                    bundles = _bundle_room(bundles, nb + 1)
                    b_mask, b_keys, b_n, b_sched, b_rank, order = bundles
                    b_mask[nb] = mask
                    b_keys[nb, : grade - 1] = b_keys[parent, : grade - 1]
                    b_keys[nb, grade - 1] = r
                    b_n[nb] = k_row.shape[0]
                    b_sched[nb, : k_row.shape[0]] = k_row
                    b_rank[nb, : k_row.shape[0]] = k_rank
                    order[nb] = nb
                    index[mask] = nb
                    nb += 1
                    if mask != cur_mask:
                        total += 1
                    if total >= max_bundles:
                        full = True
                        break
                if full:
                    break
            if cur_grade == grade and cur_mask not in index:
                bundles = _bundle_room(bundles, nb + 1)
                b_mask, b_keys, b_n, b_sched, b_rank, order = bundles
                b_mask[nb] = cur_mask
                q = 0
                for k in range(k_n):
                    if (cur_mask >> k) & 1:
                        b_keys[nb, q] = k
                        q += 1
                b_n[nb], b_sched[nb, 0], b_rank[nb, 0] = 1, 1, cur_rank
                index[cur_mask] = nb
                pos = nb  # keep the level in key order
                while pos > p_hi and _lex_less(b_keys, nb, order[pos - 1], grade):
                    order[pos] = order[pos - 1]
                    pos -= 1
                order[pos] = nb
                nb += 1
            if nb > p_hi:
                lev_start.append(nb)
            if full:
                cap_hit = True
                break
            if nb == p_hi:
                break
    # emitted: the current bundle, then every other by grade and key, at most max_bundles
    out = np.empty(min(nb + 1, max_bundles), np.int64)
    cur = index.get(cur_mask, np.int64(-1))
    if cur < 0:
        bundles = _bundle_room(bundles, nb + 1)
        b_mask, b_keys, b_n, b_sched, b_rank, order = bundles
        b_mask[nb], b_n[nb], b_sched[nb, 0], b_rank[nb, 0] = cur_mask, 1, 1, cur_rank
        cur = nb
        nb += 1
    out[0] = cur
    q = 1
    for pos in range(lev_start[-1]):
        if q >= out.shape[0]:
            break
        b = order[pos]
        if b_mask[b] != cur_mask:
            out[q] = b
            q += 1
    return bundles, out[:q], ws, cap_hit


@njit(cache=True)
def enumerate_bundles_kernel(veh_i, veh_t, cur_mask, rows, cand, pool, capacity, obj, tables,
                             limits):  # fmt: skip
    """Every vehicle's bundles (module docstring): the arrays of a `BundleTable`.

    `veh_i` (V, 4): planning node, load, capacity, candidate count; `veh_t` (V,) planning time;
    `rows` = (nodes, pick_of, floats, codes, lens) with 2 rows per vehicle; `pool` = (floats
    (P, 3): time, latest pick-up, max ride time; ints (P, 3): origin, destination, id; the
    shareability memo (P, P) int8, -1 unknown, filled in place)."""
    r_nodes, r_pick, r_floats, r_codes, r_lens = rows
    pool_f, pool_i, share = pool
    code, vot, dc = obj
    tt, dist, n, bs = tables
    keep = limits[1]
    n_v = veh_i.shape[0]
    o_vehicle = np.zeros(64, np.int64)
    o_mask = np.zeros(64, np.int64)
    o_first = np.zeros(65, np.int64)
    o_end = np.zeros(64, np.float64)
    o_value = np.zeros(64, np.float64)
    s_rank = np.zeros(64, np.float64)
    s_off = np.zeros(65, np.int64)
    f_code = np.zeros(256, np.int64)
    f_node = np.zeros(256, np.int64)
    v_cap_hit = np.zeros(n_v, np.bool_)
    v_count = np.zeros(n_v, np.int64)
    nb = ns = nf = 0
    for v in range(n_v):
        k_n = veh_i[v, 3]
        width = max(r_lens[2 * v], r_lens[2 * v + 1]) + 2 * k_n + 2
        ws = (
            np.zeros((8, width), np.int64), np.zeros((8, width), np.int64),
            np.zeros((8, width, 4), np.float64), np.zeros((8, width), np.int64),
            np.zeros(8, np.int64),
        )  # fmt: skip
        for q in range(2):
            m = r_lens[2 * v + q]
            ws[0][q, :m] = r_nodes[2 * v + q, :m]
            ws[1][q, :m] = r_pick[2 * v + q, :m]
            ws[2][q, :m] = r_floats[2 * v + q, :m]
            ws[3][q, :m] = r_codes[2 * v + q, :m]
            ws[4][q] = m
        veh = (veh_i[v, 0], veh_t[v], veh_i[v, 1], veh_i[v, 2])
        bundles, out, ws, cap_hit = _enumerate(
            veh, ws, cand[v], k_n, cur_mask[v], pool_f, pool_i, share, capacity, obj, tables,
            limits,
        )  # fmt: skip
        b_mask, _, b_n, b_sched, b_rank, _ = bundles
        v_cap_hit[v] = cap_hit
        v_count[v] = out.shape[0]
        if nb + out.shape[0] > o_vehicle.shape[0]:
            size = max(nb + out.shape[0], 2 * o_vehicle.shape[0])
            o_vehicle, o_mask = _grow_flat(o_vehicle, size), _grow_flat(o_mask, size)
            o_end, o_value = _grow_flat(o_end, size), _grow_flat(o_value, size)
            o_first = _grow_flat(o_first, size + 1)
        for b in out:
            o_vehicle[nb], o_mask[nb] = v, b_mask[b]
            o_first[nb] = ns
            for k in range(b_n[b]):
                s = b_sched[b, k]
                m = ws[4][s]
                if ns + 1 >= s_rank.shape[0]:
                    s_rank = _grow_flat(s_rank, 2 * s_rank.shape[0])
                    s_off = _grow_flat(s_off, 2 * s_off.shape[0])
                if nf + m > f_code.shape[0]:
                    size = max(nf + m, 2 * f_code.shape[0])
                    f_code, f_node = _grow_flat(f_code, size), _grow_flat(f_node, size)
                s_rank[ns] = b_rank[b, k]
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
                                               ws[1][s, :m], ws[2][s, :m], tt, dist, n, bs)
            nb += 1
        o_first[nb] = ns
    return (
        v_count, v_cap_hit, o_vehicle[:nb], o_mask[:nb], o_first[: nb + 1], o_end[:nb],
        o_value[:nb], s_rank[:ns], s_off[: ns + 1], f_code[:nf], f_node[:nf],
    )  # fmt: skip
