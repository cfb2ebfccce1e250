"""The paper's figures (§6) from a results folder (`ridepool report DIR`), as PNGs.

Each figure is drawn only if its runs are in the folder:
- fleet_served_vrh.png: served requests and VRH per fleet size, sampling (perfect) vs none;
- fleet_states.png: vehicle states over the day (none and sampling at the base fleet);
- unserved_map.png: unserved requests per zone and vehicle idle time (`figures_map`);
- algorithms.png: served, VRH, empty km, saved distance, mean wait per algorithm and forecast;
- forecasts_<day>.png: the second day with perfect, myopic, historical and learned forecasts;
- sensitivity.png: served, empty km and time per repositioning step against H, per N_S.

Every KPI is a cell's mean over its seeds with its 95 % CI as error bar (`results_stats`; no
bar for a cell of one seed). The fleet-state and map figures show one run: the cell's lowest
seed.

Matplotlib's object API with the Agg canvas: no pyplot, no global backend state.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from simulator_client.experiments.grid import (
    ALGORITHMS,
    DAY2_FORECASTS,
    DEFAULT_DAY,
    DEFAULT_HORIZON_S,
    DEFAULT_SAMPLES,
)
from simulator_client.report.cells import cells
from simulator_client.report.tables import collect

COLOURS = {
    "none": "#7f7f7f",
    "react": "#9467bd",
    "qt": "#2ca02c",
    "hor": "#ff7f0e",
    "sampling": "#1f77b4",
}
LABELS = {"none": "none", "react": "React", "qt": "QT", "hor": "Hor", "sampling": "sampling"}
HATCH = {"": "", "perfect": "", "myopic": "//", "historical": "..", "learned": "xx"}
ERROR_BARS = {"ecolor": "black", "elinewidth": 0.8, "capsize": 2}
STATE_COLOURS = {
    "idle": "#bdbdbd",
    "repositioning": "#e6550d",
    "to_pickup": "#fdd0a2",
}
OCCUPIED_CMAP = ("#c6dbef", "#6baed6", "#2171b5", "#08306b")
KPI_PANELS = (
    ("served_share", "served requests [%]", 100.0),
    ("vrh_per_vehicle_h", "VRH per vehicle [h]", 1.0),
    ("empty_vkm_share", "empty vehicle km [%]", 100.0),
    ("saved_distance", "saved distance [%]", 100.0),
    ("mean_wait_s", "mean waiting time [s]", 1.0),
)


def new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def paper_runs(frame: pd.DataFrame, day: str = DEFAULT_DAY) -> pd.DataFrame:
    """Runs of `day` with the paper's H and N_S (non-sampling runs have none)."""
    default_hn = frame["horizon_s"].isna() | (
        (frame["horizon_s"] == DEFAULT_HORIZON_S) & (frame["samples"] == DEFAULT_SAMPLES)
    )
    return frame[(frame["day"] == day) & default_hn]


def base_fleet_of(frame: pd.DataFrame) -> int | None:
    """The middle fleet size of the default day's grid (the paper's 300)."""
    fleets = sorted(set(paper_runs(frame)["fleet"]))
    return int(fleets[len(fleets) // 2]) if fleets else None


def make_report(
    out_dir: Path,
    *,
    fig_dir: Path | None = None,
    base_fleet: int | None = None,
    outlines: Path | None = None,
) -> list[Path]:
    """Every figure the runs in `out_dir` allow, into `fig_dir` (default `out_dir/figures`)."""
    from simulator_client.report.figures_map import plot_unserved_map

    out_dir = Path(out_dir)
    fig_dir = Path(fig_dir) if fig_dir is not None else out_dir / "figures"
    frame = cells(collect(out_dir))
    if frame.empty:
        return []
    base = base_fleet if base_fleet is not None else base_fleet_of(frame)
    fleets = sorted({int(f) for f in paper_runs(frame)["fleet"]})
    if base_fleet is not None and fleets and base_fleet not in fleets:
        listed = ", ".join(map(str, fleets))
        raise ValueError(f"--base-fleet {base_fleet}: the grid's fleets are {listed}")
    paths = [
        plot_fleet_sizes(frame, fig_dir / "fleet_served_vrh.png"),
        plot_fleet_states(frame, out_dir, fig_dir / "fleet_states.png", base_fleet=base),
        plot_unserved_map(
            frame, out_dir, fig_dir / "unserved_map.png", base_fleet=base, outlines=outlines
        ),
        plot_algorithms(frame, fig_dir / "algorithms.png"),
    ]
    for day in sorted(set(frame["day"]) - {DEFAULT_DAY}):
        paths.append(plot_forecasts(frame, day, fig_dir / f"forecasts_{day}.png"))
    paths.append(plot_sensitivity(frame, fig_dir / "sensitivity.png"))
    return [p for p in paths if p is not None]


def run_of(frame: pd.DataFrame, rep: str, forecast: str, fleet: int | None) -> str | None:
    """Folder name of the default-day run with the paper's H and N_S (a cell's lowest seed),
    or None."""
    rows = paper_runs(frame)
    rows = rows[(rows["repositioning"] == rep) & (rows["forecast"] == forecast)]
    rows = rows[(rows["fleet"] == fleet) & ~rows["lock_assigned"].astype(bool)]
    return None if rows.empty else str(rows["first_run"].iloc[0])


def ci_of(rows: pd.DataFrame, key: str) -> pd.Series:
    """The CI half widths of `key` (0 where a cell has none), indexed like `rows`."""
    return rows[f"{key}_ci"].astype(float).fillna(0.0)


# -- served and VRH against fleet size ---------------------------------------------------------


def plot_fleet_sizes(frame: pd.DataFrame, path: Path) -> Path | None:
    rows = paper_runs(frame)
    series = [
        (
            "sampling (perfect forecast)",
            rows[(rows.repositioning == "sampling") & (rows.forecast == "perfect")],
            COLOURS["sampling"],
        ),
        ("no repositioning", rows[rows.repositioning == "none"], COLOURS["none"]),
    ]
    series = [s for s in series if not s[1].empty]
    if not series:
        return None
    fleets = sorted(set().union(*(set(s[1]["fleet"]) for s in series)))
    fig = new_figure(10, 4)
    axes = fig.subplots(1, 2)
    panels = (
        ("served", "served requests", "{:.0f}"),
        ("vrh_per_vehicle_h", "VRH per vehicle [h]", "{:.1f}"),
    )
    width = 0.8 / len(series)
    for ax, (key, label, fmt) in zip(axes, panels, strict=True):
        for i, (name, s, colour) in enumerate(series):
            by_fleet = s.set_index("fleet")[key]
            ci = ci_of(s, key).set_axis(s["fleet"])
            x = np.arange(len(fleets)) + (i - (len(series) - 1) / 2) * width
            values = [by_fleet.get(f, np.nan) for f in fleets]
            errors = [ci.get(f, 0.0) for f in fleets]
            bars = ax.bar(
                x, values, width, yerr=errors, label=name, color=colour, error_kw=ERROR_BARS
            )
            if key == "served":
                shares = s.set_index("fleet")["served_share"]
                texts = [f"{100 * shares.get(f, np.nan):.0f} %" for f in fleets]
            else:
                texts = [fmt.format(v) for v in values]
            ax.bar_label(bars, texts, fontsize=8, padding=2)
        ax.set_xticks(np.arange(len(fleets)), [str(f) for f in fleets])
        ax.set_xlabel("fleet size [vehicles]")
        ax.set_ylabel(label)
        ax.margins(y=0.12)
    requests = rows["requests"].max()
    axes[0].axhline(requests, color="black", lw=0.8, ls="--")
    axes[0].text(-0.45, requests, f"{requests:.0f} requests", va="bottom", fontsize=8)
    fig.legend(
        *axes[0].get_legend_handles_labels(), loc="outside lower center", ncols=2, fontsize=8
    )
    fig.suptitle(f"With and without repositioning, {DEFAULT_DAY}")
    return save(fig, path)


# -- fleet states over the day -----------------------------------------------------------------


def plot_fleet_states(
    frame: pd.DataFrame, out_dir: Path, path: Path, *, base_fleet: int | None
) -> Path | None:
    panels = []
    for rep, forecast, title in (
        ("none", "", "no repositioning"),
        ("sampling", "perfect", "sampling (perfect forecast)"),
    ):
        name = run_of(frame, rep, forecast, base_fleet)
        table = Path(out_dir) / "runs" / str(name) / "fleet_states.csv"
        if name is not None and table.exists():
            panels.append((title, pd.read_csv(table)))
    if not panels:
        return None
    end_s = max(float(states["time_s"].iloc[-1]) for _, states in panels)
    panels = [(title, _pad_to(states, end_s)) for title, states in panels]
    fig = new_figure(10, 3.2 * len(panels))
    axes = np.atleast_1d(fig.subplots(len(panels), 1, sharex=True, sharey=True))
    for ax, (title, states) in zip(axes, panels, strict=True):
        _stack_states(ax, states)
        ax.set_title(f"{title}, {base_fleet} vehicles", fontsize=10)
        ax.set_ylabel("vehicles")
    axes[-1].set_xlabel("time of day [h]")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles[::-1], labels[::-1], loc="outside right center", fontsize=8)
    return save(fig, path)


def _pad_to(states: pd.DataFrame, end_s: float) -> pd.DataFrame:
    """The table run on to `end_s` in its last state (a run whose vehicles finished earlier)."""
    last = states.iloc[-1]
    if last["time_s"] >= end_s:
        return states
    tail = pd.DataFrame([last.to_dict() | {"time_s": end_s}])
    return pd.concat([states, tail], ignore_index=True)


def _stack_states(ax: Axes, states: pd.DataFrame) -> None:
    occupied = [c for c in states.columns if c.startswith("occupied_")]
    columns = ["idle", "repositioning", "to_pickup", *occupied]
    colours = [STATE_COLOURS[c] for c in columns[:3]]
    colours += [OCCUPIED_CMAP[min(i, len(OCCUPIED_CMAP) - 1)] for i in range(len(occupied))]
    labels = ["idle", "repositioning", "to pick-up"]
    labels += [f"occupancy {c.split('_')[1]}" for c in occupied]
    hours = states["time_s"].to_numpy() / 3600.0
    ax.stackplot(
        hours, [states[c].to_numpy() for c in columns], colors=colours, labels=labels, linewidth=0
    )
    ax.set_xlim(hours[0], hours[-1])
    ax.set_ylim(0, states[columns].sum(axis=1).max())
    ax.set_xticks(np.arange(np.ceil(hours[0]), hours[-1] + 1e-9, 2))


# -- KPIs per algorithm and forecast -----------------------------------------------------------


def _variants(rows: pd.DataFrame, forecasts: Sequence[str]) -> list[tuple[str, str]]:
    out = []
    for rep in ALGORITHMS:
        for fc in ("",) if rep in ("none", "react") else forecasts:
            if not rows[(rows.repositioning == rep) & (rows.forecast == fc)].empty:
                out.append((rep, fc))
    return out


def _label(rep: str, fc: str) -> str:
    return LABELS[rep] + (f" ({fc})" if fc else "")


def plot_algorithms(frame: pd.DataFrame, path: Path) -> Path | None:
    rows = paper_runs(frame)
    variants = _variants(rows, ("perfect", "myopic"))
    if not variants:
        return None
    fleets = sorted(set(rows["fleet"]))
    fig = new_figure(13, 7)
    axes = fig.subplots(2, 3).ravel()
    width = 0.85 / len(variants)
    for ax, (key, label, scale) in zip(axes, KPI_PANELS, strict=False):
        for i, (rep, fc) in enumerate(variants):
            mine = rows[(rows.repositioning == rep) & (rows.forecast == fc)]
            by_fleet = mine.set_index("fleet")[key]
            ci = ci_of(mine, key).set_axis(mine["fleet"])
            x = np.arange(len(fleets)) + (i - (len(variants) - 1) / 2) * width
            values = [scale * float(by_fleet.get(f, np.nan) or np.nan) for f in fleets]
            ax.bar(
                x,
                values,
                width,
                yerr=[scale * float(ci.get(f, 0.0)) for f in fleets],
                error_kw=ERROR_BARS,
                color=COLOURS[rep],
                hatch=HATCH[fc],
                edgecolor="white",
                linewidth=0.3,
                label=_label(rep, fc),
            )
        ax.set_xticks(np.arange(len(fleets)), [str(f) for f in fleets])
        ax.set_xlabel("fleet size [vehicles]")
        ax.set_ylabel(label)
        _zoom(ax, rows[key].to_numpy(dtype=float) * scale, ci_of(rows, key).to_numpy() * scale)
    handles, labels = axes[0].get_legend_handles_labels()
    axes[-1].axis("off")
    axes[-1].legend(handles, labels, loc="center", fontsize=9, title="repositioning (forecast)")
    fig.suptitle(f"KPIs per repositioning algorithm and forecast, {DEFAULT_DAY}")
    return save(fig, path)


def _zoom(ax: Axes, values: np.ndarray, errors: np.ndarray | None = None) -> None:
    """Y range around the data and its error bars (bars of close values would all look alike
    from zero)."""
    err = np.zeros_like(values) if errors is None else np.nan_to_num(errors)
    keep = np.isfinite(values)
    if not keep.any():
        return
    lo, hi = float((values - err)[keep].min()), float((values + err)[keep].max())
    pad = max(hi - lo, abs(hi) * 0.02, 1e-9) * 0.15
    bottom = 0.0 if lo >= 0 and lo < 0.35 * hi else lo - pad
    ax.set_ylim(bottom, hi + pad)
    if lo < 0:
        ax.axhline(0.0, color="black", linewidth=0.6)


def plot_forecasts(frame: pd.DataFrame, day: str, path: Path) -> Path | None:
    rows = paper_runs(frame, day)
    forecasts = tuple(f for f in DAY2_FORECASTS if f in set(rows["forecast"])) or ("perfect",)
    reps = [r for r in ALGORITHMS if not rows[rows.repositioning == r].empty]
    if not reps:
        return None
    fig = new_figure(13, 3.6)
    panels = [p for p in KPI_PANELS if p[0] != "saved_distance"]
    axes = fig.subplots(1, len(panels))
    width = 0.8 / len(forecasts)
    for ax, (key, label, scale) in zip(axes, panels, strict=True):
        for j, rep in enumerate(reps):
            # algorithms without a forecast get one plain bar in the middle
            own = ("",) if rep in ("none", "react") else forecasts
            for fc in own:
                r = rows[(rows.repositioning == rep) & (rows.forecast == fc)]
                if r.empty:
                    continue
                offset = (forecasts.index(fc) - (len(forecasts) - 1) / 2) * width if fc else 0.0
                ax.bar(
                    j + offset,
                    scale * float(r[key].iloc[0]),
                    width,
                    yerr=scale * float(ci_of(r, key).iloc[0]),
                    error_kw=ERROR_BARS,
                    color=COLOURS[rep],
                    hatch=HATCH[fc],
                    edgecolor="white",
                    linewidth=0.3,
                )
        ax.set_xticks(np.arange(len(reps)), [LABELS[r] for r in reps], fontsize=8)
        ax.set_ylabel(label)
        _zoom(ax, rows[key].to_numpy(dtype=float) * scale, ci_of(rows, key).to_numpy() * scale)
    from matplotlib.patches import Patch

    legend = [
        Patch(facecolor="#cccccc", hatch=HATCH[fc], edgecolor="white", label=fc) for fc in forecasts
    ]
    fig.legend(handles=legend, loc="outside lower center", ncols=len(forecasts), fontsize=8)
    fleet = ", ".join(str(f) for f in sorted(set(rows["fleet"])))
    fig.suptitle(
        f"{day}: forecast {', '.join(forecasts)} ({DEFAULT_DAY} as history), fleet {fleet}"
    )
    return save(fig, path)


# -- sensitivity -------------------------------------------------------------------------------


def plot_sensitivity(frame: pd.DataFrame, path: Path) -> Path | None:
    rows = frame[
        (frame.repositioning == "sampling")
        & (frame.forecast == "perfect")
        & (frame.day == DEFAULT_DAY)
    ]
    varied = rows[(rows.horizon_s != DEFAULT_HORIZON_S) | (rows.samples != DEFAULT_SAMPLES)]
    if varied.empty:
        return None
    fleet = int(varied["fleet"].mode().iloc[0])
    rows = rows[rows.fleet == fleet]
    fig = new_figure(12, 3.6)
    axes = fig.subplots(1, 3)
    panels = (
        ("served_share", "served requests [%]", 100.0),
        ("empty_vkm_share", "empty vehicle km [%]", 100.0),
        ("repositioning_step_mean_s", "time per repositioning step [s]", 1.0),
    )
    markers = ("o", "s", "^", "D", "v")
    for ax, (key, label, scale) in zip(axes, panels, strict=True):
        for i, (n, group) in enumerate(sorted(rows.groupby("samples"), key=lambda g: g[0])):
            group = group.sort_values("horizon_s")
            ax.errorbar(
                group["horizon_s"] / 60.0,
                scale * group[key],
                yerr=scale * ci_of(group, key),
                marker=markers[i % 5],
                capsize=3,
                label=f"N_S = {int(n)}",
            )
        ax.set_xlabel("forecast horizon H [min]")
        ax.set_ylabel(label)
        ax.set_xticks(sorted(set(rows["horizon_s"] / 60.0)))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Sensitivity of sampling (perfect forecast), {fleet} vehicles")
    return save(fig, path)
