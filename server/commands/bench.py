"""`hilbench bench [NAME]`: without a name the first source's Table 1 on this bench
(server.sim.reference.bench), as JSON or a table with the source's own figures beside ours; with a name one
of the benchmarks beside it (`service`: the live service under load, server.benchmarks.service; `viz`: the
viewers beside it, server.benchmarks.viz; `campaign`: campaign throughput on Dask, server.campaign.bench;
`compile`: what a cold numba cache costs, server.commands.bench_compile; `vecto`: VECTO's truck and cycles
against issue 16's targets, server.commands.bench_vecto; `ecu`: the ECU boundary, server.benchmarks.ecu)."""

from __future__ import annotations

import argparse
import json
import sys

from server.commands.args import float_in
from server.commands.kernels import compile_kernels
from server.commands.v6 import add_engine_argument
from server.errors import UserInputError

TABLE_SIGNALS = (
    ("engine_speed_rpm", "engine speed, rpm"),
    ("vehicle_speed_kmh", "vehicle speed, km/h"),
    ("engine_torque_nm", "cycle-mean torque, Nm"),
    ("charge_air_pressure_bar", "charge-air pressure, bar"),
    ("crank_angle_deg", "crank-angle phase, deg"),
    ("firing_tdc_s", "firing TDC time, s"),
)


def steps_us_list(text: str) -> list[int]:
    """`--steps-us 50,100,250`: whole microseconds, comma-separated (ranges checked by the bench)."""
    try:
        return [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be whole microseconds, comma-separated, got {text!r}"
                                         ) from None


def register(verbs: argparse._SubParsersAction) -> None:
    from server.sim.reference import bench

    parser = verbs.add_parser("bench", help="the first source's Table 1 on this bench: reference against "
                                            "fixed step with and without compensation; or a named benchmark")
    parser.add_argument("name", nargs="?", choices=sorted(NAMED),
                        help="a benchmark beside Table 1: service (the live service under load), viz (the "
                             "Rerun stream's cost, viewer latency, the viser scene's rate, Rerun's memory), "
                             "campaign (a 40-run campaign on one Dask worker and on two), compile (every "
                             "kernel from an empty cache in a fresh process, loaded again from it, and the "
                             "first run cold and warm), vecto (VECTO's truck and cycles against targets), "
                             "ecu (builtin against --against, process in lockstep, a free-running "
                             "process FMR over --realtime-s)")
    parser.add_argument("--json", action="store_true", help="print the measurements as JSON")
    parser.add_argument("--duration", type=float_in(0.0, bench.DURATION_MAX_S, lo_open=True),
                        default=bench.DURATION_S,
                        help=f"simulated seconds (default {bench.DURATION_S:g}, as the source's scenario)")
    parser.add_argument("--steps-us", type=steps_us_list,
                        default=list(bench.SWEEP_STEPS_US),
                        help="steps of the sweep in us, comma-separated, each dividing the 10 ms ECU "
                             "period (default 50,100,250,500,1000)")
    parser.add_argument("--realtime-s", type=float_in(5.0, 3600.0), default=60.0,
                        help="service: seconds of real time under the full client load; viz: of the run "
                             "whose timing and viewer latency it measures (default 60)")
    parser.add_argument("--soak-s", type=float_in(10.0, 36000.0), default=600.0,
                        help="service: seconds of real time of the memory soak (default 600)")
    parser.add_argument("--against", metavar="DIR",
                        help="ecu: another checkout (with its own .venv) whose builtin and lockstep speeds "
                             "to measure beside this one's, e.g. ../main")
    parser.add_argument("--cold", action="store_true",
                        help="service: also time serve-to-first-second with an empty kernel cache")
    parser.add_argument("--xcp-daq", choices=("with", "without", "both"), default="both",
                        help="service: real time with the XCP DAQ client beside the WebSocket and REST load, "
                             "without it, or both side by side, alternated twice (default both)")
    parser.add_argument("--only", choices=("first_second", "realtime", "fast", "long_run_memory", "soak"),
                        help="service: measure this part alone")
    add_engine_argument(parser)
    parser.set_defaults(func=run)


def run_service(args: argparse.Namespace) -> int:
    from server.benchmarks.service import run_service_bench

    summary = run_service_bench(args.realtime_s, args.soak_s, args.cold, args.xcp_daq, args.only)
    json.dump(summary, sys.stdout, indent=2 if args.json else None)
    sys.stdout.write("\n")
    return 0


def run_campaign(args: argparse.Namespace) -> int:
    from server.campaign.bench import run_campaign_bench_command

    return run_campaign_bench_command(args.json)


def run_compile(args: argparse.Namespace) -> int:
    from server.commands import bench_compile

    summary = bench_compile.measure(_progress(args) or (lambda text: None))
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(bench_compile.format_summary(summary))
    return 0


def _progress(args: argparse.Namespace):
    """`... what runs now` on stderr before each measured run, unless the output is JSON."""
    return None if args.json else (lambda text: print(f"... {text}", file=sys.stderr, flush=True))


def run_vecto(args: argparse.Namespace) -> int:
    from server.commands import bench_vecto

    return bench_vecto.run(args)


def run_viz(args: argparse.Namespace) -> int:
    from server.benchmarks.viz import run_viz_bench

    summary = run_viz_bench(args.realtime_s)
    json.dump(summary, sys.stdout, indent=2 if args.json else None)
    sys.stdout.write("\n")
    return 0


def run_ecu(args: argparse.Namespace) -> int:
    from server.benchmarks.ecu import run_ecu_bench

    compile_kernels(["closed loop"])
    duration = min(args.duration, 60.0)
    summary = run_ecu_bench(duration, args.realtime_s, args.against)
    json.dump(summary, sys.stdout, indent=2 if args.json else None)
    sys.stdout.write("\n")
    return 0


NAMED = {"service": run_service, "viz": run_viz, "campaign": run_campaign, "compile": run_compile,
         "vecto": run_vecto, "ecu": run_ecu}


def run(args: argparse.Namespace) -> int:
    from server.sim.reference import bench

    if args.engine == "v6":
        from server.commands import v6

        if args.steps_us != list(bench.SWEEP_STEPS_US):
            raise UserInputError("--steps-us applies to the truck's step sweep, not to "
                                 "hilbench bench --engine v6")
        return v6.bench(args)
    if args.name is not None:
        return NAMED[args.name](args)
    steps = bench.check_steps_us(args.steps_us)
    compile_kernels(["closed loop", "open loop", "reference"])
    summary = bench.run_bench(args.duration, steps, progress=_progress(args))
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_tables(summary, bench.source_table_1()))
    failed = [row["message"] for row in summary["rows"] if not row["success"]]
    for message in failed:
        print(f"hilbench bench: {message}", file=sys.stderr)
    return 1 if failed else 0


def format_tables(summary: dict, source: list[list[str]] | None) -> str:
    """Our Table 1, the source's beside it, then errors and the step sweep."""
    from server.sim.reference import bench

    lines = [
        f"{summary['scenario']}: {summary['sim_time_s']:g} s simulated, closed loop, step "
        f"{summary['step_us']} us (numba kernels loaded or compiled before timing: "
        f"{summary['compile_time_s']:.1f} s)",
        "",
        "this bench (one core each, one after the other)",
        f"{'configuration':<28}{'wall time s':>12}{'speed gain':>12}{'x real time':>13}{'peak MB':>10}",
    ]
    for row in summary["rows"]:
        lines.append(f"{row['configuration']:<28}{row['wall_time_s']:>12.2f}{row['speed_gain']:>12.1f}"
                     f"{row['realtime_factor']:>13.1f}{row['peak_memory_mb']:>10.0f}")
    lines += ["", *bench.source_table_lines(source)]
    by_name = {row["configuration"]: row for row in summary["rows"]}
    lines += ["", f"{'error against the reference':<28}{'compensated rms':>17}{'max':>11}"
                  f"{'uncompensated rms':>19}{'max':>11}"]
    for key, label in TABLE_SIGNALS:
        a = by_name["fixed_step_compensated"]["errors"][key]
        b = by_name["fixed_step_uncompensated"]["errors"][key]
        lines.append(f"{label:<28}{a['rms']:>17.3e}{a['max']:>11.3e}{b['rms']:>19.3e}{b['max']:>11.3e}")
    lines += ["", "step sweep: engine speed rms error, rpm (wall time, s)",
              f"{'step us':>8}{'compensated':>24}{'uncompensated':>24}"]
    for entry in summary["step_sweep"]:
        cells = [f"{entry[m]['engine_speed_rpm']['rms']:.3e} ({entry[m]['wall_time_s']:.2f})"
                 for m in ("compensated", "uncompensated")]
        lines.append(f"{entry['step_us']:>8}{cells[0]:>24}{cells[1]:>24}")
    return "\n".join(lines)
