"""`ridepool report` of one run folder: its results row (csv, markdown) and its figures.

A run folder is what `ridepool simulate` / `replay` writes (`kpis.json` and the tables of
docs/OUTPUTS.md); a grid folder (`runs/*/`) is reported by `figures.make_report` instead.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from services.json_file import read_json
from simulator_client.report.figures import _pad_to, _stack_states, new_figure, save
from simulator_client.report.tables import COLUMNS, row_of


def is_run_folder(folder: Path) -> bool:
    return (Path(folder) / "kpis.json").is_file()


def run_row(folder: Path) -> pd.DataFrame:
    """The one-row results table of a run folder (the columns of a grid's results.csv)."""
    folder = Path(folder)
    kpis = read_json(folder / "kpis.json")
    run_path = folder / "run.json"
    run = read_json(run_path) if run_path.exists() else None
    row = row_of(folder.resolve().name, kpis, run)
    if not (run or {}).get("spec"):
        row["day"] = ""  # a grid's run.json knows its day; a single run's does not
    return pd.DataFrame([row], columns=list(COLUMNS))


def _markdown(row: pd.DataFrame) -> str:
    lines = [f"# Run {row['name'].iloc[0]}", "", "| KPI | value |", "|---|---|"]
    for column in COLUMNS[1:]:
        value = row[column].iloc[0]
        shown = "-" if value is None or (isinstance(value, float) and np.isnan(value)) else value
        if isinstance(shown, float):
            shown = f"{shown:.4g}"
        lines.append(f"| {column} | {shown} |")
    return "\n".join(lines) + "\n"


def plot_run_fleet_states(folder: Path, path: Path) -> Path | None:
    table = Path(folder) / "fleet_states.csv"
    if not table.exists():
        return None
    states = pd.read_csv(table)
    if len(states) < 2:
        return None
    states = _pad_to(states, float(states["time_s"].iloc[-1]))
    fig = new_figure(10, 3.4)
    ax = fig.subplots()
    _stack_states(ax, states)
    ax.set_ylabel("vehicles")
    ax.set_xlabel("time of day [h]")
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles[::-1], labels[::-1], loc="outside right center", fontsize=8)
    return save(fig, path)


def plot_run_waits(folder: Path, path: Path) -> Path | None:
    table = Path(folder) / "requests.parquet"
    if not table.exists():
        return None
    waits = pd.read_parquet(table, columns=["wait_s"])["wait_s"].dropna().to_numpy()
    if waits.size == 0:
        return None
    fig = new_figure(6, 3.4)
    ax = fig.subplots()
    ax.hist(waits / 60.0, bins=30, color="#1f77b4")
    ax.set_xlabel("wait [min]")
    ax.set_ylabel("served requests")
    return save(fig, path)


def report_run(folder: Path, out: Path) -> list[Path]:
    """results.csv, results.md, fleet_states.png and waits.png of one run folder into `out`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    row = run_row(folder)
    csv_path, md_path = out / "results.csv", out / "results.md"
    row.to_csv(csv_path, index=False)
    md_path.write_text(_markdown(row))
    figures = [
        plot_run_fleet_states(folder, out / "fleet_states.png"),
        plot_run_waits(folder, out / "waits.png"),
    ]
    return [csv_path, md_path, *(p for p in figures if p is not None)]
