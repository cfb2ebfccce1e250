"""The map figure: unserved requests per zone on the community areas, idle time as circles.

Zone cells are drawn as the nearest-centroid (Voronoi) cells of the zone centroids, clipped to
the city's community areas, on a raster. The zones themselves are nearest centroid by travel
time, so the cells are an approximation of their shape; the colours are exact per zone.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.colors import LogNorm
from matplotlib.image import AxesImage
from matplotlib.path import Path as MplPath

from simulator_client.report.figures import new_figure, run_of, save

RASTER = 320
"""Raster cells along the longer side of the map."""


def community_area_rings(path: Path) -> list[np.ndarray]:
    """Outer rings (lon, lat arrays of shape (k, 2)) of every polygon in a GeoJSON file."""
    data = json.loads(Path(path).read_text())
    rings = []
    for feature in data["features"]:
        geom = feature["geometry"]
        polygons = [geom["coordinates"]] if geom["type"] == "Polygon" else geom["coordinates"]
        for polygon in polygons:
            rings.append(np.asarray(polygon[0], dtype=float))
    return rings


def _zone_frame(out_dir: Path, name: str) -> pd.DataFrame | None:
    folder = Path(out_dir) / "runs" / name
    if not (folder / "zones.csv").exists() or not (folder / "zone_geo.csv").exists():
        return None
    zones = pd.read_csv(folder / "zones.csv")
    geo = pd.read_csv(folder / "zone_geo.csv")
    zones = zones[zones["zone"] >= 0]
    return zones.merge(geo[["zone", "lon", "lat"]], on="zone", how="inner")


def plot_unserved_map(
    frame: pd.DataFrame,
    out_dir: Path,
    path: Path,
    *,
    base_fleet: int | None,
    outlines: Path | None = None,
) -> Path | None:
    if outlines is None:
        from services.data_paths import data_dir

        outlines = data_dir() / "chicago" / "community_areas.geojson"
    panels = []
    for rep, fc, title in (
        ("none", "", "no repositioning"),
        ("sampling", "perfect", "sampling (perfect forecast)"),
    ):
        name = run_of(frame, rep, fc, base_fleet)
        zones = None if name is None else _zone_frame(out_dir, name)
        if zones is not None and not zones.empty:
            panels.append((title, zones))
    if not panels:
        return None
    rings = community_area_rings(outlines) if Path(outlines).exists() else []
    top = max(float(z["unserved"].max()) for _, z in panels)
    norm = LogNorm(vmin=1.0, vmax=max(top, 10.0))
    idle_top_h = max(float(z["idle_vehicle_s"].max()) / 3600.0 for _, z in panels) or 1.0
    fig = new_figure(5.2 * len(panels) + 1.4, 6.4)
    axes = np.atleast_1d(fig.subplots(1, len(panels), sharex=True, sharey=True))
    image = None
    for ax, (title, zones) in zip(axes, panels, strict=True):
        image = _draw_panel(ax, zones, rings, norm, idle_top_h)
        total = int(zones["unserved"].sum())
        ax.set_title(f"{title}, {base_fleet} vehicles\n{total:,} unserved requests", fontsize=10)
    assert image is not None
    bar = fig.colorbar(image, ax=list(axes), shrink=0.7, pad=0.02)
    bar.set_label("unserved requests per zone (log scale; grey: none)")
    _size_legend(axes[-1], idle_top_h)
    return save(fig, path)


def _draw_panel(
    ax: Axes, zones: pd.DataFrame, rings: list[np.ndarray], norm: LogNorm, idle_top_h: float
) -> AxesImage:
    lon, lat = zones["lon"].to_numpy(), zones["lat"].to_numpy()
    points = np.concatenate(rings) if rings else np.column_stack([lon, lat])
    (x0, y0), (x1, y1) = points.min(axis=0), points.max(axis=0)
    pad = 0.01
    x0, x1, y0, y1 = x0 - pad, x1 + pad, y0 - pad, y1 + pad
    kx = np.cos(np.radians((y0 + y1) / 2))  # degrees of longitude are shorter
    nx = RASTER if (x1 - x0) * kx >= y1 - y0 else int(RASTER * (x1 - x0) * kx / (y1 - y0))
    ny = RASTER if (y1 - y0) > (x1 - x0) * kx else int(RASTER * (y1 - y0) / ((x1 - x0) * kx))
    gx, gy = np.meshgrid(np.linspace(x0, x1, max(nx, 2)), np.linspace(y0, y1, max(ny, 2)))
    cells = np.column_stack([gx.ravel(), gy.ravel()])
    nearest = _nearest(cells, lon, lat, kx)
    values = zones["unserved"].to_numpy(dtype=float)[nearest]
    inside = _inside(cells, rings) if rings else np.ones(len(cells), dtype=bool)
    zero = np.where(inside & (values <= 0), 1.0, np.nan)
    values = np.where(inside & (values > 0), values, np.nan)
    extent = (x0, x1, y0, y1)
    ax.imshow(
        zero.reshape(gx.shape),
        extent=extent,
        origin="lower",
        cmap="Greys",
        vmin=0,
        vmax=6,
        interpolation="nearest",
    )
    image = ax.imshow(
        values.reshape(gx.shape),
        extent=extent,
        origin="lower",
        cmap="YlOrRd",
        norm=norm,
        interpolation="nearest",
    )
    for ring in rings:
        ax.plot(ring[:, 0], ring[:, 1], color="#555555", lw=0.4)
    ax.scatter(lon, lat, s=4, color="black", zorder=3)
    idle_h = zones["idle_vehicle_s"].to_numpy() / 3600.0
    ax.scatter(
        lon,
        lat,
        s=_circle_area(idle_h, idle_top_h),
        facecolors="none",
        edgecolors="black",
        linewidths=0.8,
        zorder=4,
    )
    ax.set_aspect(1.0 / kx)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xticks([])
    ax.set_yticks([])
    return image


def _nearest(cells: np.ndarray, lon: np.ndarray, lat: np.ndarray, kx: float) -> np.ndarray:
    """Index of the nearest centroid of each cell (chunks: a cells x zones table is large)."""
    out = np.empty(len(cells), dtype=np.int64)
    for a in range(0, len(cells), 20_000):
        c = cells[a : a + 20_000]
        d2 = ((c[:, None, 0] - lon[None]) * kx) ** 2 + (c[:, None, 1] - lat[None]) ** 2
        out[a : a + 20_000] = d2.argmin(axis=1)
    return out


def _inside(cells: np.ndarray, rings: list[np.ndarray]) -> np.ndarray:
    inside = np.zeros(len(cells), dtype=bool)
    for ring in rings:
        (x0, y0), (x1, y1) = ring.min(axis=0), ring.max(axis=0)
        # the bounding box first: a point-in-polygon test of every cell is slow
        box = np.flatnonzero(
            (cells[:, 0] >= x0) & (cells[:, 0] <= x1) & (cells[:, 1] >= y0) & (cells[:, 1] <= y1)
        )
        if box.size:
            inside[box] |= MplPath(ring).contains_points(cells[box])
    return inside


def _circle_area(idle_h: np.ndarray, top_h: float) -> np.ndarray:
    """Marker area in points^2, proportional to idle time; the largest is 600."""
    return 600.0 * np.asarray(idle_h, dtype=float) / top_h


def _size_legend(ax: Axes, top_h: float) -> None:
    steps = [v for v in _nice_steps(top_h) if v > 0]
    handles = [
        ax.scatter(
            [],
            [],
            s=float(_circle_area(np.array([v]), top_h)[0]),
            facecolors="none",
            edgecolors="black",
            linewidths=0.8,
            label=f"{v:g} h",
        )
        for v in steps
    ]
    ax.legend(
        handles=handles,
        title="vehicle idle time",
        loc="lower left",
        fontsize=7,
        title_fontsize=7,
        labelspacing=1.2,
        borderpad=0.8,
        framealpha=0.85,
    )


def _nice_steps(top: float) -> list[float]:
    """Three round values up to `top` for the circle legend (e.g. 2, 10, 50 for 64)."""
    out = []
    for fraction in (1 / 25, 1 / 5, 1.0):
        v = top * fraction
        magnitude = 10 ** np.floor(np.log10(v)) if v > 0 else 1.0
        out.append(float(max(np.floor(v / magnitude), 1.0) * magnitude))
    return sorted(set(out))
