"""`ridepool simulate --seeds K`: one scenario over seeds seed .. seed + K - 1, its noise shown.

Each seed's run writes its outputs to `<out>/seed_<s>/`; `<out>/seeds.json` holds, per KPI, the
values by seed, their mean, sample standard deviation and the 95 % confidence interval of the
mean (Student's t with K − 1 degrees of freedom; none for K = 1).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

SEED_KPIS = (
    ("served", "served", "{:.1f}"),
    ("served_share", "served share", "pct"),
    ("mean_wait_s", "mean wait (s)", "{:.1f}"),
    ("median_wait_s", "median wait (s)", "{:.1f}"),
    ("p90_wait_s", "p90 wait (s)", "{:.1f}"),
    ("mean_rel_detour", "mean relative detour", "pct"),
    ("vkm", "fleet km", "{:.1f}"),
    ("empty_vkm_share", "empty km share", "pct"),
    ("saved_distance", "saved distance", "pct"),
    ("mean_occupancy", "mean occupancy", "{:.3f}"),
    ("shared_rides_share", "shared rides", "pct"),
    ("vrh_per_vehicle_h", "VRH per vehicle (h)", "{:.3f}"),
    ("wall_s", "wall time (s)", "{:.2f}"),
)


def summarise(values: Sequence[float]) -> dict[str, Any]:
    """{n, values, mean, sd, ci95}: sd with ddof 1; ci95 [low, high] of the mean (t-based)."""
    xs = [float(v) for v in values]
    n = len(xs)
    mean = sum(xs) / n
    if n < 2:
        return {"n": n, "values": xs, "mean": mean, "sd": None, "ci95": None}
    from scipy.stats import t

    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / (n - 1))
    half = float(t.ppf(0.975, n - 1)) * sd / math.sqrt(n)
    return {"n": n, "values": xs, "mean": mean, "sd": sd, "ci95": [mean - half, mean + half]}


def seed_summary(seeds: Sequence[int], runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The seeds.json document of runs (their kpis.json dicts, plus "wall_s"), in seed order."""
    kpis: dict[str, Any] = {}
    for key, _, _ in SEED_KPIS:
        values = [r.get(key) for r in runs]
        numbers = [float(v) for v in values if isinstance(v, int | float)]
        if values and len(numbers) == len(values):
            kpis[key] = summarise(numbers)
    return {"seeds": list(seeds), "kpis": kpis}


def format_seed_table(summary: Mapping[str, Any]) -> str:
    seeds = summary["seeds"]
    rows = [("KPI", f"mean over {len(seeds)} seeds", "sd", "95 % CI")]
    for key, label, fmt in SEED_KPIS:
        s = summary["kpis"].get(key)
        if s is None:
            continue
        ci = s["ci95"]
        rows.append(
            (
                label,
                _fmt(s["mean"], fmt),
                "-" if s["sd"] is None else _fmt(s["sd"], fmt),
                "-" if ci is None else f"{_fmt(ci[0], fmt)} .. {_fmt(ci[1], fmt)}",
            )
        )
    widths = [max(len(r[c]) for r in rows) for c in range(4)]
    head = f"seeds {seeds[0]}..{seeds[-1]}" if len(seeds) > 1 else f"seed {seeds[0]}"
    lines = [head] + ["  ".join(f"{r[c]:<{widths[c]}}" for c in range(4)).rstrip() for r in rows]
    return "\n".join(lines)


def _fmt(value: float, fmt: str) -> str:
    if fmt == "pct":
        return f"{100.0 * value:.2f} %"
    return fmt.format(value)
