"""`hilbench run [PROFILE]`: a driver profile closed loop through the ECU (server.commands.run_closed), or an
open-loop plant run when the profile has a `schedule:` and no `cycle:`; to CSV/MF4 and/or a JSON summary."""

from __future__ import annotations

import argparse
import json
import sys

from server.commands.args import float_in, int_in
from server.commands.kernels import compile_kernels
from server.commands.run_closed import add_closed_loop_arguments, run_closed_loop
from server.commands.v6 import add_engine_argument
from server.errors import UserInputError


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("run", help="run a driver profile (closed loop, or open loop with a schedule)")
    parser.add_argument("profile", nargs="?",
                        help="profile name in driver_profiles/ or a YAML path (or give --truck and --cycle)")
    parser.add_argument("--truck", help="preset name or VECTO job (.vecto); overrides the profile's truck")
    parser.add_argument("--step", type=float_in(50e-6, 2e-3), default=500e-6,
                        help="fixed step in seconds, 50e-6..2e-3 (default 500e-6)")
    parser.add_argument("--duration", type=float_in(0.0, 36000.0, lo_open=True),
                        help="simulated seconds (default: the profile's duration_s)")
    parser.add_argument("--decimate", type=int_in(1, 1_000_000), default=1,
                        help="open loop: record every Nth step (default 1); closed loop records every 10 ms")
    parser.add_argument("--no-compensation", action="store_true",
                        help="handle every event on the grid (conventional fixed step)")
    parser.add_argument("--out", help="write the recording to this .csv or .mf4 file")
    add_closed_loop_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    add_engine_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.sim.plant.stepper import Plant, run_schedule
    from server.sim.scenarios import profiles
    from server.sim.scenarios.profiles import is_closed_loop
    from server.sim.scenarios.recording import write_recording
    from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

    if args.engine == "v6":
        from server.commands import v6

        return v6.run(args)
    if args.profile is None or args.cycle is not None or is_closed_loop(args.profile):
        return run_closed_loop(args)
    if args.ecu != "builtin":
        raise UserInputError(f"--ecu {args.ecu} needs a closed-loop profile (an open-loop run has no ECU)")
    if args.out is not None and not args.out.lower().endswith((".csv", ".mf4")):
        raise UserInputError(f"--out must name a .csv or .mf4 file, got {args.out!r}")
    profile = profiles.load_profile(args.profile)
    truck = load_truck(args.truck or profile.truck or DEFAULT_TRUCK)
    compile_kernels(["open loop"])
    plant = Plant(truck, step_s=args.step, compensate=not args.no_compensation, road=list(profile.road))
    profiles.check_schedule(profile, plant)
    profiles.apply_initial(profile, plant)
    duration = args.duration if args.duration is not None else profile.duration_s
    result = run_schedule(plant, list(profile.schedule), duration, args.decimate)
    if args.out is not None:
        write_recording(args.out, result.data[:, 0], result.signals())
    if args.json:
        summary = {
            "profile": str(profile.path),
            "truck": truck.name,
            "compensation": not args.no_compensation,
            **result.timing_summary(),
            "crank_events": result.crank_events,
            "final": result.final_values(),
        }
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif args.out is None:
        final = result.final_values()
        print(f"{result.simulated_time_s:g} s simulated in {result.wall_time_s:.3f} s "
              f"({result.real_time_factor:.0f}x real time); final engine_speed_rpm "
              f"{final['engine_speed_rpm']:.1f}, vehicle_speed_kmh {final['vehicle_speed_kmh']:.2f}")
    return 0 if result.success else 1

