"""`--engine v6` of `hilbench run`, `reference`, `compare` and `bench`: the first source's V-6 spark-ignition
engine in closed loop (server.sim.si_engine) behind the truck's verbs. The positional PROFILE names one of
its scenarios (`run`'s default source_100s; `reference` and `compare` need one); the truck's own options
(--truck, --cycle, --ecu, --vehicle-bus, the named benchmarks' ...) are refused.

Why an `--engine` option and not a preset of `--truck`: the V-6 is not a truck (no drive chain, gearbox or
driver profiles), so it is not one more truck preset but another engine behind the same verbs, as the
issue's own `hilbench bench --engine v6` says; the truck stays the default."""

from __future__ import annotations

import argparse
import json
import sys

from server.commands.kernels import compile_kernels
from server.errors import UserInputError

ENGINES = ("truck", "v6")
V6_SCENARIOS = ("source_100s", "source_100s_open_loop", "throttle_steps", "idle_load_step", "o2_stuck_lean",
                "o2_slow", "maf_open", "vehicle_drive")
DEFAULT_SCENARIO = "source_100s"
V6_STEP_DEFAULT_S = 500e-6

# options of the truck's verbs that mean nothing for the V-6, with their defaults
TRUCK_ONLY = {"truck": None, "cycle": None, "from_rest": False, "mission": None, "loading": None,
              "can_log": None, "vsum": None, "ecu": "builtin", "can_interface": None, "can_channel": None,
              "lockstep": False, "vehicle_bus": None, "decimate": 1, "window": None, "name": None,
              "realtime_s": 60.0, "soak_s": 600.0, "against": None, "cold": False, "xcp_daq": "both",
              "only": None}
RRD_SIGNALS = ("engine_speed_rpm", "manifold_pressure_bar", "mean_torque_nm", "crank_torque_nm",
               "exhaust_afr", "fuel_trim", "spark_deg", "throttle_deg")


def add_engine_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--engine", choices=ENGINES, default="truck",
                        help="truck (default: the diesel truck) or v6 (the first source's V-6 spark-ignition "
                             "engine in closed loop; PROFILE is then one of its scenarios: "
                             + ", ".join(V6_SCENARIOS) + ")")


def _refuse_truck_options(args: argparse.Namespace, verb: str) -> None:
    for dest, default in TRUCK_ONLY.items():
        if hasattr(args, dest) and getattr(args, dest) != default:
            flag = dest if dest == "name" else "--" + dest.replace("_", "-")
            raise UserInputError(f"{flag} applies to the truck, not to hilbench {verb} --engine v6")


def _scenario(args: argparse.Namespace):
    from server.sim.si_engine.scenarios import load_scenario

    return load_scenario(args.profile or DEFAULT_SCENARIO)


def _step_s(args: argparse.Namespace) -> float:
    from server.sim.si_engine.loop import steps_per_task

    step = args.step if args.step is not None else V6_STEP_DEFAULT_S
    steps_per_task(step)
    return step


def _check_out(path: str | None) -> None:
    """--out checked before the run, so a bad path costs no simulation."""
    if path is None:
        return
    if not path.lower().endswith((".csv", ".mf4")):
        raise UserInputError(f"--out must name a .csv or .mf4 file, got {path!r}")
    from pathlib import Path

    from server.sim.scenarios.recording import check_recording_path

    check_recording_path(Path(path))


def _write_out(path: str | None, data, signals) -> None:
    if path is None:
        return
    from server.sim.scenarios.recording import write_recording

    write_recording(path, data[:, 0], {name: data[:, i] for i, name in enumerate(signals) if i > 0})


def _final(data, signals) -> dict[str, float]:
    return {name: float(data[-1, i]) for i, name in enumerate(signals)}


def _dtcs(data, signals) -> list[str]:
    from server.sim.si_engine.ecu import dtc_codes

    return dtc_codes(int(data[-1, signals.index("dtc_mask")]))


def run(args: argparse.Namespace) -> int:
    """hilbench run --engine v6 [SCENARIO]."""
    from server.sim.si_engine.loop import SIGNALS, run_fixed_step

    _refuse_truck_options(args, "run")
    _check_out(args.out)
    compile_kernels(["V-6"])
    scenario = _scenario(args)
    step = _step_s(args)
    run_ = run_fixed_step(scenario.inputs(args.duration), step, not args.no_compensation)
    _write_out(args.out, run_.data, SIGNALS)
    summary = {"engine": "v6", "scenario": scenario.name, "step_s": step, "compensation": run_.compensate,
               "simulated_time_s": run_.simulated_time_s, "wall_time_s": run_.wall_time_s,
               "real_time_factor": run_.real_time_factor, "dtcs": _dtcs(run_.data, SIGNALS),
               "final": _final(run_.data, SIGNALS)}
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif args.out is None:
        final = summary["final"]
        print(f"V-6 {scenario.name}: {run_.simulated_time_s:g} s simulated in {run_.wall_time_s:.3f} s "
              f"({run_.real_time_factor:.0f}x real time); final engine_speed_rpm "
              f"{final['engine_speed_rpm']:.1f}, exhaust_afr {final['exhaust_afr']:.2f}, DTCs "
              f"{', '.join(summary['dtcs']) or 'none'}")
    return 0


def reference(args: argparse.Namespace) -> int:
    """hilbench reference --engine v6 [SCENARIO]."""
    from server.sim.si_engine.loop import SIGNALS
    from server.sim.si_engine.reference import DEFAULT_RTOL, run_reference

    _refuse_truck_options(args, "reference")
    if args.step != V6_STEP_DEFAULT_S:
        raise UserInputError("--step: the V-6 reference records every 10 ms ECU task, at the solver's steps")
    _check_out(args.out)
    compile_kernels(["V-6"])
    scenario = _scenario(args)
    ref = run_reference(scenario.inputs(args.duration), args.rtol or DEFAULT_RTOL)
    _write_out(args.out, ref.data, SIGNALS)
    summary = {"engine": "v6", "scenario": scenario.name, "method": "DOP853", "rtol": ref.rtol,
               "simulated_time_s": ref.simulated_time_s, "wall_time_s": ref.wall_time_s,
               "real_time_factor": ref.real_time_factor, "rhs_calls": ref.rhs_calls, "segments": ref.segments,
               "success": ref.success, "message": ref.message, "final": _final(ref.data, SIGNALS)}
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif args.out is None:
        print(f"V-6 reference (DOP853, rtol {ref.rtol:g}) {scenario.name}: {ref.simulated_time_s:g} s "
              f"simulated in {ref.wall_time_s:.2f} s ({ref.real_time_factor:.3g}x real time), "
              f"{ref.rhs_calls} right-hand-side calls, {ref.segments} segments; final engine_speed_rpm "
              f"{summary['final']['engine_speed_rpm']:.3f}")
    if not ref.success:
        print(f"hilbench reference: {ref.message}", file=sys.stderr)
    return 0 if ref.success else 1


ERROR_ROWS = (("engine_speed_rpm", "engine speed, rpm"), ("manifold_pressure_bar", "manifold pressure, bar"),
              ("mean_torque_nm", "mean torque, Nm"), ("exhaust_afr", "exhaust AFR"),
              ("crank_angle_deg", "crank-angle phase, deg"))


def error_lines(rows: list[dict]) -> list[str]:
    """Errors against the reference of the compensated and uncompensated rows."""
    by_name = {row["configuration"]: row for row in rows}
    good = by_name["fixed_step_compensated"]["errors"]
    bad = by_name["fixed_step_uncompensated"]["errors"]
    if not good or not bad:
        return ["no errors against the reference: it did not finish"]
    lines = [f"{'error against the reference':<28}{'compensated rms':>17}{'max':>11}{'uncompensated rms':>19}"
             f"{'max':>11}"]
    for key, label in ERROR_ROWS:
        a, b = good[key], bad[key]
        lines.append(f"{label:<28}{a['rms']:>17.3e}{a['max']:>11.3e}{b['rms']:>19.3e}{b['max']:>11.3e}")
    walk = (good["crank_angle_deg"]["final"], bad["crank_angle_deg"]["final"])
    lines.append(f"crank phase at the end (reset walk): compensated {walk[0]:+.2f} deg, "
                 f"uncompensated {walk[1]:+.2f} deg")
    return lines


def compare(args: argparse.Namespace) -> int:
    """hilbench compare --engine v6 [SCENARIO]: reference, compensated and uncompensated, their errors."""
    from server.sim.si_engine.compare import compare_scenario
    from server.sim.si_engine.reference import DEFAULT_RTOL

    _refuse_truck_options(args, "compare")
    rrd = None
    if args.rrd is not None:
        from server.viz.rerun_file import rrd_output

        rrd = rrd_output(args.rrd)
    compile_kernels(["V-6"])
    scenario = _scenario(args)
    step = _step_s(args)
    runs = compare_scenario(scenario, step, args.duration, args.rtol or DEFAULT_RTOL)
    if rrd is not None:
        _write_rrd(rrd, runs)
    ref = runs.reference
    rows = [{"configuration": "reference_variable_step", "wall_time_s": ref.wall_time_s,
             "realtime_factor": ref.real_time_factor, "speed_gain": 1.0, "errors": {}}]
    for compensated, run_ in ((False, runs.uncompensated), (True, runs.compensated)):
        rows.append({"configuration": "fixed_step_compensated" if compensated else "fixed_step_uncompensated",
                     "wall_time_s": run_.wall_time_s, "realtime_factor": run_.real_time_factor,
                     "speed_gain": ref.wall_time_s / max(run_.wall_time_s, 1e-9),
                     "errors": runs.errors(compensated)})
    summary = {"engine": "v6", "scenario": scenario.name, "step_s": step, "sim_time_s": ref.simulated_time_s,
               "rows": rows}
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        lines = [f"V-6 {scenario.name}: {ref.simulated_time_s:g} s simulated at step {step * 1e6:g} us", "",
                 f"{'configuration':<28}{'wall time s':>12}{'x real time':>13}{'speed gain':>12}"]
        lines += [f"{row['configuration']:<28}{row['wall_time_s']:>12.3f}{row['realtime_factor']:>13.3g}"
                  f"{row['speed_gain']:>12.3g}" for row in rows]
        print("\n".join([*lines, "", *error_lines(rows)]))
    if not ref.success:
        print(f"hilbench compare: the reference stopped: {ref.message}", file=sys.stderr)
    return 0 if ref.success else 1


def _write_rrd(path, runs) -> None:
    """The reference and both fixed-step runs into one .rrd: a view per signal, /v6/<signal>/<run>."""
    from server.viz.rerun_file import seconds_to_ns, write_rrd

    time_ns = seconds_to_ns(runs.reference.column("time_s"))
    signals = {f"/v6/{name}/{which}": run.column(name) for name in RRD_SIGNALS
               for which, run in (("reference", runs.reference), ("compensated", runs.compensated),
                                  ("uncompensated", runs.uncompensated))}
    write_rrd(path, time_ns, signals, recording_id=f"compare-v6-{runs.scenario}",
              view_origins=[f"/v6/{name}" for name in RRD_SIGNALS])
    print(f"hilbench compare: wrote {path}", file=sys.stderr)


def bench(args: argparse.Namespace) -> int:
    """hilbench bench --engine v6: the source's Table 1 on its own system."""
    from server.sim.reference.bench import source_table_1
    from server.sim.si_engine.bench import run_bench

    _refuse_truck_options(args, "bench")
    compile_kernels(["V-6"])
    say = None if args.json else (lambda text: print(f"... {text}", file=sys.stderr, flush=True))
    summary = run_bench(args.duration, progress=say)
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_bench(summary, source_table_1()))
    failed = [row["message"] for row in summary["rows"] if not row["success"]]
    for message in failed:
        print(f"hilbench bench: {message}", file=sys.stderr)
    return 1 if failed else 0


def format_bench(summary: dict, source: list[list[str]] | None) -> str:
    """The V-6's Table 1, the source's beside it, then the errors."""
    from server.sim.reference.bench import source_table_lines

    lines = [f"V-6 {summary['scenario']}: {summary['sim_time_s']:g} s simulated, closed loop, step "
             f"{summary['step_us']} us (numba kernels loaded or compiled before timing: "
             f"{summary['compile_time_s']:.1f} s)", "",
             "this bench, on the V-6 (one core, one after the other)",
             f"{'configuration':<36}{'wall time s':>12}{'speed gain':>12}{'x real time':>13}"]
    for row in summary["rows"]:
        lines.append(f"{row['configuration']:<36}{row['wall_time_s']:>12.2f}{row['speed_gain']:>12.1f}"
                     f"{row['realtime_factor']:>13.1f}")
    lines += ["", *source_table_lines(source)]
    open_loop = summary["open_loop"]
    rows = [{"configuration": f"fixed_step_{kind}", "errors": open_loop[kind]}
            for kind in ("compensated", "uncompensated")]
    return "\n".join([*lines, "", *error_lines(summary["rows"]), "",
                      f"the same with the fuelling open loop ({open_loop['scenario']}: no oxygen-sensor "
                      "switching decisions), each against its own reference", *error_lines(rows), "",
                      "its step sweep: engine speed rms error, rpm; crank phase rms, deg (wall time, s)",
                      f"{'step us':>8}{'compensated':>36}{'uncompensated':>36}",
                      *(_sweep_line(entry) for entry in open_loop["step_sweep"])])


def _sweep_line(entry: dict) -> str:
    cells = [f"{entry[m]['engine_speed_rpm']['rms']:.3e} {entry[m]['crank_angle_deg']['rms']:.3e} "
             f"({entry[m]['wall_time_s']:.2f})" for m in ("compensated", "uncompensated")]
    return f"{entry['step_us']:>8}{cells[0]:>36}{cells[1]:>36}"
