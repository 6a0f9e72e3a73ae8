"""`hilbench bench`: the first source's Table 1 (simulation execution speeds) on this bench.

The scenario is the full-power acceleration of the 40 t truck (`full_power_acceleration_40t`, closed
loop: ECU over CAN, driver, two upshifts, smoke and speed limitation), 100 s at 500 us, run three ways:
the variable-step reference (`reference_plant.ReferencePlant` in the loop), the fixed step without and
with compensation. Each fixed-step run is measured against the reference (`compare.
errors_against_reference`), and a step sweep (50 .. 1000 us) shows which step each method needs for
the same accuracy.

How it is measured. Every configuration runs in its own child process (multiprocessing, spawn), one
after the other, so the peak memory of a row is that run's own: the child's peak resident set size
(`VmHWM` of /proc/self/status, which includes the interpreter, numpy, scipy and numba
and, for a fixed-step run, the reference rows it is compared with). A first child runs every
configuration for a few ECU tasks, as each measured child runs it, to compile the numba kernels into their
on-disk cache (`compile_time_s`; `hilbench bench` has compiled them before when the cache was cold, so this
is their load time); each measured child then loads them and runs one ECU task before its clock starts
(`ClosedLoop.run`), so `wall_time_s` is the simulation alone. A fixed-step child times the run on the
plain Plant and reads its peak memory, then repeats it on the logging plant the errors need (firing-TDC
log, torque integral at every step, shift and clutch-lock detection), which must give the same rows
bit for bit.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from functools import partial
from pathlib import Path

from server.errors import UserInputError
from server.paths import PROJECT_ROOT
from server.processes import memory_mb
from server.sim.scenarios.profiles import resolve_profile_path

SCENARIO = "full_power_acceleration_40t"
STEP_US = 500
SWEEP_STEPS_US = (50, 100, 250, 500, 1000)
DURATION_S = 100.0
DURATION_MAX_S = 3600.0
STEP_US_RANGE = (5, 2000)
ECU_PERIOD_US = 10_000
WARM_UP_S = 0.05
CONFIGURATIONS = ("reference_variable_step", "fixed_step_uncompensated", "fixed_step_compensated")


def check_duration_s(duration_s: float) -> float:
    if not (math.isfinite(duration_s) and 0.0 < duration_s <= DURATION_MAX_S):
        raise UserInputError(f"duration must be within (0, {DURATION_MAX_S:g}] s, got {duration_s}")
    return float(duration_s)


def check_steps_us(steps_us: list[int]) -> tuple[int, ...]:
    """Sweep steps in whole microseconds, each within STEP_US_RANGE and a divisor of the 10 ms ECU period."""
    lo, hi = STEP_US_RANGE
    if not steps_us:
        raise UserInputError("--steps-us needs at least one step")
    for step in steps_us:
        whole = isinstance(step, int) and not isinstance(step, bool)
        if not whole or not lo <= step <= hi or ECU_PERIOD_US % step:
            raise UserInputError(f"--steps-us entries must be integers within [{lo}, {hi}] that divide the "
                                 f"{ECU_PERIOD_US} us ECU period, got {step!r}")
    return tuple(sorted(set(steps_us)))


def seeds_dir() -> Path:
    """The source documents: `HILBENCH_SEEDS_DIR`, default `../shared/seeds` beside the checkout."""
    configured = os.environ.get("HILBENCH_SEEDS_DIR")
    return Path(configured) if configured else PROJECT_ROOT.parent / "shared" / "seeds"


def source_table_1() -> list[list[str]] | None:
    """The first source's Table 1 as read from its text (header row first), or None when absent."""
    files = sorted(seeds_dir().glob("000_*.txt"))
    if not files:
        return None
    lines = files[0].read_text(encoding="utf-8").splitlines()
    for i, line in enumerate(lines):
        if line.startswith("Table 1."):
            rows = []
            for row in lines[i + 1:]:
                if not row.strip():
                    break
                rows.append([cell.strip() for cell in row.split("\t")])
            return rows or None
    return None


def source_table_lines(source: list[list[str]] | None) -> list[str]:
    """The source's Table 1 as text lines under its title, its columns aligned (or how to find it)."""
    lines = ["the source's Table 1 (000, simulation execution speeds; 100 s, 500 us, V6 closed loop)"]
    if source is None:
        return [*lines, "(not found: set HILBENCH_SEEDS_DIR to the directory with the source's 000_*.txt)"]
    widths = [max(len(row[i]) if i < len(row) else 0 for row in source) for i in range(len(source[0]))]
    return lines + ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=False)).rstrip()
                    for row in source]


def _peak_memory_mb() -> float:
    """This process's peak resident set (VmHWM), its own even in a child a big process spawned."""
    return memory_mb("VmHWM")


def _warm_up(profile_name: str, step_s: float) -> None:
    """Compile (or load) every kernel the measured runs use, into numba's on-disk cache: each measured
    child's runs, briefly, so that none of them compiles (which would count in its peak memory)."""
    from server.sim.plant.stepper import Plant
    from server.sim.reference import compare
    from server.sim.reference.plant import run_closed_reference
    from server.sim.scenarios import profiles

    profile = profiles.load_drive_profile(profile_name)
    run_closed_reference(profile, step_s=step_s, duration_s=WARM_UP_S)
    for compensate in (True, False):
        profiles.run_drive_profile(profile, step_s=step_s, compensate=compensate, duration_s=WARM_UP_S,
                                   plant_factory=partial(Plant, fine_step=True))
        compare.run_fixed_step_loop(profile, step_s, compensate, WARM_UP_S)


def _measure_reference(profile_name: str, step_s: float, duration_s: float) -> dict:
    from server.sim.reference.plant import run_closed_reference
    from server.sim.scenarios import profiles

    profile = profiles.load_drive_profile(profile_name)
    reference = run_closed_reference(profile, step_s=step_s, duration_s=duration_s)
    return {"reference": reference, "peak_memory_mb": _peak_memory_mb()}


def _measure_fixed(profile_name: str, step_s: float, compensate: bool, duration_s: float, reference) -> dict:
    """The timed run on the plain Plant (as `hilbench run` runs), then the same run on the logging plant
    for the errors (its logs cost 10 to 30 % of the wall time, so it is not the one timed)."""
    from server.sim.plant.stepper import Plant
    from server.sim.reference import compare
    from server.sim.scenarios import profiles

    profile = profiles.load_drive_profile(profile_name)
    run = profiles.run_drive_profile(profile, step_s=step_s, compensate=compensate,
                                           duration_s=duration_s,
                                           plant_factory=partial(Plant, fine_step=True)).result
    peak_mb = _peak_memory_mb()  # the run's own, before the logging repeat (measurement, not the run)
    logged = compare.run_fixed_step_loop(profile, step_s, compensate, duration_s)
    if logged.run.data.tobytes() != run.data.tobytes():
        raise RuntimeError("the logging plant's run differs from the plain run")
    errors = compare.errors_against_reference(reference, logged)
    return {"wall_time_s": run.wall_time_s, "realtime_factor": run.real_time_factor,
            "load_time_s": run.compile_time_s, "success": run.success, "message": run.message,
            "errors": errors, "peak_memory_mb": peak_mb}


def _in_child(function, *args):
    """function(*args) in a fresh spawned process (its own memory, its own peak)."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(function, args)


def run_bench(duration_s: float = DURATION_S, steps_us: tuple[int, ...] = SWEEP_STEPS_US,
              profile_name: str = SCENARIO, progress=None) -> dict:
    """The bench's JSON: the three configurations at STEP_US, then the step sweep. `progress(text)` is
    told before each run starts."""
    duration_s = check_duration_s(duration_s)
    steps_us = check_steps_us(list(steps_us))
    resolve_profile_path(profile_name)
    say = progress or (lambda _text: None)
    step_s = STEP_US / 1e6  # division: 50 / 1e6 is 5e-05 exactly, 50 * 1e-6 falls just below it
    say("compiling the kernels (numba cache)")
    start = time.perf_counter()
    _in_child(_warm_up, profile_name, step_s)
    compile_s = time.perf_counter() - start
    say(f"reference_variable_step, {duration_s:g} s")
    measured = _in_child(_measure_reference, profile_name, step_s, duration_s)
    reference = measured["reference"]
    ref_run = reference.run
    ref_wall = ref_run.wall_time_s
    rows = [{
        "configuration": "reference_variable_step",
        "wall_time_s": ref_wall,
        "speed_gain": 1.0,
        "realtime_factor": ref_run.real_time_factor,
        "peak_memory_mb": measured["peak_memory_mb"],
        "errors": {},
        "method": reference.method,
        "rtol": reference.rtol,
        "rhs_calls": reference.rhs_calls,
        "segments": reference.segments,
        "success": ref_run.success,
        "message": ref_run.message,
    }]
    fixed: dict[tuple[int, bool], dict] = {}
    for step_us, compensate in [(STEP_US, False), (STEP_US, True),
                                *[(s, c) for s in steps_us if s != STEP_US for c in (True, False)]]:
        name = "fixed_step_compensated" if compensate else "fixed_step_uncompensated"
        say(f"{name} at {step_us} us, {duration_s:g} s")
        fixed[step_us, compensate] = _in_child(_measure_fixed, profile_name, step_us / 1e6, compensate,
                                               duration_s, reference)
    for compensate in (False, True):
        run = fixed[STEP_US, compensate]
        rows.append({
            "configuration": "fixed_step_compensated" if compensate else "fixed_step_uncompensated",
            "wall_time_s": run["wall_time_s"],
            "speed_gain": ref_wall / max(run["wall_time_s"], 1e-9),
            "realtime_factor": run["realtime_factor"],
            "peak_memory_mb": run["peak_memory_mb"],
            "errors": run["errors"],
            "success": run["success"],
            "message": run["message"],
        })
    sweep = [{
        "step_us": step_us,
        **{("compensated" if c else "uncompensated"): {**fixed[step_us, c]["errors"],
                                                        "wall_time_s": fixed[step_us, c]["wall_time_s"]}
           for c in (True, False)},
    } for step_us in steps_us]
    return {
        "scenario": profile_name,
        "step_us": STEP_US,
        "sim_time_s": ref_run.simulated_time_s,
        "compile_time_s": compile_s,
        "rows": rows,
        "step_sweep": sweep,
    }
