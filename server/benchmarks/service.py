"""`hilbench bench service`: the live service measured as its users load it.

Each figure comes from a `hilbench serve` (or `hilbench run`) process of its own, started here, loaded
from this process over loopback with real WebSocket and REST clients:
- real time: a hand-driven run at rate 1 for `realtime_s` with 20 WebSocket clients at 50 Hz, 100 REST
  requests a second and an XCP DAQ client on the 10 ms task (`serve --xcp`): overruns, lateness
  percentiles, each client's frame rate, the achieved real-time factor, the DAQ samples and tasks missed;
  with and without the DAQ client side by side, alternated;
- fast mode with one client streaming against `hilbench run` of the same profile, pairs alternated;
- memory of the server over `soak_s` of real time with clients connecting and leaving;
- peak memory of `hilbench run` of VECTO's Long Haul mission (5650 s simulated) against a 100 s run;
- from `hilbench serve` to the first simulated second, with a warm kernel cache (and cold, with `cold`).

The service is measured on its own, `hilbench serve --rerun off --no-viser`: what the viewers beside it
cost (the Rerun stream, the live reference, the viser scene) is `hilbench bench viz`'s to measure.
"""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import httpx

from server.benchmarks.xcp_daq import DaqClient
from server.client import issued_headers
from server.paths import vecto_dir
from server.processes import memory_mb

CLIENTS = 20
CLIENT_RATE_HZ = 50.0
REST_PER_S = 100.0
FAST_PROFILE = "full_power_acceleration_40t"
FAST_PAIRS = 3
LONG_HAUL = ("truck_40t_declaration/40t_Long_Haul_Truck.vecto", "cycles_mission/LongHaul.vdri")
SOAK_SAMPLE_S = 10.0
VIEWERS_OFF = ("--rerun", "off", "--no-viser")


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def rss_mb(pid: int) -> float:
    """Resident memory of a process now, MB."""
    return memory_mb("VmRSS", pid)


@contextmanager
def served(data_dir: Path, env: dict | None = None, args: tuple[str, ...] = VIEWERS_OFF):
    """A `hilbench serve [args]` process on a free loopback port; yields (url, process, spawned_at)."""
    port = _free_port()
    spawned = time.monotonic()
    process = subprocess.Popen([sys.executable, "-m", "server", "serve", "--port", str(port), *args],
                               env={**os.environ, "HILBENCH_DATA_DIR": str(data_dir), **(env or {})},
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        while True:
            try:
                httpx.get(url + "/api/health", timeout=1.0)
                break
            except httpx.TransportError:
                if process.poll() is not None:
                    raise RuntimeError("hilbench serve exited before it answered") from None
                time.sleep(0.05)
        yield url, process, spawned
    finally:
        process.terminate()
        process.wait(60)


def _wait_state(client: httpx.Client, condition, timeout_s: float, poll_s: float = 0.02) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        state = client.get("/api/state").json()
        if condition(state):
            return state
        if time.monotonic() > deadline:
            raise TimeoutError(f"service state {state['status']} at {state['time_s']} s after {timeout_s} s")
        time.sleep(poll_s)


# --- load ---------------------------------------------------------------------------------------------


async def _ws_client(url: str, seconds: float, rate_hz: float, counts: list, index: int) -> None:
    from websockets.asyncio.client import connect

    async with connect(url.replace("http", "ws", 1) + "/ws") as ws:
        await ws.send(json.dumps({"rate_hz": rate_hz}))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            message = json.loads(await ws.recv())
            if message.get("type") == "frame":
                counts[index] += 1


async def _rest_load(url: str, seconds: float, per_s: float, latencies: list) -> None:
    async with httpx.AsyncClient(base_url=url) as client:
        end = time.monotonic() + seconds
        due = time.monotonic()
        while time.monotonic() < end:
            due += 1.0 / per_s
            start = time.monotonic()
            await client.get("/api/state")
            latencies.append(time.monotonic() - start)
            await asyncio.sleep(max(due - time.monotonic(), 0.0))


async def _load(url: str, seconds: float, clients: int, rate_hz: float, rest_per_s: float):
    counts = [0] * clients
    latencies: list[float] = []
    tasks = [_ws_client(url, seconds, rate_hz, counts, i) for i in range(clients)]
    tasks.append(_rest_load(url, seconds, rest_per_s, latencies))
    await asyncio.gather(*tasks)
    return counts, latencies


def measure_realtime(realtime_s: float, xcp_daq: bool = True) -> dict:
    """A hand-driven run at rate 1 under the full client load, with an XCP DAQ client on the 10 ms task
    among it unless `xcp_daq` is False."""
    xcp_port = _free_port()
    serve_args = (*VIEWERS_OFF, "--xcp", str(xcp_port)) if xcp_daq else VIEWERS_OFF
    with tempfile.TemporaryDirectory() as tmp, served(Path(tmp), args=serve_args) as (url, _, _), \
            httpx.Client(base_url=url, headers=issued_headers(url, "bench"), timeout=600) as client:
        _wait_state(client, lambda s: s["status"] != "compiling", 600, 0.2)
        client.post("/api/sim/start", json={"mode": "realtime", "rate": 1.0})
        client.put("/api/controls", json={"pedal": 0.3, "gear": "D"})
        first = client.get("/api/state").json()
        wall0 = time.monotonic()
        daq = DaqClient(xcp_port, realtime_s) if xcp_daq else None
        if daq is not None:
            daq.start()
        counts, latencies = asyncio.run(_load(url, realtime_s, CLIENTS, CLIENT_RATE_HZ, REST_PER_S))
        if daq is not None:
            daq.join(30)
        last = client.get("/api/state").json()
        wall = time.monotonic() - wall0
        client.post("/api/sim/stop")
    rates = [c / realtime_s for c in counts]
    timing = last["timing"]
    return {
        "seconds": realtime_s, "clients": CLIENTS, "client_rate_hz_asked": CLIENT_RATE_HZ,
        "client_rate_hz": {"min": min(rates), "median": statistics.median(rates), "max": max(rates)},
        "rest_requests": len(latencies), "rest_per_s": len(latencies) / realtime_s,
        "rest_latency_ms": {"median": 1e3 * statistics.median(latencies),
                            "p99": 1e3 * sorted(latencies)[int(0.99 * (len(latencies) - 1))]},
        "overruns": timing["overruns"], "stalls": timing["stalls"], "lateness_ms": timing["lateness_ms"],
        "real_time_factor": (last["time_s"] - first["time_s"]) / wall, "xcp_daq": daq.result if daq else None,
        "targets": {"overruns": 0, "lateness_p99_ms_below": 5.0, "client_rate_within_pct": 5.0,
                    "real_time_factor_within_pct": 0.5},
    }


def _service_fast_run(url: str, client: httpx.Client) -> float:
    """The real-time factor of the profile's run in fast mode, as one client streaming at 200 Hz sees it:
    simulated over wall time between its first and its last frame of the run."""
    from websockets.sync.client import connect

    with connect(url.replace("http", "ws", 1) + "/ws") as ws:
        ws.send(json.dumps({"rate_hz": 200}))
        started = client.post("/api/sim/start", json={"profile": FAST_PROFILE, "mode": "fast"})
        run_id = started.json()["run_id"]
        first = last = None
        while True:
            message = json.loads(ws.recv())
            if message.get("type") != "frame":
                continue
            if message["run_id"] == run_id:
                last = (time.monotonic(), message["t"])
                first = first or last
            elif first is not None:
                return (last[1] - first[1]) / (last[0] - first[0])


def _cli_fast_run() -> tuple[float, float]:
    """(wall seconds of `hilbench run PROFILE` inside the run, simulated seconds)."""
    out = subprocess.run([sys.executable, "-m", "server", "run", FAST_PROFILE, "--json"], capture_output=True,
                         text=True, check=False).stdout
    summary = json.loads(out)
    return summary["wall_time_s"], summary["simulated_time_s"]


def measure_fast() -> dict:
    """Fast mode through the service (one client streaming) against `hilbench run`, alternated pairs."""
    ratios, service_rtf, cli_rtf = [], [], []
    with tempfile.TemporaryDirectory() as tmp, served(Path(tmp)) as (url, _, _), \
            httpx.Client(base_url=url, headers=issued_headers(url, "bench"), timeout=600) as client:
        _wait_state(client, lambda s: s["status"] != "compiling", 600, 0.2)
        _service_fast_run(url, client)  # a first run loads what the session had not loaded yet
        for _ in range(FAST_PAIRS):
            service_rtf.append(_service_fast_run(url, client))
            cli_wall, simulated = _cli_fast_run()
            cli_rtf.append(simulated / cli_wall)
            ratios.append(service_rtf[-1] / cli_rtf[-1])
    ratio = {"min": min(ratios), "median": statistics.median(ratios), "max": max(ratios)}
    return {"profile": FAST_PROFILE, "pairs": FAST_PAIRS, "service_real_time_factor": service_rtf,
            "run_real_time_factor": cli_rtf, "ratio": ratio,
            "note": "service: between the first and the last frame of the run a client streaming at 200 Hz "
                    "gets; hilbench run: its own wall_time_s (kernels loaded before the timed run)",
            "target_ratio_at_least": 0.8}


def measure_soak(soak_s: float) -> dict:
    """Server memory over soak_s of real time while clients connect, stream and leave."""
    samples = []
    with tempfile.TemporaryDirectory() as tmp, served(Path(tmp)) as (url, process, _), \
            httpx.Client(base_url=url, headers=issued_headers(url, "bench"), timeout=600) as client:
        _wait_state(client, lambda s: s["status"] != "compiling", 600, 0.2)
        client.post("/api/sim/start", json={"mode": "realtime"})
        client.put("/api/controls", json={"pedal": 0.3, "gear": "D"})
        end = time.monotonic() + soak_s
        while time.monotonic() < end:
            asyncio.run(_load(url, min(SOAK_SAMPLE_S, end - time.monotonic()), 5, CLIENT_RATE_HZ, 20.0))
            samples.append((soak_s - (end - time.monotonic()), rss_mb(process.pid)))
        client.post("/api/sim/stop")
    settled = [mb for t, mb in samples if t >= 60.0] or [mb for _, mb in samples]
    return {"seconds": soak_s, "rss_mb": [round(mb, 1) for _, mb in samples],
            "growth_after_first_minute_mb": max(settled) - min(settled), "target_growth_mb": 10.0}


def _peak_rss_mb(command: list[str]) -> tuple[float, float]:
    """(peak RSS of a child process in MB, its wall seconds): its VmHWM read every 20 ms until it exits."""
    start = time.monotonic()
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    peak_mb = 0.0
    while process.poll() is None:
        try:
            peak_mb = max(peak_mb, memory_mb("VmHWM", process.pid))  # NaN (a zombie) leaves it as it was
        except OSError:  # it exited between poll and read
            break
        time.sleep(0.02)
    return peak_mb, time.monotonic() - start


def measure_long_run_memory() -> dict | None:
    """Peak memory of `hilbench run` on the Long Haul mission against a 100 s run of the same truck, with
    a CSV recording (the target); and to MDF4 (asammdf and what it imports, pandas among them, add some
    80 MB of their own, the same for a run of any length)."""
    base = vecto_dir()
    truck, cycle = (base / p for p in LONG_HAUL)
    if not truck.is_file():
        return None
    with tempfile.TemporaryDirectory() as tmp:
        run = [sys.executable, "-m", "server", "run", "--truck", str(truck), "--cycle", str(cycle)]
        long_mb, long_s = _peak_rss_mb([*run, "--out", f"{tmp}/long.csv"])
        short_mb, _ = _peak_rss_mb([*run, "--duration", "100", "--out", f"{tmp}/short.csv"])
        long_mf4_mb, _ = _peak_rss_mb([*run, "--out", f"{tmp}/long.mf4"])
    return {"long_haul_peak_mb": long_mb, "long_haul_wall_s": long_s, "run_100_s_peak_mb": short_mb,
            "ratio": long_mb / short_mb, "long_haul_to_mf4_peak_mb": long_mf4_mb,
            "targets": {"long_haul_peak_mb_below": 250.0, "ratio_within": 1.2}}


def measure_first_second(cold: bool) -> dict:
    """From spawning `hilbench serve` to a run's first simulated second (warm cache; cold if asked)."""
    out = {}
    for label in ("warm", "cold") if cold else ("warm",):
        with tempfile.TemporaryDirectory() as tmp:
            env = {"NUMBA_CACHE_DIR": f"{tmp}/numba"} if label == "cold" else {}
            with served(Path(tmp) / "data", env) as (url, _, spawned), \
                    httpx.Client(base_url=url, headers=issued_headers(url, "bench"), timeout=1800) as client:
                client.post("/api/sim/start", json={"mode": "realtime"})
                _wait_state(client, lambda s: s["time_s"] >= 1.0, 1800)
                out[f"{label}_s"] = time.monotonic() - spawned
    out["target_warm_s_below"] = 5.0
    return out


def measure_realtime_side_by_side(realtime_s: float, xcp_daq: str = "both") -> dict:
    """Real time under the full client load with the XCP DAQ client (`with`), without it (`without`), or
    both (`both`: without, then with, then each again, so that a drift of the machine's load falls on both
    alike) with the overruns, real-time factors and lateness side by side."""
    if xcp_daq != "both":
        return measure_realtime(realtime_s, xcp_daq=xcp_daq == "with")
    runs: dict[str, list[dict]] = {"without": [], "with": []}
    for daq in (False, True, False, True):
        runs["with" if daq else "without"].append(measure_realtime(realtime_s, xcp_daq=daq))

    def column(key, pick=lambda v: v):
        return {side: [pick(r[key]) for r in rs] for side, rs in runs.items()}

    factors = column("real_time_factor")
    return {
        "runs": runs,
        "overruns": column("overruns"), "stalls": column("stalls"),
        "lateness_p99_ms": column("lateness_ms", lambda v: v["p99"]),
        "real_time_factor": factors,
        "real_time_factor_ratio_with_to_without": statistics.median(factors["with"])
        / statistics.median(factors["without"]),
        "load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count(),
    }


def run_service_bench(realtime_s: float = 60.0, soak_s: float = 600.0, cold: bool = False,
                      xcp_daq: str = "both", only: str | None = None) -> dict:
    """Every figure of the issue's targets (or the part `only`), each from processes of its own."""
    parts = {
        "first_second": lambda: measure_first_second(cold),
        "realtime": lambda: measure_realtime_side_by_side(realtime_s, xcp_daq),
        "fast": measure_fast,
        "long_run_memory": measure_long_run_memory,
        "soak": lambda: measure_soak(soak_s),
    }
    return {name: part() for name, part in parts.items() if only in (None, name)}
