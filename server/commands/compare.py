"""`hilbench compare PROFILE`: the reference, the compensated and the uncompensated fixed-step run of one
profile (open loop, or closed loop through ECU and driver) at one step, with every error against the
reference, wall times and real-time factors."""

from __future__ import annotations

import argparse
import json
import sys

from server.commands.args import float_in
from server.commands.kernels import compile_kernels, loop_workloads
from server.errors import UserInputError

SIGNAL_ROWS = (
    ("engine_speed_rpm", "engine_speed_rpm"),
    ("vehicle_speed_kmh", "vehicle_speed_kmh"),
    ("engine_torque_nm", "engine_torque_nm (cycle mean)"),
    ("charge_air_pressure_bar", "charge_air_pressure_bar"),
    ("crank_angle_deg", "crank_angle_deg (phase)"),
    ("firing_tdc_s", "firing TDC time, s"),
    ("shift_start_s", "shift start time, s"),
    ("shift_end_s", "shift end time, s"),
    ("clutch_lock_s", "clutch lock time, s"),
)


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("compare",
                              help="errors of the fixed-step runs against the variable-step reference")
    parser.add_argument("profile", help="profile name in driver_profiles/ or a YAML path")
    parser.add_argument("--truck", help="preset name or VECTO job (.vecto); overrides the profile's truck")
    parser.add_argument("--step", type=float_in(50e-6, 2e-3), default=500e-6,
                        help="fixed step in seconds, 50e-6..2e-3 (default 500e-6)")
    parser.add_argument("--duration", type=float_in(0.0, 36000.0, lo_open=True),
                        help="simulated seconds (default: the profile's duration_s)")
    parser.add_argument("--rtol", type=float_in(1e-13, 1e-6),
                        help="relative tolerance of the reference, 1e-13..1e-6 (default 1e-9 open loop, "
                             "1e-10 closed loop)")
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.sim.reference.compare import compare_drive_profile, compare_profile
    from server.sim.reference.integrator import DEFAULT_RTOL
    from server.sim.reference.plant import CLOSED_LOOP_RTOL
    from server.sim.scenarios import profiles
    from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

    if profiles.is_closed_loop(args.profile):
        profile = profiles.load_drive_profile(args.profile)
        duration = args.duration if args.duration is not None else profile.duration_s
        if duration is None:
            raise UserInputError(f"{profile.path}: compare needs a duration (--duration or duration_s)")
        rtol = args.rtol or CLOSED_LOOP_RTOL
        compile_kernels(["open loop", *loop_workloads(profile, "reference")])  # open loop: the logging plant
        summary = compare_drive_profile(profile, args.step, duration, rtol, args.truck)
    else:
        profile = profiles.load_profile(args.profile)
        truck = load_truck(args.truck or profile.truck or DEFAULT_TRUCK)
        duration = args.duration if args.duration is not None else profile.duration_s
        compile_kernels(["open loop", "reference"])
        summary = compare_profile(profile, truck, args.step, duration, args.rtol or DEFAULT_RTOL)
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_table(summary))
    failed = [row["message"] for row in summary["rows"] if not row["success"]]
    for message in failed:
        print(f"hilbench compare: {message}", file=sys.stderr)
    return 1 if failed else 0


def format_table(summary: dict) -> str:
    """The comparison as a readable table: runs with their speed, then errors by signal."""
    ref, compensated, uncompensated = summary["rows"]
    lines = [
        f"{summary['profile']} on {summary['truck']}: {summary['sim_time_s']:g} s simulated at step "
        f"{summary['step_s'] * 1e6:g} us (numba compile/load before timing: {summary['compile_s']:.2f} s)",
        "",
        f"{'configuration':<34}{'wall time s':>12}{'x real time':>13}{'speed gain':>12}",
    ]
    for row in summary["rows"]:
        name = row["configuration"]
        if name == "reference_variable_step":
            name = f"reference ({row['method']}, rtol {row['rtol']:g})"
        lines.append(f"{name:<34}{row['wall_time_s']:>12.3f}{row['realtime_factor']:>13.3g}"
                     f"{row['speed_gain']:>12.3g}")
    lines += [
        f"reference: {ref['rhs_calls']} right-hand-side calls in {ref['segments']} segments between events",
        "",
        f"{'error against the reference':<32}{'compensated rms':>17}{'max':>11}"
        f"{'uncompensated rms':>19}{'max':>11}",
    ]
    for key, label in SIGNAL_ROWS:
        a = compensated["errors"][key]
        b = uncompensated["errors"][key]
        text = f"{label:<32}{a['rms']:>17.3e}{a['max']:>11.3e}{b['rms']:>19.3e}{b['max']:>11.3e}"
        if "reference_count" in a:
            text += f"   (events: reference {a['reference_count']}, runs {a['count']} / {b['count']})"
        lines.append(text)
    lines.append("shift and clutch-lock times of the fixed-step runs are read from the rows of every step "
                 "(one step resolution); firing TDCs from the kernel's event log")
    return "\n".join(lines)
