"""The closed-loop half of `hilbench run`: a driver profile, or `--truck T --cycle PATH`, through the ECU.

`add_closed_loop_arguments` adds `--cycle` and `--out` by extension (.csv/.mf4) to the run verb;
`run_closed_loop(args)` runs, writes the recording, prints the summary and returns the exit status
(1 when an expectation fails or the state became non-finite).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from server.commands.kernels import compile_kernels, loop_workloads
from server.errors import UserInputError
from server.json_values import json_safe
from server.sim.ecu.boundary import ECU_KINDS, EcuSpec
from server.sim.scenarios.can_log import check_can_log_path
from server.sim.trucks.vecto import LOADINGS

MISSIONS = ("LongHaul", "RegionalDelivery", "UrbanDelivery")  # VECTO's truck missions with a cycle


def add_closed_loop_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cycle", help="a .vdri or .csv speed cycle for the driver to follow (with --truck)")
    parser.add_argument("--from-rest", action="store_true",
                        help="start a .vdri cycle whose first target speed is above zero at rest (by default "
                             "the truck starts rolling at that speed in a suitable gear, as VECTO does)")
    parser.add_argument("--mission", choices=MISSIONS,
                        help="declaration-mode VECTO job: the mission whose body and payload the truck gets "
                             "from the segment table (default: the cycle's, when it is one of VECTO's "
                             "missions for this vehicle, else the job's first)")
    parser.add_argument("--loading", choices=LOADINGS,
                        help="declaration-mode VECTO job: the mission's loading (default: reference)")
    add_ecu_arguments(parser)
    parser.add_argument("--can-log", metavar="PATH",
                        help="log the run's J1939 vehicle network to PATH (.asc, .blf, .trc, .csv, .log: "
                             "python-can's writers; .mf4: ASAM MDF4 bus logging), in simulated time")
    parser.add_argument("--vehicle-bus", metavar="INTERFACE:CHANNEL",
                        help="put the run's J1939 vehicle network on a live python-can bus as the rows come "
                             "(udp_multicast:GROUP[:PORT], socketcan:vcan0, ...): other nodes' requests "
                             "answered, a DM11 clears the DTCs; its figures in --json's vehicle_bus")
    parser.add_argument("--vsum", metavar="PATH",
                        help="write the trip summary as a VECTO .vsum row to PATH (appended when PATH "
                             "already has the same columns)")


def add_ecu_arguments(parser: argparse.ArgumentParser) -> None:
    """--ecu, --can-interface, --can-channel and --lockstep (hilbench run; hilbench serve's defaults)."""
    parser.add_argument("--ecu", choices=ECU_KINDS, default="builtin",
                        help="the FMR under test: builtin (compiled, in-process, default), process (the "
                             "bench's FMR in a process of its own: hilbench ecu fmr) or external (any FMR on "
                             "--can-interface)")
    parser.add_argument("--can-interface", help="python-can interface to the FMR (process: default "
                                                "udp_multicast; external: required)")
    parser.add_argument("--can-channel", help="its channel (process on udp_multicast: a fresh GROUP:PORT "
                                              "per run by default)")
    parser.add_argument("--lockstep", action="store_true",
                        help="a time frame per 10 ms task and the FMR's answer awaited: deterministic, "
                             "the builtin run bit for bit")


def run_closed_loop(args: argparse.Namespace) -> int:
    from server.sim.scenarios import profiles as dp
    from server.sim.scenarios.trip import vsum_appends, write_vsum

    if args.profile is None and args.cycle is None:
        raise UserInputError("run needs a PROFILE, or --truck and --cycle")
    if args.profile is not None and args.cycle is not None:
        raise UserInputError("run takes a PROFILE or --cycle, not both")
    if args.profile is not None:
        profile = dp.load_drive_profile(args.profile)
    else:
        profile = dp.cycle_profile(args.cycle)
    ecu = EcuSpec(args.ecu, args.can_interface, args.can_channel, args.lockstep)
    compile_kernels(loop_workloads(profile))
    truck, mission = truck_for_run(args.truck or profile.truck, profile, args.mission, args.loading)
    if args.vsum is not None:
        vsum_appends(args.vsum)  # a file with other columns is refused before the run
    if args.can_log is not None:
        check_can_log_path(Path(args.can_log))
    vehicle_bus = None if args.vehicle_bus is None else vehicle_bus_option(args.vehicle_bus)
    run = dp.run_drive_profile(profile, truck=truck, step_s=args.step,
                               compensate=not args.no_compensation, duration_s=args.duration,
                               keep_rows=False, out=args.out, from_rest=args.from_rest, ecu=ecu,
                               can_log=args.can_log, vehicle_bus=vehicle_bus)
    result = run.result
    final = result.final_values()
    trip = run.trip
    if args.vsum is not None:
        cycle = profile.cycle.source if profile.cycle is not None else str(profile.path)
        input_file = str(args.truck or profile.truck or run.truck.name)
        write_vsum(args.vsum, trip, job=run.truck.name, input_file=input_file, cycle=cycle,
                   status="Success" if result.success else f"Aborted: {result.message}")
    if args.json:
        summary = {
            "profile": str(profile.path),
            "truck": run.truck.name,
            "compensation": not args.no_compensation,
            **result.timing_summary(),
            "passed": run.passed,
            **({"mission": mission} if mission else {}),
            "start": run.start,
            "final": final,
            "trip": trip,
            "expectations": [json_safe(e) for e in run.expectations],
            "faults": [vars(e) for e in result.fault_events],
            "dtcs": [vars(d) for d in result.dtcs],
            "ecu": result.ecu,
            **({"vehicle_bus": run.vehicle_bus} if run.vehicle_bus is not None else {}),
        }
        json.dump(json_safe(summary), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"{result.simulated_time_s:g} s simulated in {result.wall_time_s:.3f} s "
              f"({result.real_time_factor:.1f}x real time); final vehicle_speed_kmh "
              f"{final['vehicle_speed_kmh']:.2f}, engine_speed_rpm {final['engine_speed_rpm']:.1f}")
        if not result.success:
            print(f"FAIL {result.message}")
        print(trip_line(trip))
        for e in run.expectations:
            print(f"{'PASS' if e['passed'] else 'FAIL'} {e['expectation']}: {e['value']} "
                  f"(allowed {e['min']}..{e['max']})")
    return 0 if run.passed else 1


def vehicle_bus_option(text: str) -> tuple[str, str]:
    """(interface, channel) of --vehicle-bus INTERFACE:CHANNEL (the channel may hold colons: GROUP:PORT)."""
    interface, _, channel = text.partition(":")
    if not interface or not channel:
        raise UserInputError(f"--vehicle-bus must be INTERFACE:CHANNEL (udp_multicast:239.255.0.1:43000, "
                             f"socketcan:vcan0), got {text!r}")
    return interface, channel


def trip_line(trip: dict) -> str:
    """The trip summary's headline figures on one line (per-km figures only when the truck moved)."""
    line = (f"trip {trip['distance_km']:.3f} km in {trip['time_s']:.1f} s, fuel {trip['fuel_g']:.0f} g, "
            f"engine work {trip['engine_positive_work_kwh']:.3f} kWh")
    if trip["fuel_g_per_km"] is None:
        return line
    return (f"{line}: {trip['average_speed_kmh']:.1f} km/h, {trip['fuel_l_per_100km']:.2f} l/100km, "
            f"CO2 {trip['co2_g_per_km']:.0f} g/km")


def truck_for_run(truck: str | None, profile, mission: str | None, loading: str | None):
    """The truck to run (a name or path, or a declaration-mode job loaded for its mission) and, for a
    declaration job, which mission and loading it got and why (for the JSON summary)."""
    from server.sim.trucks.vecto import declaration_mode, mission_for_run, truck_from_vecto

    is_job = truck is not None and truck.lower().endswith(".vecto")
    if not (is_job and declaration_mode(truck)):
        if mission is not None or loading is not None:
            raise UserInputError(f"--mission and --loading apply to a declaration-mode VECTO job, not to "
                                 f"{truck or 'the default truck'!r}")
        return truck, None
    cycle_name = profile.cycle.source if profile.cycle is not None else str(profile.path)
    choice = mission_for_run(truck, cycle_name, mission, loading)
    loaded = truck_from_vecto(truck, choice.mission, choice.loading)
    vehicle = loaded.vehicle
    return loaded, {"name": choice.mission, "loading": choice.loading, "chosen_by": choice.chosen_by,
                    "payload_kg": vehicle.payload_kg, "body_trailer_kg": vehicle.curb_mass_extra_kg,
                    "total_mass_kg": vehicle.total_mass_kg}


