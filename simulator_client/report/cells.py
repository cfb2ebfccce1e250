"""The cells of a seeded grid: the runs that differ only by their seed, as mean and 95 % CI.

A cell's runs are independent draws of the same experiment (the seed draws the trips' times and
nodes, the fleet's placement and the repositioning draws), so a KPI's 95 % confidence interval
is mean ± t(0.975, n - 1) · s / √n over its n seeds (Student's t, s the sample standard
deviation). One seed gives no interval (NaN): the table shows the value alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

CELL_KEYS = (
    "day",
    "repositioning",
    "forecast",
    "fleet",
    "horizon_s",
    "samples",
    "start_s",
    "end_s",
    "lock_assigned",
)
"""What makes a cell: everything but the seed."""
KPI_COLUMNS = (
    "requests",
    "served",
    "served_share",
    "vrh_per_vehicle_h",
    "empty_vkm_share",
    "repositioning_vkm_share",
    "saved_distance",
    "mean_wait_s",
    "mean_rel_detour",
    "mean_occupancy",
    "repositioning_step_mean_s",
    "repositioning_step_p95_s",
    "assignment_step_mean_s",
    "wall_s",
)
CONFIDENCE = 0.95


def t_half_width(values: Sequence[float], confidence: float = CONFIDENCE) -> float:
    """Half the width of the t confidence interval of the mean of `values` (NaN: n < 2)."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size < 2:
        return math.nan
    t = float(stats.t.ppf(0.5 + confidence / 2.0, v.size - 1))
    return t * float(v.std(ddof=1)) / math.sqrt(v.size)


def cells(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per cell of the per-run table `runs` (`results_table.collect`), in its order:
    `name` (the cell's), `first_run` (its lowest seed's folder), `seeds` (n), `seed_list`,
    the cell keys, and per KPI its mean (the KPI's own column) and `<kpi>_ci` (half width)."""
    columns = ["name", "first_run", "seeds", "seed_list", *CELL_KEYS]
    columns += [c for k in KPI_COLUMNS for c in (k, f"{k}_ci")]
    if runs.empty:
        return pd.DataFrame(columns=columns)
    rows = []
    keyed = runs.assign(_order=range(len(runs)))
    for _, group in keyed.groupby(list(CELL_KEYS), dropna=False, sort=False):
        group = group.sort_values("seed")
        first = group.iloc[0]
        row = {
            "name": first["cell"],
            "first_run": first["name"],
            "seeds": len(group),
            "seed_list": " ".join(str(int(s)) for s in group["seed"]),
            "_order": group["_order"].min(),
            **{k: first[k] for k in CELL_KEYS},
        }
        for kpi in KPI_COLUMNS:
            values = pd.to_numeric(group[kpi], errors="coerce").to_numpy(dtype=float)
            finite = values[np.isfinite(values)]
            row[kpi] = float(finite.mean()) if finite.size else math.nan
            row[f"{kpi}_ci"] = t_half_width(finite)
        rows.append(row)
    frame = pd.DataFrame(rows).sort_values("_order").drop(columns="_order")
    return frame[columns].reset_index(drop=True)


def interval(row: pd.Series | dict, kpi: str) -> tuple[float, float]:
    """(low, high) of a cell's KPI: mean ± CI, or the value twice when it has no CI."""
    mean, ci = float(row[kpi]), float(row[f"{kpi}_ci"])
    half = 0.0 if math.isnan(ci) else ci
    return mean - half, mean + half


def separated(a: pd.Series | dict, b: pd.Series | dict, kpi: str) -> bool:
    """Do the two cells' intervals of `kpi` not overlap? (False when either has no CI.)"""
    if math.isnan(float(a[f"{kpi}_ci"])) or math.isnan(float(b[f"{kpi}_ci"])):
        return False
    lo_a, hi_a = interval(a, kpi)
    lo_b, hi_b = interval(b, kpi)
    return hi_a < lo_b or hi_b < lo_a
