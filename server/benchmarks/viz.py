"""`hilbench bench viz`: what the viewers beside the service cost it and how fast they follow it.

- stream cost: the fast-mode real-time factor of `hilbench serve` with `--rerun off`, with the Rerun
  stream at full rate (every 10 ms row) and with the stream and the live reference, over 1500 s of VECTO's
  Urban Delivery mission (long enough that a run's start, its recording's connection and its reference
  process's start weigh little), one `serve` process per run, the three alternated in rounds (the factor
  from /api/state polled at 50 Hz), and the CPU seconds per simulated second of the serve process and its
  rerun program, which a shared machine's load moves much less;
- real time with the stream, the live reference and the scene: overruns and lateness of a profile run at
  rate 1, and the viewer latency: from the first WebSocket frame that shows a row's instant (the session
  publishes it right after the stream's sink got the row) to that row's arrival from Rerun's gRPC server,
  read the way the web viewer reads it (`grpc_probe`), with the default batching (also from the run's
  first second on: a run's recording connects to the server when it starts, and its first rows wait);
- what the stream sends a viewer per run (chunks and bytes per second), and the latency of Rerun's web
  viewer in a real browser (chromium) from its own state, with the frames its page draws;
- the viser scene's update rate while a run goes at rate 1 (a session and the scene in this process, a
  WebSocket client of viser connected);
- the Rerun server's resident memory while runs far beyond its memory limit stream into it.
"""

from __future__ import annotations

import contextlib
import json
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from server.benchmarks.service import FAST_PROFILE, _wait_state, rss_mb, served
from server.client import issued_headers
from server.paths import vecto_dir
from server.viz.grpc_probe import ProxyReader

COST_ROUNDS = 5
COST_RUN = {"cycle": "cycles_mission/UrbanDelivery.vdri"}  # the default truck along VECTO's urban mission
COST_SPAN_S = 1500.0
POLL_S = 0.02
REALTIME_ROUNDS = 2
CONFIGS = {
    "off": ("--rerun", "off", "--no-viser"),
    "stream": ("--rerun", "serve", "--no-viser", "--no-live-reference"),
    "stream_and_reference": ("--rerun", "serve", "--no-viser"),
}
MEMORY_LIMIT = "64MiB"
MEMORY_RUNS = 12  # 100 s each at 100 rows a second: some five times the limit in log data


def children(pid: int) -> list[int]:
    """The processes a process started (from /proc)."""
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        found += [int(child) for child in text]
    return found


def rerun_pid(serve_pid: int) -> int:
    for child in children(serve_pid):
        if Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")[0].endswith(b"/rerun"):
            return child
    raise RuntimeError("hilbench serve has no rerun program beside it")


def cpu_s(pids: list[int]) -> float:
    """User and system CPU seconds the processes have used so far (from /proc)."""
    total = 0.0
    for pid in pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def _fast_factor(client: httpx.Client, start: dict, until_s: float, pids: list[int]) -> tuple[float, float]:
    """A fast-mode run over its first until_s of simulated time: its real-time factor (simulated over wall
    time between the first state that shows the run going and the first at until_s or later, polled at
    POLL_S) and the CPU seconds per simulated second the processes `pids` used meanwhile (the serve process
    and its rerun program; a reference process in the idle class uses idle cores only and is not counted).
    The run is stopped there. (A WebSocket client at 200 Hz would read frames queued in its socket while
    a run goes this fast, and see the run late.)"""
    run_id = client.post("/api/sim/start", json={**start, "mode": "fast"}).json()["run_id"]
    first = None
    while True:
        state = client.get("/api/state").json()
        now = (time.monotonic(), state["time_s"], cpu_s(pids))
        going = state["run_id"] == run_id and state["time_s"] > 0.0
        if going and first is None:
            first = now
        if first is not None and (not going or state["time_s"] >= until_s):
            client.post("/api/sim/stop")
            simulated = now[1] - first[1]
            return simulated / (now[0] - first[0]), (now[2] - first[2]) / simulated
        time.sleep(POLL_S)


def measure_stream_cost() -> dict:
    """Fast mode with and without the stream over COST_SPAN_S of VECTO's Urban Delivery cycle (see the
    module docstring)."""
    run, span_s = COST_RUN, COST_SPAN_S
    if not (vecto_dir() / COST_RUN["cycle"]).is_file():
        run, span_s = {"profile": FAST_PROFILE}, 100.0  # no VECTO data here: the full-power run, 100 s
    factors: dict[str, list[float]] = {name: [] for name in CONFIGS}
    cpu: dict[str, list[float]] = {name: [] for name in CONFIGS}
    loads = []
    for _ in range(COST_ROUNDS):
        for name, args in CONFIGS.items():
            with tempfile.TemporaryDirectory() as tmp, served(Path(tmp), args=args) as (url, process, _), \
                    httpx.Client(base_url=url, headers=issued_headers(url, "bench"), timeout=600) as client:
                _wait_state(client, lambda s: s["status"] != "compiling", 600, 0.2)
                pids = [process.pid] + ([rerun_pid(process.pid)] if "serve" in args else [])
                _fast_factor(client, run, 20.0, pids)  # loads what the first run loads
                factor, cpu_per_s = _fast_factor(client, run, span_s, pids)
                factors[name].append(factor)
                cpu[name].append(cpu_per_s)
                loads.append(os.getloadavg()[0])
    median = {name: statistics.median(values) for name, values in factors.items()}
    cpu_median = {name: statistics.median(values) for name, values in cpu.items()}
    return {"run": run, "simulated_s": span_s, "rounds": COST_ROUNDS, "real_time_factor": factors,
            "median": median, "stream_over_off": median["stream"] / median["off"],
            "stream_and_reference_over_off": median["stream_and_reference"] / median["off"],
            "cpu_s_per_simulated_s": cpu, "cpu_median": cpu_median,
            "stream_cpu_over_off": cpu_median["stream"] / cpu_median["off"],
            "machine_load_average": loads, "target_stream_over_off_at_least": 0.9}


def _frames(url: str, seconds: float, out: list, started: threading.Event) -> None:
    """(wall time, simulated time, run id) of every frame a 200 Hz WebSocket client gets."""
    from websockets.sync.client import connect

    with connect(url.replace("http", "ws", 1) + "/ws") as ws:
        ws.send(json.dumps({"rate_hz": 200}))
        started.set()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            message = json.loads(ws.recv())
            if message.get("type") == "frame":
                out.append((time.monotonic(), message["t"], message["run_id"]))


def latency_ms(frames: list, chunks: list, run_id: str, entity: str = "/sim/engine_speed",
               from_s: float = 0.0) -> np.ndarray:
    """Per row of `entity` from simulated time from_s on: its chunk's arrival from the gRPC server minus
    the first frame at or after the row's instant."""
    shown = [(wall, t) for wall, t, rid in frames if rid == run_id]
    walls = np.array([w for w, _ in shown])
    times_ns = np.rint(np.array([t for _, t in shown]) * 1e9)
    out = []
    for chunk in chunks:
        if chunk.entity_path != entity or chunk.recording_id != run_id:
            continue
        for t in chunk.times_ns():
            k = np.searchsorted(times_ns, t)
            if t < from_s * 1e9:
                continue
            if 0 < k < times_ns.size:  # rows before the client's first frame or after its last say nothing
                out.append(1e3 * (chunk.received_s - walls[k]))
    return np.array(out)


def stream_rates(chunks: list, run_id: str, from_wall_s: float, to_wall_s: float) -> dict:
    """Chunks and bytes a Rerun viewer takes per second of a run's recording, over the wall-time span
    [from_wall_s, to_wall_s) of their arrival from the gRPC server (monotonic clock), and per entity."""
    span = [c for c in chunks if c.recording_id == run_id and from_wall_s <= c.received_s < to_wall_s]
    seconds = to_wall_s - from_wall_s
    per_entity: dict[str, int] = {}
    for chunk in span:
        per_entity[chunk.entity_path] = per_entity.get(chunk.entity_path, 0) + 1
    return {"seconds": seconds, "chunks": len(span), "chunks_per_s": len(span) / seconds,
            "bytes_per_s": sum(c.size_bytes for c in span) / seconds,
            "rows_per_chunk": (sum(c.table.num_rows for c in span) / len(span)) if span else 0.0,
            "entities": len(per_entity)}


def measure_stream_rates(seconds: float) -> dict:
    """What the live stream sends a viewer per run: a profile run at rate 1 for `seconds` with the live
    reference (the default `serve`, no scene), every chunk of its recording read from Rerun's gRPC server;
    the rates over the whole run and after its first 5 s (the reference process's start)."""
    with tempfile.TemporaryDirectory() as tmp, served(Path(tmp), args=("--no-viser",)) as (url, _, _), \
            httpx.Client(base_url=url, headers=issued_headers(url, "bench"), timeout=600) as client:
        _wait_state(client, lambda s: s["status"] != "compiling", 600, 0.2)
        reader = ProxyReader(client.get("/api/state").json()["viewers"]["rerun_grpc"])
        started = time.monotonic()
        start = {"profile": FAST_PROFILE, "mode": "realtime"}
        run_id = client.post("/api/sim/start", json=start).json()["run_id"]
        time.sleep(seconds)
        ended = time.monotonic()
        client.post("/api/sim/stop")
        time.sleep(1.0)
        reader.stop()
    return {"profile": FAST_PROFILE, "live_reference": True, "whole_run": stream_rates(reader.chunks, run_id,
                                                                                       started, ended),
            "after_5_s": stream_rates(reader.chunks, run_id, started + 5.0, ended),
            "target_chunks_per_s_at_most": 50.0}


FRAMES_IN_1_S = """new Promise((done) => { let frames = 0; const count = () => { frames += 1;
    requestAnimationFrame(count); }; requestAnimationFrame(count); setTimeout(() => done(frames), 1000); })"""


def measure_browser_latency(seconds: float) -> dict:
    """The viewer latency as a person sees it: Rerun's web viewer (the address the cockpit embeds) in
    Debian's chromium, headless, at 1280x800, while a profile run goes at rate 1 with the live reference;
    once a second the session's time against the newest instant the viewer has taken in (its own state,
    `viewer_state`), and the frames its page drew in that second. Skipped where chromium is missing."""
    from playwright.sync_api import sync_playwright

    from server.viz.viewer_state import READ_IN_PAGE, decode_viewer_state

    if not Path("/usr/bin/chromium").exists():
        return {"skipped": "Debian's chromium is not installed (apt-get install -y chromium)"}
    lags, frames = [], []
    with tempfile.TemporaryDirectory() as tmp, served(Path(tmp), args=("--no-viser",)) as (url, _, _), \
            httpx.Client(base_url=url, headers=issued_headers(url, "bench"), timeout=600) as client, \
            sync_playwright() as playwright:
        state = _wait_state(client, lambda s: s["status"] != "compiling", 600, 0.2)
        browser = playwright.chromium.launch(executable_path="/usr/bin/chromium", headless=True,
                                             args=["--no-sandbox", "--disable-gpu"])
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(state["viewers"]["rerun"])
        page.wait_for_function("window._handle !== undefined", timeout=180_000)
        start = {"profile": "cruise_control_gradient", "mode": "realtime"}  # 180 s long
        run_id = client.post("/api/sim/start", json=start).json()["run_id"]
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            frames.append(page.evaluate(FRAMES_IN_1_S))
            session_s = client.get("/api/state").json()["time_s"]
            shown = decode_viewer_state(page.evaluate(READ_IN_PAGE)).recordings.get(run_id)
            newest_s = shown.time_ranges["time"][1] / 1e9 if shown and "time" in shown.time_ranges else 0.0
            lags.append(1e3 * (session_s - newest_s))
        client.post("/api/sim/stop")
        browser.close()
    steady = lags[len(lags) // 3:] or lags
    return {"seconds": seconds, "viewport": "1280x800", "samples": len(lags),
            "lag_ms_after_the_first_third": {"p50": float(np.percentile(steady, 50)),
                                             "p95": float(np.percentile(steady, 95)), "max": max(steady)},
            "frames_per_s": {"min": min(frames), "median": statistics.median(frames), "max": max(frames)},
            "machine_load_average": os.getloadavg()[0], "target_lag_ms_below": 3000.0}


def _realtime_run(seconds: float, args: tuple[str, ...], watch: bool) -> dict:
    """One `hilbench serve [args]` with a profile run at rate 1 for `seconds`: its timing and, when
    `watch`, the viewer latency and the rerun program's memory."""
    with tempfile.TemporaryDirectory() as tmp, served(Path(tmp), args=args) as (url, process, _), \
            httpx.Client(base_url=url, headers=issued_headers(url, "bench"), timeout=600) as client:
        _wait_state(client, lambda s: s["status"] != "compiling", 600, 0.2)
        reader = ProxyReader(client.get("/api/state").json()["viewers"]["rerun_grpc"]) if watch else None
        frames: list = []
        started = threading.Event()
        watcher = threading.Thread(target=_frames, args=(url, seconds + 1.0, frames, started), daemon=True)
        watcher.start()
        started.wait(30)
        run = client.post("/api/sim/start", json={"profile": FAST_PROFILE, "mode": "realtime"}).json()
        time.sleep(seconds)
        timing = client.get("/api/state").json()["timing"]
        out = {key: timing[key] for key in ("overruns", "stalls", "lateness_ms", "real_time_factor")}
        if watch:
            out["rerun_server_rss_mb"] = rss_mb(rerun_pid(process.pid))
        watcher.join(30)
        client.post("/api/sim/stop")
    if watch:
        reader.stop()
        for key, from_s in (("viewer_latency_ms", 0.0), ("viewer_latency_ms_after_first_second", 1.0)):
            latencies = latency_ms(frames, reader.chunks, run["run_id"], from_s=from_s)
            out[key] = {"rows": int(latencies.size), "p50": float(np.percentile(latencies, 50)),
                        "p95": float(np.percentile(latencies, 95)), "max": float(latencies.max())}
    return out


def measure_realtime(seconds: float) -> dict:
    """A profile run at rate 1 without the viewers and with all of them (the stream, the live reference,
    the scene), the two alternated in rounds."""
    rounds = {"off": [], "viewers": []}
    for _ in range(REALTIME_ROUNDS):
        rounds["off"].append(_realtime_run(seconds, CONFIGS["off"], watch=False))
        rounds["viewers"].append(_realtime_run(seconds, (), watch=True))
    return {"seconds": seconds, "profile": FAST_PROFILE, "rounds": rounds,
            "targets": {"overruns_added": 0, "viewer_latency_ms_below": 200.0}}


def _viser_client(port: int, stop: threading.Event) -> None:
    """A viser viewer's WebSocket, receiving (and dropping) what the scene sends."""
    import viser
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"]) as viewer:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                viewer.recv(timeout=0.1)


def measure_scene_rate(seconds: float) -> dict:
    """The viser scene's draws per second while a hand-driven run goes at rate 1, a viser client connected."""
    from server.service.session import Session
    from server.viz.scene import SCENE_HZ, SceneServer
    from server.viz.viewers import session_injectors_off, session_scenery

    with tempfile.TemporaryDirectory() as tmp:
        session = Session(Path(tmp))
        session.start()
        scene = SceneServer(session.hub, session_scenery(session), session_injectors_off(session))
        stop = threading.Event()
        viewer = threading.Thread(target=_viser_client, args=(scene.port, stop), daemon=True)
        try:
            while session.status == "compiling":
                time.sleep(0.2)
            viewer.start()
            session.call("start", {"mode": "realtime"})
            session.call("controls", {"pedal": 0.4, "gear": "D"})
            rates = []
            for _ in range(int(seconds)):
                time.sleep(1.0)
                rates.append(scene.rate_hz(1.0))
            overruns = session.pacer.overruns
        finally:
            stop.set()
            viewer.join(5)
            scene.stop()
            session.shutdown()
    return {"seconds": seconds, "rate_hz": {"min": min(rates), "median": statistics.median(rates),
                                            "max": max(rates)},
            "asked_hz": SCENE_HZ, "session_overruns": overruns, "target_rate_hz_at_least": 25.0}


def measure_rerun_memory() -> dict:
    """The rerun program's memory while MEMORY_RUNS runs stream into it, its limit MEMORY_LIMIT."""
    args = ("--rerun", "serve", "--no-viser", "--no-live-reference", "--rerun-memory-limit", MEMORY_LIMIT)
    samples = []
    with tempfile.TemporaryDirectory() as tmp, served(Path(tmp), args=args) as (url, process, _), \
            httpx.Client(base_url=url, headers=issued_headers(url, "bench"), timeout=600) as client:
        _wait_state(client, lambda s: s["status"] != "compiling", 600, 0.2)
        rerun = rerun_pid(process.pid)
        samples.append(rss_mb(rerun))
        for _ in range(MEMORY_RUNS):
            client.post("/api/sim/start", json={"profile": FAST_PROFILE, "mode": "fast"})
            _wait_state(client, lambda s: s["status"] == "idle", 600, 0.2)
            time.sleep(1.0)  # the stream's last batch
            samples.append(rss_mb(rerun))
    late = samples[len(samples) // 2:]
    return {"memory_limit": MEMORY_LIMIT, "runs": MEMORY_RUNS, "simulated_s": 100.0 * MEMORY_RUNS,
            "rerun_rss_mb": [round(mb, 1) for mb in samples], "max_mb": max(samples),
            "growth_over_the_last_half_mb": max(late) - min(late)}


def run_viz_bench(realtime_s: float = 60.0, scene_s: float = 10.0) -> dict:
    """Every figure of the viewers' targets (the machine's load average beside: on a shared machine the
    real-time factors move with it; the CPU seconds per simulated second much less)."""
    return {
        "cores": os.cpu_count(),
        "stream_rates": measure_stream_rates(realtime_s),
        "browser_latency": measure_browser_latency(realtime_s),
        "stream_cost": measure_stream_cost(),
        "realtime": measure_realtime(realtime_s),
        "scene": measure_scene_rate(scene_s),
        "rerun_memory": measure_rerun_memory(),
    }
