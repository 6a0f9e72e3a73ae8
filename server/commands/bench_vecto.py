"""`hilbench bench vecto`: VECTO's truck and cycles against issue 16's targets
(server.sim.scenarios.vecto_bench), as JSON or tables with a verdict per target."""

from __future__ import annotations

import argparse
import json
import sys

from server.errors import UserInputError
from server.paths import vecto_dir


def run(args: argparse.Namespace) -> int:
    """Run the bench, print it, and exit 1 when a target is missed (each named on stderr)."""
    from server.sim.scenarios.vecto_bench import ENGINEERING_JOB, run_vecto_bench

    directory = vecto_dir()
    if not (directory / ENGINEERING_JOB).is_file():
        raise UserInputError(f"VECTO data not found under {directory} (no {ENGINEERING_JOB}): set "
                             "HILBENCH_VECTO_DIR to the directory with VECTO's trucks and cycles")
    progress = None if args.json else (lambda text: print(f"... {text}", file=sys.stderr, flush=True))
    summary = run_vecto_bench(directory, progress=progress)
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_tables(summary))
    missed = [name for name, ok in summary["targets"].items() if not ok]
    for name in missed:
        print(f"hilbench bench vecto: target missed: {name}", file=sys.stderr)
    return 1 if missed else 0


def _verdict(ok: bool) -> str:
    return "ok" if ok else "MISSED"


def _build_up_error(point: dict) -> str:
    """The build-up time against its PT1 constant, as a share ('-' where the curve has no constant)."""
    if point["pt1_s"] <= 0.0:
        return "-"
    return f"{point['build_up_s'] / point['pt1_s'] - 1.0:.1%}"


def format_tables(summary: dict) -> str:
    """Full load, cycles, climbs, missions and the targets, one table each."""
    lines = [f"VECTO data {summary['vecto_dir']}: wall time {summary['wall_time_s']:.1f} s (numba kernels "
             f"loaded or compiled before timing: {summary['compile_time_s']:.1f} s)", ""]
    for truck, points in summary["full_load"].items():
        lines += [f"full load on the dynamometer, {truck} truck",
                  f"{'rpm':>7}{'curve Nm':>10}{'settled Nm':>12}{'error':>8}{'build-up s':>12}{'PT1 s':>8}"
                  f"{'error':>8}"]
        for p in points:
            lines.append(f"{p['speed_rpm']:>7.0f}{p['curve_torque_nm']:>10.0f}{p['settled_torque_nm']:>12.0f}"
                         f"{p['torque_error']:>8.1%}{p['build_up_s']:>12.2f}{p['pt1_s']:>8.2f}"
                         f"{_build_up_error(p):>8}")
        lines.append("")
    lines += ["driver-strategy cycles, engineering truck, to the cycle's end",
              f"{'cycle':<36}{'time s':>8}{'km':>7}{'km/h':>7}{'shifts':>7}{'back m':>8}{'neutral':>9}"
              f"{'driver':>8}  verdict"]
    for d in summary["cycles"]:
        lines.append(f"{d['cycle']:<36}{d['time_s']:>8.0f}{d['distance_m'] / 1000:>7.2f}"
                     f"{d['average_speed_kmh']:>7.1f}{d['gear_changes']:>7}{d['backward_travel_m']:>8.2f}"
                     f"{d['neutral_share']:>9.1%}{d['driver_neutral_share']:>8.1%}  {_verdict(d['passed'])}"
                     + ("" if d["success"] else f": {d['message']}"))
    lines += ["(neutral: all of the run in neutral while moving; driver: outside the gearbox's traction "
              "interruptions)", "", "climbs from rest at full load, engineering truck",
              f"{'grade %':>8}{'steady km/h':>13}{'expected':>10}{'error':>8}{'gear':>6}{'best':>6}  "
              f"{'limited by':<14}verdict"]
    for c in summary["climbs"]:
        lines.append(f"{c['grade_pct']:>8g}{c['steady_speed_kmh']:>13.2f}{c['expected_speed_kmh']:>10.2f}"
                     f"{c['error']:>8.1%}{c['settled_gear']:>6}{c['best_gear']:>6}  {c['limited_by']:<14}"
                     f"{_verdict(c['passed'])}" + ("" if c["success"] else f": {c['message']}"))
    lines += ["", "missions, declaration truck at reference load",
              f"{'cycle':<18}{'mission':<19}{'km':>7}{'km/h':>7}{'l/100km':>9}{'g/km':>8}{'g/t-km':>8}"
              f"{'CO2 g/km':>10}{'residual':>10}{'driver':>8}  verdict"]
    for m in summary["missions"]:
        t = m["trip"]
        lines.append(f"{m['cycle']:<18}{m['mission']:<19}{t['distance_km']:>7.2f}"
                     f"{t['average_speed_kmh']:>7.1f}{t['fuel_l_per_100km']:>9.2f}{t['fuel_g_per_km']:>8.1f}"
                     f"{t['fuel_g_per_tkm']:>8.2f}{t['co2_g_per_km']:>10.1f}{t['energy_residual_share']:>10.3%}"
                     f"{m['driver_neutral_share']:>8.1%}  {_verdict(m['passed'])}"
                     + ("" if m["success"] else f": {m['message']}"))
    verdicts = ", ".join(f"{name} {_verdict(ok)}" for name, ok in summary["targets"].items())
    lines += ["", f"targets: {verdicts}"]
    return "\n".join(lines)
