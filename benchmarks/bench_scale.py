"""Benchmark: the cost curve. How wall time, step times and memory grow with demand (and networks).

    python benchmarks/bench_scale.py [--part demand|network|all] [--factors 1 2 4]
        [--start 0h --end 24h] [--fleet 460] [--old /tmp/speed-old] [--clock wall|cpu]
        [--out /tmp/bench-scale] [--figure docs/perf_demand.png]

`--part demand`: the paper-scale day (both taxi days stacked, `bench_paper_day.stacked_trips`,
25,067 requests) at demand × k with the fleet × k (460 vehicles per ×1), sampling with the perfect
forecast, H = 2700 s, N_S = 3. Demand × k keeps every trip of the stacked day and adds k − 1
copies of it, each copy's start (and end) shifted by a seeded jitter of −15, 0 or +15 minutes
(one 15-minute reporting interval; the loader then places each copy's time inside its interval
and its nodes inside its tracts with the run's seed, as for every trip). Every factor runs with
the ×1 day's calibrated travel-time factor (`--time-factor`), so the network and the zones are
the same and only the demand grows. One `ridepool simulate` per factor, in a fresh process
(scenario cache warm); with `--old`, the other checkout's run of the same factor follows each run.
Per run: wall, CPU (user + sys), peak RSS, the 1-minute load before and after, wall per
simulated hour, the assignment batch and repositioning step statistics (kpis.json), served share.
Writes `scale.json` to `--out` and, with `--figure`, a log-log figure of the costs against demand.

`--part network` runs `benchmarks/bench_scale_network.py`'s `main` (networks of growing size).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import os
import resource
import subprocess
import sys
import time
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_paper_day import CPU_CLOCK, HERE, stacked_trips  # noqa: E402

from services.timefmt import parse_time_s  # noqa: E402

STAMP = "%m/%d/%Y %I:%M:%S %p"
JITTER_S = (-900, 0, 900)


def _stamp(value: datetime) -> str:
    """The Chicago Data Portal's timestamp format (hour without a leading zero)."""
    text = value.strftime(STAMP)
    date, clock, half = text.split(" ")
    return f"{date} {clock[1:] if clock.startswith('0') else clock} {half}"


def resampled_trips(base: Path, factor: int, out: Path, *, seed: int = 0) -> Path:
    """`base` and factor − 1 jittered copies of each of its rows (the module docstring)."""
    if factor == 1:
        return base
    rng = np.random.default_rng([seed, factor])
    with base.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = list(reader)
    start, end = header.index("TRIP_START_TIMESTAMP"), header.index("TRIP_END_TIMESTAMP")
    hour = header.index("TRIP_START_HOUR") if "TRIP_START_HOUR" in header else None
    path = out / f"{base.stem}-x{factor}.csv"
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for copy in range(factor):
            shifts = rng.choice(JITTER_S, size=len(rows)) if copy else np.zeros(len(rows), int)
            for row, shift_s in zip(rows, shifts.tolist(), strict=True):
                if shift_s:
                    t0 = datetime.strptime(row[start], STAMP)
                    moved = t0 + timedelta(seconds=shift_s)
                    if moved.date() != t0.date():
                        moved = t0  # keep the copy on the day
                    delta = moved - t0
                    row = list(row)
                    row[start] = _stamp(moved)
                    if row[end]:
                        row[end] = _stamp(datetime.strptime(row[end], STAMP) + delta)
                    if hour is not None:
                        row[hour] = f"{moved.hour + moved.minute / 60:g}"
                writer.writerow(row)
    return path


def calibrated_factor(trips: Path) -> float:
    """The travel-time factor `ridepool simulate --trips trips` would calibrate."""
    from services.calibration import calibration_factor
    from services.data_paths import data_dir
    from services.network.tntp import load_tntp_chicago
    from services.trips import load_trips

    chicago = data_dir() / "chicago"
    tntp = chicago / "network_tntp"
    network = load_tntp_chicago(
        tntp / "ChicagoRegional_net.tntp",
        tntp / "ChicagoRegional_node_wgs84.csv",
        chicago / "city_boundary.geojson",
    )
    table, _ = load_trips(trips, network)
    return calibration_factor(table, network)


def simulate(checkout: Path, trips: Path, fleet: int, factor: float, out: Path, args) -> dict:
    venv = checkout / ".venv" / "bin"
    head = [str(venv / "ridepool")]
    if args.clock == "cpu":
        head = [str(venv / "python"), "-c", CPU_CLOCK]
    cmd = [
        *head, "simulate",
        "--trips", str(trips), "--fleet", str(fleet), "--time-factor", repr(factor),
        "--start", args.start, "--end", args.end,
        "--repositioning", "sampling", "--forecast", "perfect",
        "--horizon-s", "2700", "--samples", "3",
        "--out", str(out), "--no-progress", "--json",
    ]  # fmt: skip
    if args.workers is not None and checkout == HERE:
        cmd += ["--workers", args.workers]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=checkout)
    wall_s = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    kpis = json.loads((out / "kpis.json").read_text())
    hours = (parse_time_s(args.end) - parse_time_s(args.start)) / 3600.0
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "checkout": str(checkout),
        "step_clock": args.clock,
        "requests": kpis["requests"],
        "fleet": fleet,
        "served_share": kpis["served_share"],
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "wall_per_sim_hour_s": wall_s / hours,
        "cpu_per_sim_hour_s": cpu_s / hours,
        "peak_rss_mb": after.ru_maxrss / 1024.0,
        "load_1min_before": load_before,
        "load_1min_after": os.getloadavg()[0],
        "assignment_step_s": kpis["assignment_step_s"],
        "repositioning_step_s": kpis["repositioning_step_s"],
        "peak_memory_mb": kpis.get("peak_memory_mb"),
    }


def demand_part(args: argparse.Namespace) -> dict:
    args.out.mkdir(parents=True, exist_ok=True)
    base = stacked_trips(args.out)
    factor = calibrated_factor(base)
    runs: dict[str, dict] = {}
    for k in args.factors:
        trips = resampled_trips(base, k, args.out, seed=args.seed)
        fleet = args.fleet * k
        runs[f"x{k}"] = {"new": simulate(HERE, trips, fleet, factor, args.out / f"x{k}-new", args)}
        if args.old is not None:
            old = simulate(args.old, trips, fleet, factor, args.out / f"x{k}-old", args)
            runs[f"x{k}"]["old"] = old
            runs[f"x{k}"]["cpu_ratio"] = old["cpu_s"] / runs[f"x{k}"]["new"]["cpu_s"]
            runs[f"x{k}"]["wall_ratio"] = old["wall_s"] / runs[f"x{k}"]["new"]["wall_s"]
        (args.out / "scale.json").write_text(json.dumps(runs, indent=2, sort_keys=True))
    report = {"time_factor": factor, "start": args.start, "end": args.end, "runs": runs}
    (args.out / "scale.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    if args.figure is not None:
        figure(report, args.figure)
    return report


def figure(report: dict, path: Path) -> None:
    """Log-log: each cost against the number of requests (new code; old dashed if measured)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    costs = (
        ("wall per simulated hour (s)", lambda r: r["wall_per_sim_hour_s"]),
        ("CPU per simulated hour (s)", lambda r: r["cpu_per_sim_hour_s"]),
        ("assignment batch median (s)", lambda r: r["assignment_step_s"]["median"]),
        ("repositioning step median (s)", lambda r: r["repositioning_step_s"]["median"]),
        ("peak RSS (MB)", lambda r: r["peak_rss_mb"]),
    )
    fig, ax = plt.subplots(figsize=(7, 5))
    for which, style in (("new", "-o"), ("old", "--x")):
        runs = [v[which] for v in report["runs"].values() if which in v]
        if not runs:
            continue
        x = [r["requests"] for r in runs]
        for k, (label, get) in enumerate(costs):
            ax.loglog(x, [get(r) for r in runs], style, color=f"C{k}", label=f"{label}, {which}")
    ax.set_xlabel("requests in the run (demand × 1, 2, 4; fleet scaled alike)")
    ax.set_title(f"Cost against demand ({report['start']}–{report['end']}, sampling, N_S = 3)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def network_part(args: argparse.Namespace) -> None:
    path = Path(__file__).resolve().parent / "bench_scale_network.py"
    if not path.exists():
        print("network part: benchmarks/bench_scale_network.py is absent (routing's benchmark)")
        return
    spec = importlib.util.spec_from_file_location("bench_scale_network", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.argv = [str(path), *args.network_args]
    module.main()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--part", choices=("demand", "network", "all"), default="demand")
    ap.add_argument("--factors", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--start", default="0h")
    ap.add_argument("--end", default="24h")
    ap.add_argument("--fleet", type=int, default=460, help="vehicles at demand × 1")
    ap.add_argument("--seed", type=int, default=0, help="seed of the copies' jitter")
    ap.add_argument("--workers", default=None, help="--workers of the new code (default: its own)")
    ap.add_argument("--old", type=Path, default=None, help="another checkout (with .venv)")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall", help="step timer")
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench-scale"))
    ap.add_argument("--figure", type=Path, default=None, help="write the log-log figure here")
    ap.add_argument(
        "--network-args", nargs=argparse.REMAINDER, default=[], help="passed to the network part"
    )
    args = ap.parse_args()
    if args.part in ("demand", "all"):
        print(json.dumps(demand_part(args), indent=2, sort_keys=True))
    if args.part in ("network", "all"):
        network_part(args)


if __name__ == "__main__":
    sys.exit(main())
