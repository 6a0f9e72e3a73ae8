"""What a truck can climb: its full-load power balance on a constant grade, gear by gear.

For each gear the steady speed at full load is the highest speed at which the engine's full-load torque,
through the gear's and the axle's loss maps (and a retarder's drag), gives the wheel force the rolling,
air and grade resistance take; the best gear is the one with the highest such speed. The same loss maps
and resistance formulas as the plant's (`plant.drivetrain`, `plant.vehicle`), at steady state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from server.sim.plant import drivetrain as dt
from server.sim.plant import engine as en
from server.sim.plant import kernel as md
from server.sim.plant import vehicle as vh
from server.sim.trucks.params import Truck

SPEED_STEPS = 400  # engine speeds tried per gear, from the curve's last speed down to idle
BISECTIONS = 40


@dataclass(frozen=True)
class GearBalance:
    """One gear's steady full-load speed on the grade (0 where it cannot hold the truck)."""

    gear: int
    speed_kmh: float
    engine_speed_rpm: float


def wheel_force_n(truck: Truck, tables: md.PlantTables, gear: int, engine_speed_rpm: float) -> float:
    """Wheel force at full load in a gear at an engine speed, after the gear's and the axle's losses and
    the retarder's drag (steady state: no inertia)."""
    rad = math.pi / 30.0
    w_in = engine_speed_rpm * rad
    curves = truck.engine.curves
    torque = float(np.interp(engine_speed_rpm, curves.speed_rpm, curves.full_load_torque_nm))
    gear_ratio = tables.gear_ratio[gear, dt.GEAR_RATIO]
    torque -= dt.loss_torque_nm(gear, w_in, torque, tables.loss_grids, tables.loss_axes)
    w_out = w_in / gear_ratio
    out_torque = torque * gear_ratio
    retarder_ratio = tables.dp[dt.DP_RETARDER_RATIO]
    drag_nm = en.interp1(w_out * retarder_ratio, tables.retarder_loss_speed_rad_s,
                         tables.retarder_loss_torque_nm)
    out_torque -= drag_nm * retarder_ratio
    out_torque -= dt.loss_torque_nm(0, w_out, out_torque, tables.loss_grids, tables.loss_axes)
    return out_torque * tables.dp[dt.DP_AXLE_RATIO] / truck.vehicle.dynamic_radius_m


def resistance_n(truck: Truck, tables: md.PlantTables, speed_kmh: float, gradient_pct: float) -> float:
    """Rolling, climbing and air resistance at a speed on a grade, N (the plant's formulas)."""
    sin_slope, cos_slope = vh.slope_sin_cos(gradient_pct)
    vp = tables.vp
    return (vh.climbing_force_n(sin_slope, vp) + vh.rolling_force_n(cos_slope, vp)
            + vh.aero_force_n(speed_kmh / 3.6, vp))


def gear_speed_kmh(truck: Truck, gear: int, engine_speed_rpm: float) -> float:
    ratio = truck.gearbox.gears[gear - 1].ratio * truck.axle.ratio
    return engine_speed_rpm * math.pi / 30.0 / ratio * truck.vehicle.dynamic_radius_m * 3.6


def power_balance(truck: Truck, gradient_pct: float) -> list[GearBalance]:
    """Every gear's steady full-load speed on the grade (see the module docstring)."""
    tables = md.compile_truck(truck)
    curves = truck.engine.curves
    top_rpm, idle_rpm = curves.speed_rpm[-1], truck.engine.idle_speed_rpm

    def surplus(gear: int, rpm: float) -> float:
        return wheel_force_n(truck, tables, gear, rpm) - resistance_n(
            truck, tables, gear_speed_kmh(truck, gear, rpm), gradient_pct)

    balances = []
    for gear in range(1, len(truck.gearbox.gears) + 1):
        speeds = np.linspace(top_rpm, idle_rpm, SPEED_STEPS)
        found = [rpm for rpm in speeds if surplus(gear, rpm) >= 0.0]
        if not found:
            balances.append(GearBalance(gear, 0.0, 0.0))
            continue
        high = found[0]
        if high >= top_rpm:
            rpm = top_rpm  # the engine runs out of speed before the truck out of force
        else:
            low, up = high, high + (top_rpm - idle_rpm) / (SPEED_STEPS - 1)
            for _ in range(BISECTIONS):
                middle = 0.5 * (low + up)
                low, up = (middle, up) if surplus(gear, middle) >= 0.0 else (low, middle)
            rpm = low
        balances.append(GearBalance(gear, float(gear_speed_kmh(truck, gear, rpm)), float(rpm)))
    return balances


def best_gear(balances: list[GearBalance]) -> GearBalance:
    """The gear with the highest steady full-load speed."""
    return max(balances, key=lambda b: b.speed_kmh)
