"""Cost curve over network size: TNTP Chicago, FleetPy's example network, a synthetic 50k city.

    python benchmarks/bench_scale_network.py --out /tmp/scale_network [--cases fleetpy,...]
        [--synthetic /tmp/synth50k] [--figure docs/perf_network.png]

Each case is one whole `ridepool simulate` process of a 2-hour slice, run twice (the first run
fills the caches and compiles; the second, warm one is reported), under `/usr/bin/time -v`:
(with sampling repositioning, N_S = 1, except on the synthetic network)
wall time per simulated hour, assignment batch and repositioning step statistics (from
kpis.json), peak resident memory (the process's maximum RSS, memory-mapped table pages read
included) and the routing mode in force. Writes `scale_network.json` and `scale_network.csv`
to --out (rows of earlier runs in --out are kept, a case run again replaces its row), and with
--figure a log-log plot of the costs against the node count.
The synthetic network comes from `benchmarks/gen_synthetic_network.py` (written on first use).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HOURS = 2.0
REPOSITIONING = ["--repositioning", "sampling", "--forecast", "perfect", "--samples", "1"]

CASES: dict[str, dict] = {
    "chicago": {
        "scenario": ["--scenario", "chicago", "--subsample", "0.1"],
        "run": ["--fleet", "60", "--start", "16h", "--end", "18h"],
    },
    "fleetpy": {
        "scenario": ["--scenario", "fleetpy-example", "--demand", "example_400"],
        "run": ["--fleet", "10"],
    },
    "fleetpy-on-demand": {
        "scenario": ["--scenario", "fleetpy-example", "--demand", "example_400"]
        + ["--routing", "on-demand"],
        "run": ["--fleet", "10"],
    },
    "synthetic-50k": {
        "scenario": ["--scenario", "fleetpy-example", "--demand", "example_400"],
        "run": ["--fleet", "10"],
        "synthetic": True,
        "repositioning": False,  # every sampled request's origin would cost a Dijkstra row
    },
}


def _time_v(stderr: str) -> tuple[float, float, float]:
    """(wall s, user + system CPU s, max RSS MB) from `/usr/bin/time -v` output."""
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (\S+)", stderr)
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", stderr)
    if wall is None or rss is None:
        raise RuntimeError(f"no /usr/bin/time output in:\n{stderr[-2000:]}")
    parts = [float(p) for p in wall.group(1).split(":")]
    seconds = sum(p * 60**i for i, p in enumerate(reversed(parts)))
    cpu = sum(float(x) for x in re.findall(r"(?:User|System) time \(seconds\): (\S+)", stderr))
    return seconds, cpu, int(rss.group(1)) / 1024.0


def run_case(name: str, case: dict, out: Path, synthetic: Path, repositioning: bool) -> dict:
    env = dict(os.environ)
    if case.get("synthetic"):
        if not (synthetic / "fleetpy_example").exists():
            gen = REPO / "benchmarks" / "gen_synthetic_network.py"
            subprocess.run([sys.executable, gen, "--out", synthetic], check=True)
        env["RIDEPOOL_DATA_DIR"] = str(synthetic)
    repositioning = repositioning and case.get("repositioning", True)
    extra = REPOSITIONING if repositioning else []
    folder = out / name
    cli = [sys.executable, "-m", "simulator_client.cli"]
    argv = ["/usr/bin/time", "-v", "nice", "-n", "5", *cli, "simulate", *case["scenario"]]
    argv += [*case["run"], *extra, "--out", str(folder), "--no-progress", "--json"]
    result = {}
    load = os.getloadavg()[0]
    for attempt in ("cold", "warm"):
        proc = subprocess.run(argv, env=env, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"{name} ({attempt}) failed:\n{proc.stderr[-3000:]}")
        wall_s, cpu_s, rss_mb = _time_v(proc.stderr)
        kpis = json.loads(proc.stdout[proc.stdout.index("{") :])
        result = {
            "case": name,
            "run": attempt,
            "nodes": None,
            "routing": kpis.get("routing"),
            "repositioning": "sampling N_S=1" if repositioning else "none",
            "wall_s": round(wall_s, 2),
            "cpu_s": round(cpu_s, 2),
            "wall_per_sim_hour_s": round(wall_s / HOURS, 2),
            "peak_rss_mb": round(rss_mb, 1),
            "peak_memory_mb_kpis": kpis.get("peak_memory_mb"),
            "batch_median_s": kpis["assignment_step_s"].get("median"),
            "batch_p95_s": kpis["assignment_step_s"].get("p95"),
            "reposition_median_s": (kpis.get("repositioning_step_s") or {}).get("median"),
            "reposition_p95_s": (kpis.get("repositioning_step_s") or {}).get("p95"),
            "served_share": kpis.get("served_share"),
            "load_1min": round(load, 1),
        }
        print(json.dumps(result), flush=True)  # noqa: T201
    show = [*cli, "scenario", "show", "--json", *case["scenario"]]
    summary = subprocess.run(show, env=env, capture_output=True, text=True, check=True).stdout
    result["nodes"] = json.loads(summary[summary.index("{") :])["nodes"]
    return result


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted((r for r in rows if r["nodes"]), key=lambda r: r["nodes"])
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for r in rows:
        r["cpu_per_sim_hour_s"] = r["cpu_s"] / HOURS
    series = (  # markers only: the cases differ in routing mode and workload, not only in size
        ("cpu_per_sim_hour_s", "CPU per simulated hour (s)", "o"),
        ("batch_median_s", "assignment batch median (s)", "s"),
        ("reposition_median_s", "repositioning step median (s)", "^"),
        ("peak_rss_mb", "peak memory (MB)", "d"),
    )
    for key, label, style in series:
        pts = [(r["nodes"], r[key]) for r in rows if r.get(key)]
        if pts:
            ax.plot(*zip(*pts, strict=True), style, label=label)
    for r in rows:
        ax.annotate(f"{r['case']}\n({r['routing']})", (r["nodes"], r["peak_rss_mb"]), fontsize=7)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("network nodes")
    ax.set_title("Cost against network size (2-hour slices)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--cases", default=",".join(CASES), help=f"comma list of {list(CASES)}")
    p.add_argument("--synthetic", type=Path, default=Path("/tmp/synth50k"))
    p.add_argument("--no-repositioning", action="store_true")
    p.add_argument("--figure", type=Path, default=None)
    p.add_argument(
        "--figure-only", action="store_true", help="plot the rows already in --out, run nothing"
    )
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "scale_network.json"
    rows = json.loads(path.read_text()) if path.exists() else []
    if not args.figure_only:
        for name in args.cases.split(","):
            row = run_case(name, CASES[name], args.out, args.synthetic, not args.no_repositioning)
            rows = [r for r in rows if r["case"] != name] + [row]  # a rerun replaces its row
            path.write_text(json.dumps(rows, indent=2) + "\n")
    with open(args.out / "scale_network.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=sorted({k for r in rows for k in r}))
        writer.writeheader()
        writer.writerows(rows)
    if args.figure is not None:
        figure(rows, args.figure)


if __name__ == "__main__":
    main()
