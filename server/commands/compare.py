"""`hilbench compare PROFILE`: the reference, the compensated and the uncompensated fixed-step run of one
profile (open loop, or closed loop through ECU and driver) at one step, with every error against the
reference, wall times and real-time factors. `hilbench compare RUN_ID --window A:B`: a stretch of a
recorded run (driven by hand too) rerun from its state at A with its stamped commands, at its own fixed
step and as the reference, and the same errors over [A, B]. `--rrd PATH` writes the runs, the reference
and the errors into one Rerun file with the bench's blueprint."""

from __future__ import annotations

import argparse
import json
import sys

from server.commands.args import float_in
from server.commands.kernels import compile_kernels, loop_workloads
from server.commands.v6 import add_engine_argument
from server.errors import UserInputError

DEFAULT_STEP_S = 500e-6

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
    parser.add_argument("profile", metavar="PROFILE|RUN_ID",
                        help="profile name in driver_profiles/ or a YAML path; or a run id of the registry")
    parser.add_argument("--window", type=window_type, metavar="A:B",
                        help="with a run id: the stretch from A to B s of simulated time (either may be left "
                             "out: default the run's last 20 s)")
    parser.add_argument("--truck", help="preset name or VECTO job (.vecto); overrides the profile's truck")
    parser.add_argument("--step", type=float_in(50e-6, 2e-3),
                        help="fixed step in seconds, 50e-6..2e-3 (default 500e-6)")
    parser.add_argument("--duration", type=float_in(0.0, 36000.0, lo_open=True),
                        help="simulated seconds (default: the profile's duration_s)")
    parser.add_argument("--rtol", type=float_in(1e-13, 1e-6),
                        help="relative tolerance of the reference, 1e-13..1e-6 (default 1e-9 open loop, "
                             "1e-10 closed loop)")
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")
    parser.add_argument("--rrd", metavar="PATH",
                        help="also write the runs, the reference and the errors to this Rerun .rrd file")
    add_engine_argument(parser)
    parser.set_defaults(func=run)


def window_type(text: str) -> tuple[float | None, float | None]:
    """`--window A:B` in seconds of simulated time, either side may be empty (its default)."""
    start, colon, end = text.partition(":")
    try:
        bounds = tuple(float(part) if part.strip() else None for part in (start, end))
    except ValueError:
        bounds = None
    if not colon or bounds is None or any(b is not None and not 0.0 <= b <= 36000.0 for b in bounds):
        raise argparse.ArgumentTypeError(f"must be A:B, seconds within [0, 36000] (either may be left out), "
                                         f"got {text!r}")
    return bounds


def run(args: argparse.Namespace) -> int:
    from server.service.registry import RUN_ID
    from server.sim.reference.compare import closed_loop_runs, open_loop_runs
    from server.sim.reference.integrator import DEFAULT_RTOL
    from server.sim.reference.plant import CLOSED_LOOP_RTOL
    from server.sim.scenarios import profiles
    from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck
    from server.viz.rerun_file import rrd_output

    if args.engine == "v6":
        from server.commands import v6

        return v6.compare(args)
    rrd = rrd_output(args.rrd) if args.rrd is not None else None
    if RUN_ID.match(args.profile):
        return _run_window(args, rrd)
    if args.window is not None:
        raise UserInputError(f"--window needs a run id (r...), got the profile {args.profile!r}")
    step = args.step if args.step is not None else DEFAULT_STEP_S
    if profiles.is_closed_loop(args.profile):
        profile = profiles.load_drive_profile(args.profile)
        duration = args.duration if args.duration is not None else profile.duration_s
        if duration is None:
            raise UserInputError(f"{profile.path}: compare needs a duration (--duration or duration_s)")
        rtol = args.rtol or CLOSED_LOOP_RTOL
        compile_kernels(["open loop", *loop_workloads(profile, "reference")])  # open loop: the logging plant
        runs = closed_loop_runs(profile, step, duration, rtol, args.truck)
    else:
        profile = profiles.load_profile(args.profile)
        truck = load_truck(args.truck or profile.truck or DEFAULT_TRUCK)
        duration = args.duration if args.duration is not None else profile.duration_s
        compile_kernels(["open loop", "reference"])
        runs = open_loop_runs(profile, truck, step, duration, args.rtol or DEFAULT_RTOL)
    summary = runs.summary()
    if rrd is not None:
        _write_comparison(runs, rrd)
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


def _write_comparison(runs, rrd) -> None:
    """The three runs of a profile into one .rrd with the blueprint."""
    import time
    from pathlib import Path

    from server.viz.recorded import log_comparison
    from server.viz.run_recording import RerunTarget, RunRecording

    recording_id = f"compare-{Path(runs.profile).stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    target = RunRecording(recording_id, runs.compensated.run.names, RerunTarget(save_dir=rrd.parent),
                          rrd.name)
    log_comparison(target, runs)
    target.close()
    print(f"hilbench compare: wrote {rrd}", file=sys.stderr)


def _run_window(args: argparse.Namespace, rrd) -> int:
    """`compare RUN_ID --window A:B`: the window's twin and reference, here, and their errors."""
    import tempfile
    from pathlib import Path

    from server.paths import data_dir
    from server.service.registry import RunRegistry
    from server.service.window import WindowComparison, plan_recorded_window, resolve_start
    from server.sim.reference.plant import CLOSED_LOOP_RTOL
    from server.sim.scenarios.recording import read_recording
    from server.viz.recorded import log_recording, log_window, recording_names
    from server.viz.run_recording import RerunTarget, RunRecording

    if args.truck is not None or args.step is not None or args.duration is not None:
        raise UserInputError("--truck, --step and --duration apply to a profile; a run's window runs with "
                             "the run's own truck and step")
    registry = RunRegistry(data_dir())
    start_s, end_s = args.window or (None, None)
    plan = plan_recorded_window(registry, args.profile, start_s, end_s, max_s=None)
    compile_kernels(["closed loop", "open loop", "reference"])  # the run replayed, its twin, the reference
    with tempfile.TemporaryDirectory(prefix="hilbench-compare-") as tmp:
        window = WindowComparison(resolve_start(plan.start, Path(tmp) / "log"), Path(tmp) / "window",
                                  args.rtol or CLOSED_LOOP_RTOL, plan.report_from_s)
        try:
            if rrd is not None:
                row = registry.get(args.profile)
                if row.recording is None:
                    raise UserInputError(f"run {row.id} has no recording (status {row.status})")
                recording = read_recording(row.recording)
                target = RunRecording(row.id, recording_names(recording), RerunTarget(save_dir=rrd.parent),
                                      rrd.name)
                log_recording(target, recording)
                figures = log_window(target, window, plan.end_step, plan.commands, compare=True)
                target.close()
                print(f"hilbench compare: wrote {rrd}", file=sys.stderr)
            else:
                window.advance(plan.end_step, plan.commands)
                figures = window.figures()
        finally:
            window.close()
    if args.json:
        json.dump(figures, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_window(figures))
    if not figures["success"]:
        print(f"hilbench compare: {figures['message']}", file=sys.stderr)
    return 0 if figures["success"] else 1


def format_window(figures: dict) -> str:
    """A window's comparison as a table: the runs' speed, then errors by signal and event times."""
    rtf = figures["real_time_factor"]
    lines = [
        f"run {figures['run_id']}, window {figures['start_s']:g} s to {figures['end_s']:g} s (both runs from "
        f"{figures['from_s']:g} s, with the run's stamped commands), "
        f"{'compensated' if figures['compensation'] else 'uncompensated'} fixed step against the reference "
        f"({figures['method']}, rtol {figures['rtol']:g})",
        f"wall time: reference {figures['wall_time_s']['reference']:.2f} s ({rtf['reference']:.3g}x real "
        f"time), fixed step {figures['wall_time_s']['fixed_step']:.2f} s ({rtf['fixed_step']:.3g}x)",
        "",
        f"{'error against the reference':<32}{'rms':>12}{'max':>12}",
    ]
    labels = dict(SIGNAL_ROWS)
    for key, error in figures["errors"].items():
        text = f"{labels.get(key, key):<32}{error['rms']:>12.3e}{error['max']:>12.3e}"
        if "reference_count" in error:
            text += f"   (events: reference {error['reference_count']}, run {error['count']})"
        lines.append(text)
    return "\n".join(lines)
