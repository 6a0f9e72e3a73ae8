"""`hilbench bench ecu`: what the ECU boundary costs.

- builtin: the real-time factor of `hilbench run PROFILE --duration D` here and, with `--against DIR`, in
  another checkout beside it (its own .venv), alternated in rounds;
- process in lockstep over udp_multicast: its real-time factor here and, with `--against DIR`, there,
  alternated in rounds; where the time of a 10 ms task goes (the builtin task, the bench's unit-by-unit
  task on a python-can virtual bus, the wait for the FMR process's answer: the frames on the bus both ways
  and the FMR's hold, from its time frame's arrival to its status frame); and the floor under it, a bare
  python-can ping-pong between two processes with one frame each way and with the task's frames;
- real time with a free-running FMR process: the frame latency (both ways on the bus), the FMR's hold
  (its 10 ms task's phase and run time) and input to output (p50/p99), the FMR's status period, frames
  missing and bus errors.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import uuid
from pathlib import Path

from server.benchmarks.ecu_pingpong import round_trips
from server.sim.ecu.boundary import EcuSpec
from server.sim.ecu.j1939 import vehicle_network_load
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.scenarios import profiles
from server.sim.trucks.presets import load_truck

PROFILE = "cruise_control_gradient"
ROUNDS = 3


PING_PONG_ROUNDS = 2000


def _run_json(command: list[str], cwd: str | None = None) -> dict:
    """What a `hilbench run ... --json` prints, run in `cwd` (another checkout's children, such as its FMR
    process started with `python -m server`, must find that checkout's sources, not these)."""
    result = subprocess.run(command, capture_output=True, text=True, timeout=3600, cwd=cwd)
    if result.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(command)}: {result.stderr.strip()}")
    return json.loads(result.stdout)


def _run_factor(command: list[str], cwd: str | None = None) -> float:
    """The real-time factor a `hilbench run ... --json` reports."""
    return float(_run_json(command, cwd)["real_time_factor"])


def lockstep_side_by_side(duration_s: float, against: str | None) -> dict:
    """The lockstep process run's real-time factor and wait per task here and in `against`, alternated."""
    here = [sys.executable, "-m", "server", "run", PROFILE, "--duration", str(duration_s), "--ecu", "process",
            "--lockstep", "--json"]
    there = None if against is None else [str(Path(against) / ".venv" / "bin" / "hilbench"), *here[3:]]
    rounds: dict[str, list[dict]] = {"here": [], "against": []}
    for _ in range(ROUNDS):
        for side, command, cwd in (("here", here, None), ("against", there, against)):
            if command is None:
                continue
            summary = _run_json(command, cwd)
            link = summary["ecu"]["link"]
            rounds[side].append({"realtime_factor": summary["real_time_factor"],
                                 "wait_ms_per_task": link["wait_s"] / link["tasks"] * 1e3,
                                 "frames_per_task": (link["frames_sent"] + link["frames_received"])
                                 / link["tasks"]})
    best = {side: max((r["realtime_factor"] for r in runs), default=None) for side, runs in rounds.items()}
    ratio = best["here"] / best["against"] if best["against"] else None
    return {"simulated_s": duration_s, "rounds": rounds, "best_here": best["here"],
            "best_against": best["against"], "against": against, "here_over_against": ratio}


def builtin_side_by_side(duration_s: float, against: str | None) -> dict:
    """The builtin real-time factor here and in `against`, alternated over ROUNDS rounds."""
    here = [sys.executable, "-m", "server", "run", PROFILE, "--duration", str(duration_s), "--json"]
    there = None if against is None else [str(Path(against) / ".venv" / "bin" / "hilbench"), *here[3:]]
    factors: dict[str, list[float]] = {"here": [], "against": []}
    for _ in range(ROUNDS):
        factors["here"].append(_run_factor(here))
        if there is not None:
            factors["against"].append(_run_factor(there, against))
    best = {k: max(v) if v else None for k, v in factors.items()}
    ratio = best["here"] / best["against"] if best["against"] else None
    return {"profile": PROFILE, "simulated_s": duration_s, "rounds": factors, "best_here": best["here"],
            "best_against": best["against"], "against": against, "here_over_against": ratio}


def _loop_run(duration_s: float, **options) -> tuple[dict, float, int]:
    """(ecu summary, wall s, ECU tasks) of PROFILE run for `duration_s` with ClosedLoop options."""
    profile = profiles.load_drive_profile(PROFILE)
    loop = profiles.build_loop(profile, **options)
    try:
        result = loop.run(duration_s)
    finally:
        loop.close()
    return result.ecu, result.wall_time_s, result.data.shape[0] - 1


def lockstep_breakdown(duration_s: float) -> dict:
    """Real-time factor of a lockstep process run and where a task's time goes, against the builtin task
    and the bench's unit-by-unit task (a python-can virtual bus, no FMR elsewhere)."""
    _, builtin_s, tasks = _loop_run(duration_s)
    profile = profiles.load_drive_profile(PROFILE)
    unit_loop = ClosedLoop(load_truck(profile.truck), profile.cycle, driver_params=profile.driver,
                           bus=f"virtual:hilbench-bench-{uuid.uuid4().hex}", seed=profile.seed)
    try:
        unit_loop.reset(**profile.initial)
        unit_s = unit_loop.run(duration_s).wall_time_s
    finally:
        unit_loop.bus.close()
    ecu, process_s, _ = _loop_run(duration_s, ecu=EcuSpec("process", lockstep=True))
    link = ecu["link"]
    per_task = {
        "builtin_ms": builtin_s / tasks * 1e3,
        "unit_by_unit_ms": unit_s / tasks * 1e3,
        "process_lockstep_ms": process_s / tasks * 1e3,
        "waiting_for_the_fmr_ms": link["wait_s"] / tasks * 1e3,
        "of_it_frames_on_the_bus_p50_ms": link["frame_latency_ms"]["p50"],
        "of_it_fmr_hold_p50_ms": link["fmr_hold_ms"]["p50"],
        "bench_side_rest_ms": (process_s - link["wait_s"]) / tasks * 1e3,
    }
    frames_out = round(link["frames_sent"] / tasks)
    frames_back = max(1, round(link["frames_received"] / tasks))
    floor = [round_trips(1, 1, PING_PONG_ROUNDS), round_trips(frames_out, frames_back, PING_PONG_ROUNDS)]
    return {"simulated_s": duration_s, "tasks": tasks, "realtime_factor": duration_s / process_s,
            "target_realtime_factor": 20.0, "per_task": per_task, "link": link,
            "python_can_ping_pong": floor}


def free_running(duration_s: float) -> dict:
    """A real-time run with a free-running FMR process: the link's timing, frames missing, bus errors."""
    start = time.perf_counter()
    ecu, wall_s, tasks = _loop_run(duration_s, ecu=EcuSpec("process", lockstep=False))
    setup_s = time.perf_counter() - start - wall_s
    return {"simulated_s": duration_s, "wall_s": wall_s, "tasks": tasks, "setup_s": setup_s,
            "link": ecu["link"], "target_frame_latency_p99_ms": 2.0, "target_missing": 0}


def run_ecu_bench(duration_s: float, realtime_s: float, against: str | None) -> dict:
    """The three parts, and the J1939 vehicle network's bus load at its standard rates, as JSON."""
    return {
        "builtin": builtin_side_by_side(duration_s, against),
        "process_lockstep": lockstep_breakdown(duration_s),
        "process_lockstep_side_by_side": lockstep_side_by_side(duration_s, against),
        "process_free_running": free_running(realtime_s),
        "j1939_bus_load": vehicle_network_load(),
    }
