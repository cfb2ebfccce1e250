"""The paper's case study (§5-6) as grids of runs (`RunSpec`s); `experiments.runner` runs them.

Each spec is one `ridepool simulate` run (`RunSpec.simulate_argv`) in `DIR/runs/<name>/`.
- `paper_grid`: repositioning {none, react, qt, hor, sampling} x forecast {perfect, myopic}
  (none and react once) x fleet {base * 5/6, base, base * 7/6} on 2022-05-16, plus the other taxi
  day 2022-05-17 with perfect, myopic, historical (2022-05-16's demand) and learned (fitted on
  2022-05-16, `repositioner.forecast_learned`) at the base fleet;
- `quick_paper_grid`: a smoke test of the same, on 07:00-09:00 with small fleets;
- `sensitivity_grid`: sampling with the perfect forecast at the base fleet, H x N_S.

BASE_FLEET (230) is the fleet at which sampling with the perfect forecast serves 88-90 % of the
day, as the paper's 300 served 88 %: found by whole-day runs that served 87.5 % at 220,
89.2 % at 230, 90.9 % at 240 and 94.2 % at 270 vehicles (81.1 % at 192 in the grid itself;
docs/RESULTS.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from services.timefmt import format_hhmm

DAY_S = 86_400.0
DEFAULT_DAY = "2022-05-16"
OTHER_DAY = "2022-05-17"
DAY_TRIPS = {DEFAULT_DAY: "taxi_trips_2022-05-16.csv", OTHER_DAY: "taxi_trips_2022-05-17.csv"}
BASE_FLEET = 230
QUICK_BASE_FLEET = 30
QUICK_WINDOW_S = (7 * 3600.0, 9 * 3600.0)
ALGORITHMS = ("none", "react", "qt", "hor", "sampling")
FORECASTS = ("perfect", "myopic")
DAY2_FORECASTS = ("perfect", "myopic", "historical", "learned")
HORIZONS_S = (1800.0, 2700.0, 3600.0)
SAMPLES = (1, 3, 5)
DEFAULT_HORIZON_S, DEFAULT_SAMPLES, DEFAULT_GAMMA = 2700.0, 3, 0.5


@dataclass(frozen=True)
class RunSpec:
    """One run of a grid: what `ridepool simulate` gets, and the folder name."""

    name: str
    repositioning: str
    forecast: str | None
    """None for none and react (they use no forecast)."""
    fleet: int
    day: str = DEFAULT_DAY
    start_s: float = 0.0
    end_s: float = DAY_S
    horizon_s: float = DEFAULT_HORIZON_S
    samples: int = DEFAULT_SAMPLES
    gamma: float = DEFAULT_GAMMA
    seed: int = 0
    lock_assigned: bool = False
    """`--lock-assigned`: assigned, unpicked requests stay with their vehicle (not eq. 9)."""
    time_factor: float | None = None
    """`--time-factor`: a seed k > 0 runs on seed 0's calibrated network (`with_seeds`)."""
    scenario: str = "chicago"
    """`--scenario` (the tests' small grids run on fleetpy-example)."""

    def simulate_argv(self, *, trips_dir: Path | None = None) -> list[str]:
        """The `ridepool simulate` options of this run (without --out)."""
        argv = ["--fleet", str(self.fleet), "--repositioning", self.repositioning]
        if self.scenario != "chicago":
            argv += ["--scenario", self.scenario]
        if self.forecast is not None:
            argv += ["--forecast", self.forecast]
        if self.day != DEFAULT_DAY:
            folder = trips_dir if trips_dir is not None else Path("data/chicago")
            argv += ["--trips", str(folder / DAY_TRIPS[self.day])]
        if (self.start_s, self.end_s) != (0.0, DAY_S):
            argv += ["--start", _clock(self.start_s), "--end", _clock(self.end_s)]
        if self.repositioning == "sampling":
            if self.horizon_s != DEFAULT_HORIZON_S:
                argv += ["--horizon-s", f"{self.horizon_s:g}"]
            if self.samples != DEFAULT_SAMPLES:
                argv += ["--samples", str(self.samples)]
            if self.gamma != DEFAULT_GAMMA:
                argv += ["--gamma", f"{self.gamma:g}"]
        if self.seed != 0:
            argv += ["--seed", str(self.seed)]
        if self.lock_assigned:
            argv.append("--lock-assigned")
        if self.time_factor is not None:
            argv += ["--time-factor", repr(float(self.time_factor))]
        return argv

    def command(self, out_dir: str = "DIR") -> str:
        return " ".join(["ridepool simulate", *self.simulate_argv(), "--out", out_dir])

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunSpec:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})


def _clock(t_s: float) -> str:
    return format_hhmm(t_s).replace(":", "h") + "m" if t_s % 3600 else f"{int(t_s // 3600)}h"


def round_half_up(x: float) -> int:
    """Nearest integer, halves up (Python's round() would send 192.5 to 192)."""
    return int(math.floor(x + 0.5))


def fleet_sizes(base: int) -> tuple[int, int, int]:
    """(base * 5/6, base, base * 7/6), rounded: the paper's 250 / 300 / 350 around 300."""
    if base < 1:
        raise ValueError(f"base fleet {base} must be at least 1 vehicle")
    return (round_half_up(base * 5 / 6), base, round_half_up(base * 7 / 6))


def run_name(
    repositioning: str,
    forecast: str | None,
    fleet: int,
    *,
    day: str = DEFAULT_DAY,
    horizon_s: float = DEFAULT_HORIZON_S,
    samples: int = DEFAULT_SAMPLES,
) -> str:
    """'sampling-perfect-f230', 'none-f230', '0517-sampling-historical-f230',
    'sampling-perfect-f230-h1800-n1' (H and N_S only when not the paper's 2700 s and 3)."""
    parts = [] if day == DEFAULT_DAY else [day[5:].replace("-", "")]
    parts += [repositioning] + ([forecast] if forecast else []) + [f"f{fleet}"]
    if (horizon_s, samples) != (DEFAULT_HORIZON_S, DEFAULT_SAMPLES):
        parts += [f"h{horizon_s:g}", f"n{samples}"]
    return "-".join(parts)


def _spec(rep: str, fc: str | None, fleet: int, window: tuple[float, float], **kw: Any) -> RunSpec:
    return RunSpec(
        name=run_name(rep, fc, fleet, **kw),
        repositioning=rep,
        forecast=fc,
        fleet=fleet,
        start_s=window[0],
        end_s=window[1],
        **kw,
    )


Variant = tuple[str, str | None]
"""(repositioning, forecast); forecast None for none and react."""


def variants(forecasts: Sequence[str], algorithms: Sequence[str] = ALGORITHMS) -> list[Variant]:
    """Every algorithm with every forecast; none and react once, without one."""
    out: list[Variant] = []
    for rep in algorithms:
        out += [(rep, None)] if rep in ("none", "react") else [(rep, fc) for fc in forecasts]
    return out


def paper_grid(
    *,
    base_fleet: int = BASE_FLEET,
    window: tuple[float, float] = (0.0, DAY_S),
    base_variants: Sequence[Variant] | None = None,
    side_variants: Sequence[Variant] | None = None,
    other_day_variants: Sequence[Variant] | None = None,
) -> list[RunSpec]:
    """The fleet x algorithm x forecast grid on 2022-05-16, then 2022-05-17 at the base fleet.

    `base_variants` run at the base fleet, `side_variants` at base * 5/6 and base * 7/6 (both
    default: every algorithm with perfect and myopic), `other_day_variants` on 2022-05-17 at the
    base fleet (default: every algorithm with perfect, myopic, historical and learned; () for
    none)."""
    base_variants = variants(FORECASTS) if base_variants is None else base_variants
    side_variants = variants(FORECASTS) if side_variants is None else side_variants
    if other_day_variants is None:
        other_day_variants = variants(DAY2_FORECASTS)
    specs: list[RunSpec] = []
    for fleet in fleet_sizes(base_fleet):
        for rep, fc in base_variants if fleet == base_fleet else side_variants:
            specs.append(_spec(rep, fc, fleet, window))
    for rep, fc in other_day_variants:
        specs.append(_spec(rep, fc, base_fleet, window, day=OTHER_DAY))
    return specs


def quick_paper_grid(*, base_fleet: int = QUICK_BASE_FLEET) -> list[RunSpec]:
    """07:00-09:00: every variant at the base fleet, none and sampling (perfect) at the other
    two sizes, sampling with the historical forecast on the second day (13 runs)."""
    return paper_grid(
        base_fleet=base_fleet,
        window=QUICK_WINDOW_S,
        side_variants=[("none", None), ("sampling", "perfect")],
        other_day_variants=[("sampling", "historical")],
    )


def sensitivity_grid(
    *,
    base_fleet: int = BASE_FLEET,
    window: tuple[float, float] = (0.0, DAY_S),
    horizons_s: Sequence[float] = HORIZONS_S,
    samples: Sequence[int] = SAMPLES,
) -> list[RunSpec]:
    """Sampling, perfect forecast, base fleet: every (H, N_S). (2700 s, 3) is the paper grid's
    base run under the same name, so a shared folder runs it once."""
    return [
        _spec("sampling", "perfect", base_fleet, window, horizon_s=float(h), samples=int(n))
        for h in horizons_s
        for n in samples
    ]


def seed_suffix(seed: int) -> str:
    """'' for seed 0 (the unseeded grid's names), else '-s<seed>'."""
    return f"-s{seed}" if seed else ""


def cell_name(name: str, seed: int) -> str:
    """The run's name without its seed suffix: the name of its cell."""
    suffix = seed_suffix(seed)
    return name[: -len(suffix)] if suffix and name.endswith(suffix) else name


def with_seeds(
    specs: Sequence[RunSpec], seeds: int, time_factors: Mapping[str, float] | None = None
) -> list[RunSpec]:
    """Every spec with seeds 0 .. seeds - 1 (seed 0 keeps its name, seed k gets '-s<k>'): the
    seed draws the trips' times (within their 15 min) and nodes (within their tract), the
    fleet's placement and every repositioning step's generator (sampling's samples), so the
    runs of a cell are independent draws of the same day. The road network stays the same:
    seed k > 0 runs with `time_factors[day]`, the factor seed 0 calibrated for its day
    (`calibrated_factors`; else each seed would calibrate its own, and build its own zones)."""
    if seeds < 1:
        raise ValueError(f"--seeds {seeds} must be at least 1")
    factors = time_factors or {}
    return [
        replace(
            s, name=s.name + seed_suffix(k), seed=k, time_factor=factors.get(s.day) if k else None
        )
        for s in specs
        for k in range(seeds)
    ]


def run_order(spec: RunSpec) -> tuple[int, float]:
    """The order a grid's runs start in: seed by seed (a grid stopped early has every cell with
    as many seeds as possible), within a seed the longest first (the workers finish together)."""
    return (spec.seed, -cost_estimate(spec))


def cost_estimate(spec: RunSpec) -> float:
    """Relative run time (about 1 is 40 s of a whole-day run at 230 vehicles, unloaded)."""
    hours = (spec.end_s - spec.start_s) / 3600.0
    base = 1.0 + spec.fleet / 200.0
    if spec.repositioning == "sampling":
        base += 2.0 * spec.samples / 3 * spec.horizon_s / 2700.0
    return hours * base
