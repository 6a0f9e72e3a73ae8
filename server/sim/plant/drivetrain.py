"""Drive chain parts (seeds/001 §3.4): clutch, gearbox and axle losses, two-mass shaft, retarder, brakes.

The chain is engine (J_e) -- friction clutch -- gearbox input (J_g, with the gearbox, retarder and axle
rigidly behind it) -- elastic shaft lumped at the wheels (k, c) -- wheels and vehicle. With the clutch
locked it is the source's two-mass oscillator; while it slips the gearbox input is a third body.
Gear and axle losses are drag torques at their input shafts from a loss map over (input speed, input
torque), resampled once onto a uniform grid so the kernel looks it up in constant time; a gear given by
an efficiency gets the exact map (1 - eta) |T|. Losses oppose rotation through a saturation over
`SLIP_SPEED_RAD_S` so they never feed energy in.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from server.sim.plant.engine import resample_scattered
from server.sim.trucks.params import Gear, LossMap, Truck

SLIP_SPEED_RAD_S = 0.1  # below this speed a drag torque fades linearly to zero
LOSS_GRID_POINTS = 33  # speed and torque points of a resampled loss map
EFFICIENCY_TORQUE_RANGE_NM = 1.0e6  # torque range of the (exact) grid of an efficiency-only gear

DP_CLUTCH_MAX_TORQUE_NM = 0
DP_GEARBOX_INERTIA_KG_M2 = 1
DP_SHIFT_TIME_S = 2
DP_SHAFT_STIFFNESS_NM_RAD = 3
DP_SHAFT_DAMPING_NMS_RAD = 4
DP_AXLE_RATIO = 5
DP_RETARDER_MAX_TORQUE_NM = 6
DP_RETARDER_FULL_SPEED_RAD_S = 7
DP_RETARDER_RATIO = 8
DP_GEARS = 9
# reciprocals the right-hand side multiplies by (computed once per truck rather than divided by per call)
DP_INV_GEARBOX_INERTIA = 10  # 1 / J_g
DP_INV_LOCKED_INERTIA = 11  # 1 / (J_e + J_g), engine and gearbox input turning together
DP_INV_RETARDER_FULL_SPEED = 12  # 1 / retarder full-torque speed
DP_SIZE = 13
INV_SLIP_SPEED = 1.0 / SLIP_SPEED_RAD_S

# columns of the gear table (one row per gear, row 0 neutral with zeros)
GEAR_RATIO = 0  # input speed / output speed
GEAR_INV_RATIO = 1  # 1 / ratio
GEAR_INV_TOTAL_RATIO = 2  # 1 / (ratio * axle ratio): wheel speed per gearbox input speed
GEAR_COLUMNS = 3


def drivetrain_params(truck: Truck) -> np.ndarray:
    """The drive chain's scalars for the kernels (indices DP_*)."""
    p = np.zeros(DP_SIZE)
    p[DP_CLUTCH_MAX_TORQUE_NM] = truck.clutch.max_torque_nm
    p[DP_GEARBOX_INERTIA_KG_M2] = truck.gearbox.input_inertia_kg_m2
    p[DP_SHIFT_TIME_S] = truck.gearbox.shift_time_s
    p[DP_SHAFT_STIFFNESS_NM_RAD] = truck.shaft.stiffness_nm_per_rad
    p[DP_SHAFT_DAMPING_NMS_RAD] = truck.shaft.damping_nm_s_per_rad
    p[DP_AXLE_RATIO] = truck.axle.ratio
    p[DP_RETARDER_MAX_TORQUE_NM] = truck.retarder.max_torque_nm
    p[DP_RETARDER_FULL_SPEED_RAD_S] = truck.retarder.full_torque_speed_rpm * math.pi / 30.0
    p[DP_RETARDER_RATIO] = truck.retarder.ratio
    p[DP_GEARS] = len(truck.gearbox.gears)
    p[DP_INV_GEARBOX_INERTIA] = 1.0 / truck.gearbox.input_inertia_kg_m2
    p[DP_INV_LOCKED_INERTIA] = 1.0 / (truck.engine.inertia_kg_m2 + truck.gearbox.input_inertia_kg_m2)
    p[DP_INV_RETARDER_FULL_SPEED] = 1.0 / p[DP_RETARDER_FULL_SPEED_RAD_S]
    return p


def gear_table(truck: Truck) -> np.ndarray:
    """Row 0 neutral (zeros), then gears 1..N: ratio and the reciprocals the kernels multiply by (columns
    GEAR_*), so the right-hand side divides by no ratio."""
    table = np.zeros((len(truck.gearbox.gears) + 1, GEAR_COLUMNS))
    for number, gear in enumerate(truck.gearbox.gears, start=1):
        table[number, GEAR_RATIO] = gear.ratio
        table[number, GEAR_INV_RATIO] = 1.0 / gear.ratio
        table[number, GEAR_INV_TOTAL_RATIO] = 1.0 / (gear.ratio * truck.axle.ratio)
    return table


@functools.lru_cache(maxsize=64)
def _grid_from_loss_map(loss_map: LossMap) -> tuple[np.ndarray, np.ndarray]:
    speed_rad_s = np.asarray(loss_map.input_speed_rpm) * math.pi / 30.0
    return resample_scattered(speed_rad_s, np.asarray(loss_map.input_torque_nm),
                              np.asarray(loss_map.torque_loss_nm), LOSS_GRID_POINTS)


def _grid_from_efficiency(efficiency: float) -> tuple[np.ndarray, np.ndarray]:
    torque = np.linspace(-EFFICIENCY_TORQUE_RANGE_NM, EFFICIENCY_TORQUE_RANGE_NM, LOSS_GRID_POINTS)
    speed = np.linspace(0.0, 1000.0, LOSS_GRID_POINTS)
    grid = np.tile((1.0 - efficiency) * np.abs(torque), (LOSS_GRID_POINTS, 1))
    axes = np.array([speed[0], speed[1] - speed[0], torque[0], torque[1] - torque[0]])
    return grid, axes


def loss_tables(truck: Truck) -> tuple[np.ndarray, np.ndarray]:
    """Loss grids (index 0 the axle, 1..N the gears) with their uniform axes (see engine.grid_lookup)."""
    parts: list[Gear] = [truck.axle, *truck.gearbox.gears]
    grids = np.zeros((len(parts), LOSS_GRID_POINTS, LOSS_GRID_POINTS))
    axes = np.zeros((len(parts), 4))
    for i, part in enumerate(parts):
        if part.loss_map is not None:
            grids[i], axes[i] = _grid_from_loss_map(part.loss_map)  # copied out of the cache
        else:
            grids[i], axes[i] = _grid_from_efficiency(part.efficiency)
    return grids, axes


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def saturation(speed_rad_s: float) -> float:
    """sign(speed), faded linearly to zero within +-SLIP_SPEED_RAD_S."""
    s = speed_rad_s * INV_SLIP_SPEED
    if s > 1.0:
        return 1.0
    if s < -1.0:
        return -1.0
    return s


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def loss_torque_nm(
    part: int, speed_rad_s: float, torque_nm: float, grids: np.ndarray, axes: np.ndarray
) -> float:
    """Loss of a part (0 axle, g gear) at |input speed| and input torque, Nm >= 0 (bilinear on the
    part's uniform grid, held at its edges)."""
    n = grids.shape[1]
    fi = (abs(speed_rad_s) - axes[part, 0]) / axes[part, 1]
    fj = (torque_nm - axes[part, 2]) / axes[part, 3]
    fi = min(max(fi, 0.0), n - 1.000001)
    fj = min(max(fj, 0.0), n - 1.000001)
    i = int(fi)
    j = int(fj)
    wi = fi - i
    wj = fj - j
    low = grids[part, i, j] + wj * (grids[part, i, j + 1] - grids[part, i, j])
    high = grids[part, i + 1, j] + wj * (grids[part, i + 1, j + 1] - grids[part, i + 1, j])
    return max(low + wi * (high - low), 0.0)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def input_loss_torque_nm(
    part: int, speed_rad_s: float, output_torque_nm: float, grids: np.ndarray, axes: np.ndarray
) -> float:
    """Loss of a part given the torque its output passes back (reflected to the input side): the maps
    are over input torque, so the input torque is estimated as output torque plus loss (one fixed-point
    pass; for an efficiency it gives T_in = T_out / eta to second order in 1 - eta)."""
    first = loss_torque_nm(part, speed_rad_s, output_torque_nm, grids, axes)
    drive = 1.0 if output_torque_nm >= 0.0 else -1.0
    return loss_torque_nm(part, speed_rad_s, output_torque_nm + drive * first, grids, axes)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def retarder_torque_nm(retarder: float, output_speed_rad_s: float, dp: np.ndarray) -> float:
    """Hydraulic retarder braking torque at the gearbox output, magnitude: quadratic in speed up to
    its maximum, times the retarder input 0..1."""
    ratio = output_speed_rad_s * dp[DP_INV_RETARDER_FULL_SPEED]
    return retarder * dp[DP_RETARDER_MAX_TORQUE_NM] * min(ratio * ratio, 1.0)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def clutch_capacity_nm(clutch: float, shifting: bool, dp: np.ndarray) -> float:
    """Torque the clutch can transmit: clutch input 0..1 times its maximum; open while the AMT shifts."""
    if shifting:
        return 0.0
    return clutch * dp[DP_CLUTCH_MAX_TORQUE_NM]
