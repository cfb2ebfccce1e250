"""The V2RB kernel's arrays (`dispatcher.bundle_kernel`): growing tables, the per-vehicle
working store of schedule rows, the bundle arrays and the batch's output arrays (numba).

A working store `ws` = (nodes, pick_of, floats, codes, lens): one schedule per row in
`services.schedule_kernel`'s layout, `codes` a stop's request id × 2 + 1 for a pick-up. The bundle
arrays = (mask, keys, kept count, kept rows, kept ranks, order): one bundle per row, `order` the
bundles in grade-then-key order.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from services.objective import _inserted_arrays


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
def same_schedule(ws_code, ws_len, a, b):
    if ws_len[a] != ws_len[b]:
        return False
    for k in range(ws_len[a]):
        if ws_code[a, k] != ws_code[b, k]:
            return False
    return True


@njit(cache=True)
def sorted_kept(rank, row, count, keep):
    """The first `keep` (rank, row)s by rank, ties in their order (a stable sort)."""
    order = np.argsort(rank[:count], kind="mergesort")[:keep]
    return rank[:count][order], row[:count][order]


@njit(cache=True)
def lex_less(keys, a, b, grade):
    for k in range(grade):
        if keys[a, k] != keys[b, k]:
            return keys[a, k] < keys[b, k]
    return False


@njit(cache=True)
def store_room(ws, need):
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
def put_inserted(ws, dst, src, i, j, rq, rid):
    """Row `dst` of `ws`: row `src` with the pick-up of `rid` before stop i, drop-off before j."""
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
    """The bundle arrays `bs` (mask, keys, count, rows, ranks, order) with room for `need`."""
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
def store_bundle(bundles, nb, mask, keys, grade, k_rank, k_row):
    """Bundle `nb` with key `keys[:grade]` and the kept (rank, row)s; returns the arrays."""
    bundles = _bundle_room(bundles, nb + 1)
    b_mask, b_keys, b_n, b_sched, b_rank, order = bundles
    b_mask[nb] = mask
    b_keys[nb, :grade] = keys[:grade]
    b_n[nb] = k_row.shape[0]
    b_sched[nb, : k_row.shape[0]] = k_row
    b_rank[nb, : k_row.shape[0]] = k_rank
    order[nb] = nb
    return bundles


@njit(cache=True)
def mask_keys(mask, k_n):
    keys = np.zeros(max(k_n, 1), np.int64)
    q = 0
    for k in range(k_n):
        if (mask >> k) & 1:
            keys[q] = k
            q += 1
    return keys, q


@njit(cache=True)
def vehicle_store(rows, v, width):
    """Vehicle v's working store: its base and current rows, room for more."""
    r_nodes, r_pick, r_floats, r_codes, r_lens = rows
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
    return ws


@njit(cache=True)
def out_room(acc, nb, ns, nf):
    """The output arrays `acc` with room for nb bundles, ns schedules and nf stops."""
    o_mask, o_first, o_end, o_value, s_off, f_code, f_node = acc
    if nb > o_mask.shape[0]:
        size = max(nb, 2 * o_mask.shape[0])
        o_mask, o_end = _grow_flat(o_mask, size), _grow_flat(o_end, size)
        o_value = _grow_flat(o_value, size)
        o_first = _grow_flat(o_first, size + 1)
    if ns + 1 > s_off.shape[0]:
        s_off = _grow_flat(s_off, max(ns + 1, 2 * s_off.shape[0]))
    if nf > f_code.shape[0]:
        size = max(nf, 2 * f_code.shape[0])
        f_code, f_node = _grow_flat(f_code, size), _grow_flat(f_node, size)
    return o_mask, o_first, o_end, o_value, s_off, f_code, f_node
