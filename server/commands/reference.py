"""`hilbench reference PROFILE`: the variable-step reference run of an open- or closed-loop profile, to CSV
or MF4 and/or JSON."""

from __future__ import annotations

import argparse
import json
import sys

from server.commands.args import float_in, int_in
from server.commands.kernels import compile_kernels, loop_workloads
from server.commands.v6 import add_engine_argument
from server.errors import UserInputError


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("reference", help="run the variable-step reference (scipy DOP853) of a profile")
    parser.add_argument("profile", help="profile name in driver_profiles/ or a YAML path")
    parser.add_argument("--truck", help="preset name or VECTO job (.vecto); overrides the profile's truck")
    parser.add_argument("--step", type=float_in(50e-6, 2e-3), default=500e-6,
                        help="output grid step in seconds, as `hilbench run --step` (default 500e-6)")
    parser.add_argument("--duration", type=float_in(0.0, 36000.0, lo_open=True),
                        help="simulated seconds (default: the profile's duration_s)")
    parser.add_argument("--decimate", type=int_in(1, 1_000_000), default=1,
                        help="open loop: record every Nth grid step (default 1); closed loop: every 10 ms")
    parser.add_argument("--rtol", type=float_in(1e-13, 1e-6),
                        help="relative tolerance of the solver, 1e-13..1e-6 (default 1e-9 open loop, "
                             "1e-10 closed loop)")
    parser.add_argument("--out", help="write the recorded signals to this .csv or .mf4 file")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    add_engine_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.sim.scenarios.profiles import is_closed_loop

    if args.engine == "v6":
        from server.commands import v6

        return v6.reference(args)
    if args.out is not None and not args.out.lower().endswith((".csv", ".mf4")):
        raise UserInputError(f"--out must name a .csv or .mf4 file, got {args.out!r}")
    closed = is_closed_loop(args.profile)
    if closed:
        reference, profile_path, truck_name = _closed_loop_reference(args)
    else:
        reference, profile_path, truck_name = _open_loop_reference(args)
    result = reference.run
    events = reference.events
    if args.json:
        summary = {
            "profile": profile_path,
            "truck": truck_name,
            "loop": "closed" if closed else "open",
            "method": reference.method,
            "rtol": reference.rtol,
            "step_s": result.step_s,
            "simulated_time_s": result.simulated_time_s,
            "wall_time_s": result.wall_time_s,
            "compile_time_s": result.compile_time_s,
            "real_time_factor": result.real_time_factor,
            "rhs_calls": reference.rhs_calls,
            "segments": reference.segments,
            "events": {
                "firing_tdc": int(events.firing_tdc.shape[0]),
                "shift_start_s": events.shift_start_s.tolist(),
                "shift_end_s": events.shift_end_s.tolist(),
                "clutch_lock_s": events.clutch_lock_s.tolist(),
                "cycles": max(int(reference.cycle_start_s.size) - 1, 0),
            },
            "success": result.success,
            "message": result.message,
            "final": result.final_values(),
        }
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif args.out is None:
        final = result.final_values()
        print(f"reference ({reference.method}, rtol {reference.rtol:g}): {result.simulated_time_s:g} s "
              f"simulated in {result.wall_time_s:.2f} s ({result.real_time_factor:.3g}x real time), "
              f"{reference.rhs_calls} right-hand-side calls, {reference.segments} segments; "
              f"{events.firing_tdc.shape[0]} firing TDCs, {events.shift_end_s.size} shifts, "
              f"{events.clutch_lock_s.size} clutch locks; final engine_speed_rpm "
              f"{final['engine_speed_rpm']:.3f}, vehicle_speed_kmh {final['vehicle_speed_kmh']:.4f}")
    if not result.success:
        print(f"hilbench reference: {result.message}", file=sys.stderr)
    return 0 if result.success else 1


def _open_loop_reference(args: argparse.Namespace):
    """The reference of an open-loop profile (schedule at exact times), written to --out."""
    from server.sim.plant.stepper import Plant
    from server.sim.reference.integrator import DEFAULT_RTOL, run_reference
    from server.sim.scenarios import profiles
    from server.sim.scenarios.recording import write_recording
    from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

    profile = profiles.load_profile(args.profile)
    truck = load_truck(args.truck or profile.truck or DEFAULT_TRUCK)
    compile_kernels(["open loop", "reference"])
    plant = Plant(truck, step_s=args.step, road=list(profile.road))
    profiles.apply_initial(profile, plant)
    profiles.check_schedule(profile, plant)
    duration = args.duration if args.duration is not None else profile.duration_s
    rtol = args.rtol or DEFAULT_RTOL
    reference = run_reference(plant, list(profile.schedule), duration, args.decimate, rtol)
    if args.out is not None:
        write_recording(args.out, reference.run.data[:, 0], reference.run.signals())
    return reference, str(profile.path), truck.name


def _closed_loop_reference(args: argparse.Namespace):
    """The reference of a closed-loop drive profile (ECU, driver and faults around the reference's
    plant), written to --out with the columns of `hilbench run`."""
    from server.sim.reference.plant import CLOSED_LOOP_RTOL, run_closed_reference
    from server.sim.scenarios import profiles as dp
    from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

    if args.decimate != 1:
        raise UserInputError("--decimate applies to open-loop profiles; a closed loop records every ECU task")
    profile = dp.load_drive_profile(args.profile)
    compile_kernels(loop_workloads(profile, "reference"))
    reference = run_closed_reference(profile, truck=args.truck, step_s=args.step, duration_s=args.duration,
                                     rtol=args.rtol or CLOSED_LOOP_RTOL)
    result = reference.run
    if args.out is not None:
        dp.write_loop_recording(args.out, result, profile.record)
    return reference, str(profile.path), load_truck(args.truck or profile.truck or DEFAULT_TRUCK).name
