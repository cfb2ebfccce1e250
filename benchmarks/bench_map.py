"""Benchmark: the fleet map with 500 vehicles: stream message size, and the page's frame time.

    python benchmarks/bench_map.py [--fleet 500] [--start 7h] [--end 7h15m] [--draws 300]

The dispatcher (in this process, on uvicorn on 127.0.0.1, in-memory store, no repositioning)
gets a Chicago slice replayed by the replay client (`run_replay`, over HTTP) while an SSE client
reads `GET /stream` and headless Chromium (Debian's package) shows `GET /map`. Reported:
  - the `batch` messages' size in bytes (median, max, per vehicle) as read off the stream, and
    the time to build one (the hub's store read and JSON encoding, off the batch's thread);
  - the page's frame time, timed by performance.now() in the page: `fleetMap.drawOnce()` (one
    full redraw of the overlay: vehicles, requests, arrows) `--draws` times after the replay,
    without and with a pixel read back (which waits for the rasterisation); `--draws` frames of
    `fleetMap.measureFrames` (a redraw with read-back in each requestAnimationFrame, and the
    interval between frames: 16.7 ms is 60 fps); and the draws the page itself made in
    requestAnimationFrame while the replay ran;
  - the replay's wall time and median batch time (the dispatcher's `duration_s`) watched (this
    process's stream reader and the page) and, first, the same replay on a fresh dispatcher
    unwatched, and with one `curl` reading the stream (another process).
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import httpx  # noqa: E402
import uvicorn  # noqa: E402

from dispatcher.api.app import create_app  # noqa: E402
from dispatcher.api.settings import DispatcherSettings  # noqa: E402
from services.scenario_build import ScenarioConfig, build_scenario  # noqa: E402
from services.state.memory import MemoryFleetStore  # noqa: E402
from services.timefmt import parse_time_s  # noqa: E402
from simulator_client.replay.client import run_replay  # noqa: E402
from simulator_client.replay.http_client import DispatcherClient  # noqa: E402

CHROMIUM = "/usr/bin/chromium"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def read_stream(url: str, sizes: list[tuple[str, int]], stop: threading.Event) -> None:
    """Collect (event, data bytes) of every message on `url` until `stop`."""
    try:
        with httpx.Client(timeout=None) as http, http.stream("GET", url) as response:
            event = ""
            for line in response.iter_lines():
                if stop.is_set():
                    return
                if line.startswith("event:"):
                    event = line[6:].strip()
                elif line.startswith("data:"):
                    sizes.append((event, len(line[5:].strip().encode())))
    except httpx.HTTPError:
        if not stop.is_set():
            raise


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fleet", type=int, default=500)
    ap.add_argument("--start", default="7h")
    ap.add_argument("--end", default="7h15m")
    ap.add_argument("--draws", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    start_s, end_s = parse_time_s(args.start), parse_time_s(args.end)

    from playwright.sync_api import sync_playwright

    sc = build_scenario(ScenarioConfig(name="chicago", seed=args.seed))
    settings = DispatcherSettings(start_s=start_s, end_s=end_s, repositioning=False)

    def serve() -> tuple[Any, uvicorn.Server, threading.Thread, str]:
        app = create_app(settings, store=MemoryFleetStore(), scenario=sc)
        port = free_port()
        config = uvicorn.Config(
            app, host="127.0.0.1", port=port, log_level="warning", timeout_graceful_shutdown=2
        )
        server = uvicorn.Server(config)
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        while not server.started:
            time.sleep(0.05)
        return app, server, thread, f"http://127.0.0.1:{port}"

    def replay(url: str) -> tuple[Any, float]:
        with DispatcherClient(url) as api:
            t0 = time.perf_counter()
            result = run_replay(
                sc, api, fleet_size=args.fleet, start_s=start_s, end_s=end_s, seed=args.seed,
                progress=False,
            )  # fmt: skip
            return result, time.perf_counter() - t0

    # the same replay with nobody watching, and with one stream client in another process
    # (curl: no share of this process's GIL), side by side
    _, server, thread, url = serve()
    alone, alone_s = replay(url)
    server.should_exit = True
    thread.join(timeout=10)
    app, server, thread, url = serve()
    curl = subprocess.Popen(["curl", "-sN", f"{url}/stream", "-o", os.devnull])
    deadline = time.monotonic() + 30.0
    while not getattr(app.state, "stream_hub", None) or not app.state.stream_hub.clients:
        if time.monotonic() > deadline:
            raise RuntimeError("curl did not connect to /stream")
        time.sleep(0.05)
    curled, curled_s = replay(url)
    curl_hub = app.state.stream_hub
    curl.terminate()
    curl.wait()
    server.should_exit = True
    thread.join(timeout=10)

    app, server, thread, url = serve()
    sizes: list[tuple[str, int]] = []
    stop = threading.Event()
    reader = threading.Thread(target=read_stream, args=(f"{url}/stream", sizes, stop), daemon=True)
    reader.start()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(f"{url}/map")
        page.wait_for_function("window.fleetMap && fleetMap.messages() > 0", timeout=60000)
        result, replay_s = replay(url)
        last = int((end_s - start_s) // sc.params.batch_interval_s)
        page.wait_for_function(f"fleetMap.clock().batch_no === {last}", timeout=60000)
        page.wait_for_timeout(1000)
        live_frames = page.evaluate("fleetMap.frameTimes()")
        draws = page.evaluate(
            f"() => Array.from({{length: {args.draws}}}, () => fleetMap.drawOnce(false))"
        )
        flushed = page.evaluate(
            f"() => Array.from({{length: {args.draws}}}, () => fleetMap.drawOnce(true))"
        )
        frames = page.evaluate(f"fleetMap.measureFrames({args.draws})")
        counts = page.evaluate("fleetMap.counts()")
        page.screenshot(path="/tmp/bench_map.png")
        browser.close()
    hub = app.state.stream_hub
    builds = []
    for _ in range(20):
        t1 = time.perf_counter()
        hub.build("snapshot", None)
        builds.append(1000.0 * (time.perf_counter() - t1))
    stop.set()
    hub.end_streams()
    time.sleep(0.5)
    server.should_exit = True
    thread.join(timeout=10)

    batch = [n for kind, n in sizes if kind == "batch"]
    steps = result.kpis.get("assignment_step_s", {})
    print(
        json.dumps(
            {
                "fleet": args.fleet,
                "slice": [args.start, args.end],
                "vehicles_on_page": sum(counts.values()),
                "states_on_page": counts,
                "batch_messages": len(batch),
                "message_bytes_median": statistics.median(batch),
                "message_bytes_max": max(batch),
                "message_bytes_per_vehicle": round(statistics.median(batch) / args.fleet, 1),
                "message_build_ms_median": round(statistics.median(builds), 2),
                "draw_ms_median": round(statistics.median(draws), 3),
                "draw_ms_p95": round(pct(draws, 0.95), 3),
                "draw_ms_max": round(max(draws), 3),
                "draw_raster_ms_median": round(statistics.median(flushed), 3),
                "draw_raster_ms_p95": round(pct(flushed, 0.95), 3),
                "frame_draw_ms_median": round(statistics.median(frames["draws"]), 3),
                "frame_draw_ms_p95": round(pct(frames["draws"], 0.95), 3),
                "frame_interval_ms_median": round(statistics.median(frames["intervals"]), 2),
                "frame_interval_ms_p95": round(pct(frames["intervals"], 0.95), 2),
                "raf_draws_during_replay": len(live_frames),
                "raf_draw_ms_median": round(statistics.median(live_frames), 3),
                "raf_draw_ms_p95": round(pct(live_frames, 0.95), 3),
                "replay_s_watched": round(replay_s, 2),
                "replay_s_unwatched": round(alone_s, 2),
                "replay_s_one_curl_client": round(curled_s, 2),
                "curl_client_messages": curl_hub.stats.messages,
                "batch_assignment_s_median_watched": steps.get("median"),
                "batch_assignment_s_median_unwatched": alone.kpis["assignment_step_s"]["median"],
                "batch_assignment_s_median_one_curl_client": curled.kpis["assignment_step_s"][
                    "median"
                ],
                "same_kpis": alone.kpis["served"] == result.kpis["served"]
                and alone.kpis["mean_wait_s"] == result.kpis["mean_wait_s"],
                "stream_clients_dropped": hub.stats.clients_dropped,
                "stream_events_dropped": hub.stats.events_dropped,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
