"""The results tables of a grid folder: one row per finished run in `DIR/runs/*/kpis.json`,
and one per cell (its runs over the seeds, `results_stats`).

`write_tables(DIR)` writes `DIR/results.csv` (every run, every column), `DIR/cells.csv` (every
cell: mean and 95 % CI half width of each KPI) and `DIR/results.md` (the paper's KPIs per cell
as mean ± CI, in sections: fleet grid, the second day's forecasts, the H x N_S sensitivity).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from services.json_file import read_json
from services.timefmt import format_hhmm
from simulator_client.experiments.grid import (
    ALGORITHMS,
    DAY_S,
    DEFAULT_DAY,
    DEFAULT_HORIZON_S,
    DEFAULT_SAMPLES,
    cell_name,
)
from simulator_client.report.cells import CELL_KEYS, KPI_COLUMNS, cells

FORECAST_ORDER = ("", "perfect", "myopic", "historical", "learned")
COLUMNS = ("name", "cell", "seed", "lock_assigned", *CELL_KEYS[:-1], *KPI_COLUMNS)
"""The runs' table: name, cell, seed, what makes the cell (`CELL_KEYS`, `lock_assigned` first),
then the KPIs."""
assert CELL_KEYS[-1] == "lock_assigned"


def row_of(name: str, kpis: Mapping[str, Any], run: Mapping[str, Any] | None) -> dict[str, Any]:
    """One table row from a run's kpis.json (and run.json, which knows the day and wall time)."""
    spec = (run or {}).get("spec", {})
    rep = str(kpis.get("repositioning") or "none")
    forecast = kpis.get("forecast")
    params = kpis.get("repositioning_params") or {}
    sampling = rep == "sampling"
    step = kpis.get("repositioning_step_s") or {}
    assign = kpis.get("assignment_step_s") or {}
    seed = int(kpis.get("seed", spec.get("seed", 0)))
    config = (kpis.get("meta") or {}).get("assignment_config") or kpis.get("assignment_config")
    return {
        "name": name,
        "cell": cell_name(name, seed),
        "seed": seed,
        "lock_assigned": not bool((config or {}).get("reassign_unpicked", True)),
        "day": spec.get("day", DEFAULT_DAY),
        "repositioning": rep,
        "forecast": "" if forecast in (None, "none") else str(forecast),
        "fleet": int(kpis["fleet"]),
        "horizon_s": float(params.get("horizon_s", DEFAULT_HORIZON_S)) if sampling else None,
        "samples": int(params.get("samples", DEFAULT_SAMPLES)) if sampling else None,
        "start_s": float(kpis.get("start_s", 0.0)),
        "end_s": float(kpis.get("end_s", DAY_S)),
        **{k: kpis.get(k) for k in KPI_COLUMNS[: KPI_COLUMNS.index("mean_occupancy") + 1]},
        "repositioning_step_mean_s": step.get("mean"),
        "repositioning_step_p95_s": step.get("p95"),
        "assignment_step_mean_s": assign.get("mean"),
        "wall_s": (run or {}).get("wall_s"),
    }


def collect(out_dir: Path) -> pd.DataFrame:
    """Every finished run under `out_dir/runs/`, by day, algorithm, forecast, fleet, H, N_S."""
    rows = []
    for kpis_path in sorted(Path(out_dir).glob("runs/*/kpis.json")):
        folder = kpis_path.parent
        run_path = folder / "run.json"
        run = read_json(run_path) if run_path.exists() else None
        rows.append(row_of(folder.name, read_json(kpis_path), run))
    frame = pd.DataFrame(rows, columns=list(COLUMNS))
    if frame.empty:
        return frame
    order = {
        "_a": frame["repositioning"].map(_rank(ALGORITHMS)),
        "_f": frame["forecast"].map(_rank(FORECAST_ORDER)),
    }
    frame = frame.assign(**order).sort_values(
        ["day", "_a", "_f", "fleet", "horizon_s", "samples", "start_s", "lock_assigned", "seed"],
        na_position="first",
    )
    return frame.drop(columns=list(order)).reset_index(drop=True)


def _rank(names: tuple[str, ...]) -> dict[str, int]:
    return {n: i for i, n in enumerate(names)}


def write_tables(out_dir: Path, *, dest: Path | None = None) -> tuple[Path, Path]:
    """`results.csv` (the runs), `cells.csv` and `results.md` (the cells) of every finished run
    in `out_dir`, into `dest` (default `out_dir`); the paths of results.csv and results.md."""
    frame = collect(out_dir)
    dest = Path(out_dir) if dest is None else Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = dest / "results.csv", dest / "results.md"
    frame.to_csv(csv_path, index=False)
    by_cell = cells(frame)
    by_cell.to_csv(dest / "cells.csv", index=False)
    md_path.write_text(markdown(by_cell))
    return csv_path, md_path


# -- markdown ----------------------------------------------------------------------------------

_MAIN = (
    ("cell", "name", "{}"),
    ("seeds", "seeds", "{}"),
    ("fleet", "fleet", "{}"),
    ("repositioning", "repositioning", "{}"),
    ("forecast", "forecast", "{}"),
    ("served", "served_share", "pct"),
    ("VRH per vehicle", "vrh_per_vehicle_h", "{:.2f} h"),
    ("empty km", "empty_vkm_share", "pct"),
    ("repositioning km", "repositioning_vkm_share", "pct"),
    ("saved distance", "saved_distance", "pct"),
    ("mean wait", "mean_wait_s", "{:.0f} s"),
    ("repositioning step mean", "repositioning_step_mean_s", "{:.2f} s"),
    ("p95", "repositioning_step_p95_s", "{:.2f} s"),
)
_SENS = (
    ("H", "horizon_s", "{:.0f} s"),
    ("N_S", "samples", "{}"),
    ("seeds", "seeds", "{}"),
    ("served", "served_share", "pct"),
    ("empty km", "empty_vkm_share", "pct"),
    ("repositioning step mean", "repositioning_step_mean_s", "{:.2f} s"),
    ("p95", "repositioning_step_p95_s", "{:.2f} s"),
    ("cell", "name", "{}"),
)


def markdown(frame: pd.DataFrame) -> str:
    """The cells (`results_stats.cells`) as markdown sections, each KPI as mean ± 95 % CI
    (empty sections are left out)."""
    if frame.empty:
        return "# Results\n\nNo finished runs.\n"
    default_hn = frame["horizon_s"].isna() | (
        (frame["horizon_s"] == DEFAULT_HORIZON_S) & (frame["samples"] == DEFAULT_SAMPLES)
    )
    varied = frame[~default_hn]
    out = ["# Results", ""]
    out.append(
        "Each cell: the mean over its seeds ± the half width of the 95 % confidence interval "
        "(Student's t over the seeds; a value alone: one seed). Served: share of the day's "
        "requests delivered. VRH: hours per vehicle with a customer on board. Empty km: share "
        "of fleet km with nobody on board (repositioning included). Saved distance: 1 - fleet "
        "km / direct km of the served requests. Repositioning step: wall time of one "
        "repositioning call (every 900 s)."
    )
    if frame["lock_assigned"].astype(bool).any():
        out.append("")
        out.append("Cells marked (locked) ran with `--lock-assigned` (not the paper's eq. 9).")
    first = frame[(frame["day"] == DEFAULT_DAY) & default_hn]
    if not first.empty:
        out += _section(f"Fleet size x algorithm x forecast, {DEFAULT_DAY}", first, _MAIN)
    for day in sorted(set(frame["day"]) - {DEFAULT_DAY}):
        rows = frame[(frame["day"] == day) & default_hn]
        title = f"{day}: perfect, myopic, historical ({DEFAULT_DAY}'s demand) and learned forecast"
        out += _section(title, rows, _MAIN)
    for fleet in sorted(set(varied["fleet"])):
        rows = frame[
            (frame["repositioning"] == "sampling")
            & (frame["forecast"] == "perfect")
            & (frame["day"] == DEFAULT_DAY)
            & (frame["fleet"] == fleet)
        ].sort_values(["horizon_s", "samples"])
        title = f"Sensitivity: sampling, perfect forecast, fleet {fleet}, H x N_S"
        out += _section(title, rows, _SENS)
    return "\n".join(out) + "\n"


def _section(
    title: str, rows: pd.DataFrame, columns: tuple[tuple[str, str, str], ...]
) -> list[str]:
    windows = sorted({(r.start_s, r.end_s) for r in rows.itertuples()})
    if windows != [(0.0, DAY_S)]:
        title += " (" + ", ".join(f"{format_hhmm(a)}-{format_hhmm(b)}" for a, b in windows) + ")"
    lines = ["", f"## {title}", ""]
    lines.append("| " + " | ".join(c[0] for c in columns) + " |")
    lines.append("|" + "|".join("---" if c[2] == "{}" else "---:" for c in columns) + "|")
    for _, r in rows.iterrows():
        cells_ = [_cell(r, key, fmt) for _, key, fmt in columns]
        lines.append("| " + " | ".join(cells_) + " |")
    return lines


def _cell(row: pd.Series, key: str, fmt: str) -> str:
    value = row[key]
    if value is None or (isinstance(value, float) and pd.isna(value)) or value == "":
        return "-"
    if key == "name" and bool(row.get("lock_assigned", False)):
        return f"{value} (locked)"
    ci = row.get(f"{key}_ci")
    has_ci = ci is not None and not pd.isna(ci)
    if fmt == "pct":
        return f"{100.0 * value:.1f} ± {100.0 * ci:.1f} %" if has_ci else f"{100.0 * value:.1f} %"
    if fmt == "{}":
        return str(int(value)) if isinstance(value, float) and value.is_integer() else str(value)
    shown = fmt.format(value)
    if not has_ci:
        return shown
    number, _, unit = shown.partition(" ")
    return f"{number} ± {fmt.format(ci).partition(' ')[0]}" + (f" {unit}" if unit else "")
