"""The closed-loop half of `hilbench run`: a driver profile, or `--truck T --cycle PATH`, through the ECU.

`add_closed_loop_arguments` adds `--cycle` and `--out` by extension (.csv/.mf4) to the run verb;
`run_closed_loop(args)` runs, writes the recording, prints the summary and returns the exit status
(1 when an expectation fails or the state became non-finite).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from server.commands.kernels import compile_kernels, loop_workloads
from server.errors import UserInputError


def add_closed_loop_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cycle", help="a .vdri or .csv speed cycle for the driver to follow (with --truck)")


def run_closed_loop(args: argparse.Namespace) -> int:
    from server.sim.scenarios import profiles as dp

    if args.profile is None and args.cycle is None:
        raise UserInputError("run needs a PROFILE, or --truck and --cycle")
    if args.profile is not None and args.cycle is not None:
        raise UserInputError("run takes a PROFILE or --cycle, not both")
    if args.profile is not None:
        profile = dp.load_drive_profile(args.profile)
    else:
        profile = dp.cycle_profile(args.cycle)
    compile_kernels(loop_workloads(profile))
    run = dp.run_drive_profile(profile, truck=args.truck, step_s=args.step,
                               compensate=not args.no_compensation, duration_s=args.duration,
                               keep_rows=False, out=args.out)
    result = run.result
    final = result.final_values()
    if args.json:
        summary = {
            "profile": str(profile.path),
            "truck": run.truck_name,
            "compensation": not args.no_compensation,
            **result.timing_summary(),
            "passed": run.passed,
            "final": final,
            "expectations": [json_safe(e) for e in run.expectations],
            "faults": [vars(e) for e in result.fault_events],
            "dtcs": [vars(d) for d in result.dtcs],
        }
        json.dump(json_safe(summary), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"{result.simulated_time_s:g} s simulated in {result.wall_time_s:.3f} s "
              f"({result.real_time_factor:.1f}x real time); final vehicle_speed_kmh "
              f"{final['vehicle_speed_kmh']:.2f}, engine_speed_rpm {final['engine_speed_rpm']:.1f}")
        for e in run.expectations:
            print(f"{'PASS' if e['passed'] else 'FAIL'} {e['expectation']}: {e['value']} "
                  f"(allowed {e['min']}..{e['max']})")
    return 0 if run.passed else 1


def json_safe(value):
    """JSON has no infinities: unbounded limits and missing values become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value
