"""`hilbench bench vecto`: VECTO's own truck on VECTO's own cycles, against the issue's targets.

- Full load: the engine on the dynamometer (`full_load.full_load_check`), VECTO's truck and the preset:
  settled torque within 2 % of the curve, build-up within 30 % of its PT1 constant, at every speed.
- Driver strategy: every cycle in `cycles_driver_strategy/` with the engineering truck, to its end: no
  run failing the physics guard, no backward travel, the share of the run in neutral while moving (all
  of it, and outside the gearbox's traction interruptions: the driver's own neutral) under 3 %.
- Climbs: from rest up a constant grade (1, 2, 5, 10, 15 %) until steady: the steady speed against the
  full-load power balance in the best gear (`climb.power_balance`; where that lies above the target
  speed, the target), within 3 %, and the gear the truck settles in.
- Missions: LongHaul, RegionalDelivery and UrbanDelivery with the declaration truck at reference load
  (the class-5 tractor has no Urban delivery mission in VECTO's segment table: that cycle is driven
  with the Regional delivery mission's body and payload): the trip summary, its energy accounts closing
  within 0.5 % of the engine's positive work.
- The whole bench's wall time, under 3 minutes (the kernels' compile, or cache load, before it apart).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from server.sim.driver.cycles import DISTANCE_BASED, SpeedCycle
from server.sim.scenarios.climb import best_gear, power_balance
from server.sim.scenarios.full_load import full_load_check
from server.sim.scenarios.profiles import cycle_profile, run_drive_profile
from server.sim.scenarios.trip import trip_summary
from server.sim.trucks.params import Truck
from server.sim.trucks.presets import load_truck
from server.sim.trucks.vecto import truck_from_vecto

ENGINEERING_JOB = Path("truck_40t_engineering") / "40t_Long_Haul_Truck.vecto"
DECLARATION_JOB = Path("truck_40t_declaration") / "40t_Long_Haul_Truck.vecto"
MISSIONS = (("LongHaul", "Long haul"), ("RegionalDelivery", "Regional delivery"),
            ("UrbanDelivery", "Regional delivery"))  # cycle, the mission whose body and payload it gets
CLIMBS = ((1.0, 3000.0), (2.0, 3000.0), (5.0, 3000.0), (10.0, 1500.0), (15.0, 800.0))  # grade %, length m
CLIMB_TARGET_KMH = 85.0
STEADY_SHARE = 0.25  # the steady speed: the mean over the climb's last quarter
NEUTRAL_SHARE_MAX = 0.03
CLIMB_TOLERANCE = 0.03
RESIDUAL_MAX = 0.005
WALL_TIME_MAX_S = 180.0
MOVING_KMH = 0.5


def neutral_shares(time_s: np.ndarray, speed_kmh: np.ndarray, gear: np.ndarray,
                   interruption_s: float) -> tuple[float, float]:
    """Shares of the run in neutral while moving: all of it, and outside the gearbox's traction
    interruptions (stretches in neutral between two engaged gears no longer than the interruption)."""
    neutral = (gear == 0) & (np.abs(speed_kmh) > MOVING_KMH)
    row_s = float(np.median(np.diff(time_s)))
    total = max(time_s[-1] - time_s[0], row_s)
    interrupted = 0
    k = 0
    while k < gear.size:
        if gear[k] != 0:
            k += 1
            continue
        end = k
        while end < gear.size and gear[end] == 0:
            end += 1
        between_gears = k > 0 and end < gear.size
        if between_gears and (end - k) * row_s <= interruption_s + 2.0 * row_s:
            interrupted += int(np.count_nonzero(neutral[k:end]))
        k = end
    all_neutral = np.count_nonzero(neutral) * row_s
    return all_neutral / total, (all_neutral - interrupted * row_s) / total


def _drive(truck: Truck, cycle_path: Path) -> dict:
    """One driver-strategy cycle to its end, with its figures."""
    profile = cycle_profile(str(cycle_path))
    started = time.perf_counter()
    run = run_drive_profile(profile, truck=truck)
    wall = time.perf_counter() - started
    r = run.result
    c = {name: r.data[:, i] for i, name in enumerate(r.names)}
    t, v, gear, x = c["time_s"], c["vehicle_speed_kmh"], c["gear"], c["distance_m"]
    neutral, driver_neutral = neutral_shares(t, v, gear, truck.gearbox.shift_time_s)
    ended = bool(x[-1] >= profile.cycle.end - 1.0)
    backward_m = float((np.maximum.accumulate(x) - x).max())  # the most it fell back behind its furthest
    return {
        "cycle": cycle_path.stem, "success": r.success, "message": r.message, "ended": ended,
        "time_s": float(t[-1]), "distance_m": float(x[-1]), "wall_time_s": wall,
        "average_speed_kmh": float(x[-1] / t[-1] * 3.6) if t[-1] > 0 else 0.0,
        "backward_travel_m": backward_m, "neutral_share": neutral, "driver_neutral_share": driver_neutral,
        "gear_changes": int(np.count_nonzero(np.diff(gear))),
        "passed": bool(r.success and ended and backward_m <= 0.3 and driver_neutral < NEUTRAL_SHARE_MAX),
    }


def _climb_cycle(grade_pct: float, length_m: float) -> SpeedCycle:
    """From rest (a 2 s stop) up a constant grade at the target speed."""
    return SpeedCycle(f"climb {grade_pct:g} %", DISTANCE_BASED, np.array([0.0, 1.0, length_m]),
                      np.array([0.0, CLIMB_TARGET_KMH, CLIMB_TARGET_KMH]), np.full(3, grade_pct),
                      np.array([2.0, 0.0, 0.0]))


def _climb(truck: Truck, grade_pct: float, length_m: float, template) -> dict:
    """A climb until steady against the power balance in the best gear."""
    profile = replace(template, cycle=_climb_cycle(grade_pct, length_m))
    r = run_drive_profile(profile, truck=truck).result
    c = {name: r.data[:, i] for i, name in enumerate(r.names)}
    x = c["distance_m"]
    steady = x > x[-1] * (1.0 - STEADY_SHARE)
    speed = float(c["vehicle_speed_kmh"][steady].mean())
    gears, counts = np.unique(c["gear"][steady], return_counts=True)
    balances = power_balance(truck, grade_pct)
    best = best_gear(balances)
    expected = min(best.speed_kmh, CLIMB_TARGET_KMH)
    error = (speed - expected) / expected
    return {
        "grade_pct": grade_pct, "success": r.success, "message": r.message, "steady_speed_kmh": speed,
        "settled_gear": int(gears[np.argmax(counts)]), "best_gear": best.gear,
        "balance_speed_kmh": best.speed_kmh, "expected_speed_kmh": expected,
        "limited_by": "power" if best.speed_kmh < CLIMB_TARGET_KMH else "target speed",
        "error": error, "balance_by_gear_kmh": {b.gear: b.speed_kmh for b in balances if b.speed_kmh > 0.0},
        "passed": bool(r.success and abs(error) <= CLIMB_TOLERANCE),
    }


def _mission(vecto_dir: Path, cycle: str, mission: str) -> dict:
    """One mission cycle with the declaration truck at reference load, its trip summary and figures."""
    truck = truck_from_vecto(vecto_dir / DECLARATION_JOB, mission, "reference")
    cycle_path = vecto_dir / "cycles_mission" / f"{cycle}.vdri"
    profile = cycle_profile(str(cycle_path))
    started = time.perf_counter()
    r = run_drive_profile(profile, truck=truck).result
    wall = time.perf_counter() - started
    trip = trip_summary(r, truck)
    c = {name: r.data[:, i] for i, name in enumerate(r.names)}
    neutral, driver_neutral = neutral_shares(c["time_s"], c["vehicle_speed_kmh"], c["gear"],
                                             truck.gearbox.shift_time_s)
    ended = bool(c["distance_m"][-1] >= profile.cycle.end - 20.0)
    return {
        "cycle": cycle, "mission": mission, "loading": "reference", "success": r.success,
        "message": r.message, "ended": ended, "wall_time_s": wall, "neutral_share": neutral,
        "driver_neutral_share": driver_neutral, "trip": trip,
        "passed": bool(r.success and ended and abs(trip["energy_residual_share"]) <= RESIDUAL_MAX
                       and driver_neutral < NEUTRAL_SHARE_MAX),
    }


def run_vecto_bench(vecto_dir: Path, progress: Callable[[str], None] | None = None) -> dict:
    """Every part of the bench (see the module docstring), with a verdict per target."""
    say = progress or (lambda text: None)
    engineering = load_truck(vecto_dir / ENGINEERING_JOB)
    cycles = sorted((vecto_dir / "cycles_driver_strategy").glob("*.vdri"))
    compile_start = time.perf_counter()
    run_drive_profile(cycle_profile(str(cycles[0])), truck=engineering, duration_s=0.1)
    compile_s = time.perf_counter() - compile_start
    started = time.perf_counter()
    say("full load on the dynamometer")
    full_load = {name: [p.as_dict() for p in full_load_check(truck)]
                 for name, truck in (("vecto", engineering), ("preset", load_truck("v8_420kw_40t")))}
    drives = []
    for path in cycles:
        say(f"cycle {path.stem}")
        drives.append(_drive(engineering, path))
    template = cycle_profile(str(cycles[0]))
    climbs = []
    for grade, length in CLIMBS:
        say(f"climb {grade:g} %")
        climbs.append(_climb(engineering, grade, length, template))
    missions = []
    for cycle, mission in MISSIONS:
        say(f"mission {cycle}")
        missions.append(_mission(vecto_dir, cycle, mission))
    wall = time.perf_counter() - started
    full_load_ok = all(p["torque_ok"] and p["build_up_ok"] for points in full_load.values() for p in points)
    targets = {
        "full_load": full_load_ok,
        "cycles": all(d["passed"] for d in drives),
        "climbs": all(c["passed"] for c in climbs),
        "missions": all(m["passed"] for m in missions),
        "wall_time": wall < WALL_TIME_MAX_S,
    }
    return {"vecto_dir": str(vecto_dir), "compile_time_s": compile_s, "wall_time_s": wall,
            "full_load": full_load, "cycles": drives, "climbs": climbs, "missions": missions,
            "targets": targets, "passed": all(targets.values())}
