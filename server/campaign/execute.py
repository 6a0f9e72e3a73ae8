"""One campaign run, as a Dask task runs it on a worker: the driver profile in closed loop exactly as
`hilbench run` makes it (`run_drive_profile`, rows streamed), judged by its expectations and the campaign's
DTC expectation, with its trip figures, the signals the report plots and, if asked, its recording."""

from __future__ import annotations

import math
import os
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

from server.errors import UserInputError
from server.sim.ecu.faults import DtcRecord
from server.sim.scenarios.profiles import parse_drive_profile, run_drive_profile

OBSERVED_SIGNALS = ("engine_speed_rpm", "limp_home")
PLOT_POINTS_MAX = 2000  # the report's plots need no more samples per run
RECORDING_SUFFIX = ".mf4"
EPSILON_S = 1e-9


class RowColumns:
    """Chosen columns of a run's rows, kept as the rows stream by."""

    def __init__(self, wanted: tuple[str, ...]) -> None:
        self.wanted = tuple(dict.fromkeys(wanted))
        self._parts: list[np.ndarray] = []
        self._index: list[int] | None = None

    def update(self, names: tuple[str, ...], rows: np.ndarray) -> None:
        if self._index is None:
            self._index = [names.index(name) for name in self.wanted]
        self._parts.append(rows[:, self._index].copy())

    def columns(self) -> dict[str, np.ndarray]:
        data = np.concatenate(self._parts) if self._parts else np.zeros((0, len(self.wanted)))
        return {name: data[:, i] for i, name in enumerate(self.wanted)}


def execute_run(spec: dict, run_hash: str, plot: tuple[str, ...], record: bool) -> dict:
    """Make one run (`RunSpec.spec()`); returns its outcome (passed, failed or error with a message), each
    expectation's result, DTCs, trip figures, what the ECU did (limp-home, the lowest engine speed), final
    values, timings, the plotted signals (at most PLOT_POINTS_MAX samples) and the recording's bytes (with
    `record`)."""
    start = time.perf_counter()
    base = {"hash": run_hash, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        profile = parse_drive_profile(spec["profile"], Path(f"run {run_hash}"))
        columns = RowColumns(tuple(dict.fromkeys(("time_s", "gear", *OBSERVED_SIGNALS, *plot))))
        with tempfile.TemporaryDirectory(prefix="hilbench-run-") as folder:
            out = str(Path(folder) / f"recording{RECORDING_SUFFIX}") if record else None
            run = run_drive_profile(profile, step_s=spec["step_s"], compensate=spec["compensation"],
                                    keep_rows=False, out=out, on_rows=columns.update)
            recording = Path(out).read_bytes() if out is not None else None
    except UserInputError as exc:
        return {**base, "outcome": "error", "message": str(exc), "wall_time_s": time.perf_counter() - start}
    except Exception as exc:  # a run that breaks is this run's result, not the campaign's end
        return {**base, "outcome": "error", "message": f"{type(exc).__name__}: {exc}",
                "wall_time_s": time.perf_counter() - start}
    result = run.result
    expectations = list(run.expectations)
    if spec.get("dtc") is not None:
        expectations.append(dtc_verdict(spec["dtc"], result.dtcs))
    data = columns.columns()
    passed = result.success and all(e["passed"] for e in expectations)
    return {
        **base,
        "outcome": "passed" if passed else "failed",
        "message": "" if result.success else result.message,
        "expectations": expectations,
        "dtcs": [vars(d) for d in result.dtcs],
        "trip": {**run.trip, "gear_changes": gear_changes(data["gear"])},
        "observed": {"limp_home": bool(data["limp_home"].max() > 0.0),
                     "min_engine_speed_rpm": float(data["engine_speed_rpm"].min())},
        "final": result.final_values(),
        "simulated_time_s": result.simulated_time_s,
        "loop_wall_time_s": result.wall_time_s,
        "compile_time_s": result.compile_time_s,
        "signals": thinned({"time_s": data["time_s"], **{name: data[name] for name in plot}}),
        "recording": recording,
        "wall_time_s": time.perf_counter() - start,
    }


def gear_changes(gear: np.ndarray) -> int:
    """How often the engaged gear changed over the run (neutral counts as a gear)."""
    return int(np.count_nonzero(np.diff(gear))) if gear.size > 1 else 0


def thinned(signals: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every k-th sample (and the last) so that at most PLOT_POINTS_MAX remain."""
    n = len(signals["time_s"])
    if n <= PLOT_POINTS_MAX:
        return signals
    keep = np.unique(np.append(np.arange(0, n, math.ceil(n / PLOT_POINTS_MAX)), n - 1))
    return {name: values[keep] for name, values in signals.items()}


def dtc_verdict(expected: dict, dtcs: tuple[DtcRecord, ...]) -> dict:
    """The campaign's DTC expectation on a run: each fault's DTC (one of its checks on one of its rows)
    confirmed within its time after the fault starts, and no DTC on any other row, nor before the first
    fault (rows of the profile's own faults aside). The value is the slowest confirmation."""
    faults = expected["faults"]
    ignored = set(expected["ignore_sources"])
    rows = {row for f in faults for row in f["rows"]}
    first_s = min((f["start_s"] for f in faults), default=math.inf)
    problems, delays = [], []
    for fault in faults:
        target, start = fault["target"], fault["start_s"]
        mine = [d for d in dtcs if d.source in fault["rows"] and d.set_time_s >= start - EPSILON_S]
        if not fault["codes"]:
            problems += [f"{d.code} ({d.source} {d.check}) at {d.set_time_s:g} s, none expected"
                         for d in mine]
            continue
        hit = next((d for d in mine if d.check in fault["checks"]), None)
        if hit is None:
            problems.append(f"no {'/'.join(dict.fromkeys(fault['codes']))} ({target} "
                            f"{'/'.join(fault['checks'])}) after {fault['kind']} at {start:g} s")
            continue
        delay = hit.set_time_s - start
        delays.append(delay)
        if delay > fault["within_s"] + EPSILON_S:
            problems.append(f"{hit.code} ({hit.source} {hit.check}) {delay:.3f} s after the fault, allowed "
                            f"{fault['within_s']:.3f} s")
    for d in dtcs:
        if d.source in ignored:
            continue
        if d.source not in rows:
            problems.append(f"{d.code} ({d.source} {d.check}) at {d.set_time_s:g} s on an input without "
                            "a fault")
        elif d.set_time_s < first_s - EPSILON_S:
            problems.append(f"{d.code} ({d.source} {d.check}) at {d.set_time_s:g} s, before the fault")
    return {"expectation": "dtc expected", "signal": "dtc", "check": "dtc", "min": 0.0,
            "max": max((f["within_s"] for f in faults), default=0.0),
            "value": max(delays) if delays else math.nan, "passed": not problems,
            **({"message": "; ".join(problems)} if problems else {})}
