"""`hilbench truck show NAME|PATH.vecto [--json]`: a truck's main parameters, to check an import."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from server.errors import UserInputError
from server.sim.scenarios.full_load import BUILD_UP_TOLERANCE, TORQUE_TOLERANCE
from server.sim.trucks.params import Truck
from server.sim.trucks.presets import load_truck
from server.sim.trucks.vecto import LOADINGS, truck_from_vecto


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("truck", help="inspect truck parameter sets (presets and VECTO jobs)")
    actions = parser.add_subparsers(dest="truck_action", metavar="ACTION", parser_class=type(parser))
    actions.required = True
    show = actions.add_parser("show", help="print a truck's main parameters")
    show.add_argument("truck", metavar="NAME|PATH.vecto", help="a preset name or a VECTO job file")
    show.add_argument("--mission", help="declaration-mode VECTO job: the mission (default: the job's first)")
    show.add_argument("--loading", choices=LOADINGS,
                      help="declaration-mode VECTO job: the mission's loading (default: reference)")
    show.add_argument("--full-load-check", action="store_true",
                      help="run the engine on a dynamometer in the closed loop at every speed of its "
                           "full-load curve: the curve's torque, the settled torque at full pedal and the "
                           "build-up time against the curve's PT1 constant, and where they differ")
    show.add_argument("--json", action="store_true", help="print the parameters as one JSON object")
    show.set_defaults(func=run_show)


def truck_summary(truck: Truck) -> dict[str, Any]:
    """The main parameters with units in their names, as `truck show` prints them."""
    engine, curves, vehicle, gearbox = truck.engine, truck.engine.curves, truck.vehicle, truck.gearbox
    peak_torque_nm = max(curves.full_load_torque_nm)
    power_kw = [t * n * math.pi / 30.0 / 1000.0 for n, t in zip(curves.speed_rpm, curves.full_load_torque_nm,
                                                                 strict=True)]
    peak_power_index = max(range(len(power_kw)), key=power_kw.__getitem__)
    at_peak_torque = [n for n, t in zip(curves.speed_rpm, curves.full_load_torque_nm, strict=True)
                      if t == peak_torque_nm]
    return {
        "name": truck.name,
        "source": truck.source,
        "engine": {
            "name": engine.name,
            "cylinders": engine.cylinders,
            "displacement_l": engine.displacement_l,
            "bore_mm": engine.bore_m * 1000.0,
            "stroke_mm": engine.stroke_m * 1000.0,
            "conrod_mm": engine.conrod_m * 1000.0,
            "compression_ratio": engine.compression_ratio,
            "firing_order": list(engine.firing_order),
            "idle_speed_rpm": engine.idle_speed_rpm,
            "inertia_kg_m2": engine.inertia_kg_m2,
            "indicated_efficiency": engine.indicated_efficiency,
            "peak_torque_nm": peak_torque_nm,
            "peak_torque_speed_rpm": [min(at_peak_torque), max(at_peak_torque)],
            "peak_power_kw": power_kw[peak_power_index],
            "peak_power_speed_rpm": curves.speed_rpm[peak_power_index],
            "curve_speed_rpm": list(curves.speed_rpm),
            "full_load_torque_nm": list(curves.full_load_torque_nm),
            "drag_torque_nm": list(curves.drag_torque_nm),
            "fuel_map_points": len(engine.fuel_map.speed_rpm),
        },
        "clutch_max_torque_nm": truck.clutch.max_torque_nm,
        "gearbox": {
            "ratios": [gear.ratio for gear in gearbox.gears],
            "losses": [_loss_text(gear) for gear in gearbox.gears],
            "shift_time_s": gearbox.shift_time_s,
            "input_inertia_kg_m2": gearbox.input_inertia_kg_m2,
            "shift_polygon": gearbox.shift_polygon is not None,
        },
        "axle": {"ratio": truck.axle.ratio, "losses": _loss_text(truck.axle)},
        "vehicle": {
            "total_mass_kg": vehicle.total_mass_kg,
            "curb_mass_kg": vehicle.curb_mass_kg,
            "curb_mass_extra_kg": vehicle.curb_mass_extra_kg,
            "payload_kg": vehicle.payload_kg,
            "cdxa_m2": vehicle.cdxa_m2,
            "dynamic_radius_m": vehicle.dynamic_radius_m,
            "wheel_inertia_kg_m2": vehicle.wheel_inertia_kg_m2,
            "axles": [
                {
                    "weight_share": axle.weight_share,
                    "rolling_resistance_coefficient": axle.rolling_resistance_coefficient,
                    "reference_load_n": axle.reference_load_n,
                    "twin_tyres": axle.twin_tyres,
                    "inertia_kg_m2": axle.inertia_kg_m2,
                }
                for axle in vehicle.axles
            ],
            "service_brake_max_force_n": vehicle.service_brake_max_force_n,
        },
        "retarder_max_torque_nm": truck.retarder.max_torque_nm,
        "acceleration_limits": {
            "speed_kmh": list(truck.acceleration_limits.speed_kmh),
            "max_accel_m_s2": list(truck.acceleration_limits.max_accel_m_s2),
            "max_decel_m_s2": list(truck.acceleration_limits.max_decel_m_s2),
        },
    }


def _loss_text(gear: Any) -> str:
    if gear.loss_map is not None:
        return f"loss map, {len(gear.loss_map.input_speed_rpm)} points"
    return f"efficiency {gear.efficiency:g}"


def _numbers(values: list[float], digits: int = 4) -> str:
    return " ".join(f"{value:.{digits}g}" for value in values)


def summary_text(summary: dict[str, Any]) -> str:
    """The summary as aligned lines for a terminal."""
    engine, gearbox, vehicle = summary["engine"], summary["gearbox"], summary["vehicle"]
    low, high = engine["peak_torque_speed_rpm"]
    lines = [
        f"truck        {summary['name']}",
        f"source       {summary['source']}",
        f"engine       {engine['name']}",
        f"  geometry   {engine['cylinders']} cylinders, {engine['displacement_l']:.2f} l, "
        f"bore {engine['bore_mm']:.1f} mm, stroke {engine['stroke_mm']:.1f} mm, "
        f"conrod {engine['conrod_mm']:.1f} mm, compression {engine['compression_ratio']:g}",
        f"  firing     {'-'.join(str(c) for c in engine['firing_order'])}",
        f"  idle       {engine['idle_speed_rpm']:g} rpm, inertia {engine['inertia_kg_m2']:g} kg m2, "
        f"eta_i {engine['indicated_efficiency']:.3f}",
        f"  full load  {engine['peak_torque_nm']:g} Nm at {low:g}-{high:g} rpm, "
        f"{engine['peak_power_kw']:.1f} kW at {engine['peak_power_speed_rpm']:g} rpm",
        f"  speed rpm  {_numbers(engine['curve_speed_rpm'])}",
        f"  full Nm    {_numbers(engine['full_load_torque_nm'])}",
        f"  drag Nm    {_numbers(engine['drag_torque_nm'])}",
        f"  fuel map   {engine['fuel_map_points']} points",
        f"clutch       {summary['clutch_max_torque_nm']:g} Nm",
        f"gearbox      {len(gearbox['ratios'])} gears: {_numbers(gearbox['ratios'])}",
        f"  losses     {', '.join(sorted(set(gearbox['losses'])))}",
        f"  shifts     {gearbox['shift_time_s']:g} s interruption, "
        f"input inertia {gearbox['input_inertia_kg_m2']:g} kg m2, "
        f"shift polygon {'yes' if gearbox['shift_polygon'] else 'no'}",
        f"axle         ratio {summary['axle']['ratio']:g}, {summary['axle']['losses']}",
        f"vehicle      {vehicle['total_mass_kg']:g} kg = curb {vehicle['curb_mass_kg']:g} + trailer/body "
        f"{vehicle['curb_mass_extra_kg']:g} + payload {vehicle['payload_kg']:g}",
        f"  resistance CdxA {vehicle['cdxa_m2']:g} m2, "
        f"dynamic radius {vehicle['dynamic_radius_m'] * 1000:.2f} mm, "
        f"wheel inertia {vehicle['wheel_inertia_kg_m2']:.1f} kg m2",
    ]
    for number, axle in enumerate(vehicle["axles"], start=1):
        lines.append(
            f"  axle {number}     share {axle['weight_share']:.4f}, "
            f"RRC {axle['rolling_resistance_coefficient']:g} at {axle['reference_load_n']:g} N, "
            f"{'twin' if axle['twin_tyres'] else 'single'} tyres, "
            f"inertia {axle['inertia_kg_m2']:g} kg m2"
        )
    limits = summary["acceleration_limits"]
    lines += [
        f"  brake      {vehicle['service_brake_max_force_n']:g} N",
        f"retarder     {summary['retarder_max_torque_nm']:g} Nm",
        f"driver       speed km/h {_numbers(limits['speed_kmh'])}; "
        f"accel m/s2 {_numbers(limits['max_accel_m_s2'])}; decel m/s2 {_numbers(limits['max_decel_m_s2'])}",
    ]
    return "\n".join(lines)


def full_load_text(points: list[dict]) -> str:
    """The dynamometer check as aligned lines: one per speed, then where the engine differs."""
    lines = ["full load on the dynamometer (settled: full pedal until the boost settles; build-up: drag to "
             "63.2 % of full load)",
             f"{'speed rpm':>10}{'curve Nm':>10}{'settled Nm':>12}{'error %':>9}{'build-up s':>12}"
             f"{'PT1 s':>8}  verdict"]
    for p in points:
        faults = [name for name, ok in (("torque", p["torque_ok"]), ("build-up", p["build_up_ok"])) if not ok]
        verdict = "differs: " + ", ".join(faults) if faults else "ok"
        lines.append(f"{p['speed_rpm']:>10.0f}{p['curve_torque_nm']:>10.0f}{p['settled_torque_nm']:>12.1f}"
                     f"{100.0 * p['torque_error']:>9.2f}{p['build_up_s']:>12.3f}{p['pt1_s']:>8.2f}"
                     f"  {verdict}")
    failed = [p for p in points if not (p["torque_ok"] and p["build_up_ok"])]
    lines.append(f"{len(points) - len(failed)} of {len(points)} speeds within {TORQUE_TOLERANCE:.0%} of the "
                 f"curve's torque and {BUILD_UP_TOLERANCE:.0%} of its PT1 constant")
    return "\n".join(lines)


def run_show(args: argparse.Namespace) -> int:
    if args.mission is None and args.loading is None:
        truck = load_truck(args.truck)
    elif args.truck.lower().endswith(".vecto"):
        truck = truck_from_vecto(args.truck, mission=args.mission, loading=args.loading)
    else:
        raise UserInputError(f"--mission and --loading apply to a declaration-mode VECTO job, not to "
                             f"{args.truck!r}")
    summary = truck_summary(truck)
    points = None
    if args.full_load_check:
        from server.sim.scenarios.full_load import full_load_check

        points = [p.as_dict() for p in full_load_check(truck)]
        summary["full_load_check"] = points
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(summary_text(summary))
        if points is not None:
            print()
            print(full_load_text(points))
    return 0
