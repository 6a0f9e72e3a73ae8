"""Driving resistances and the road (seeds/001 §3.4): rolling (load-dependent), climbing, air drag.

Rolling resistance follows VECTO: each axle's coefficient is RRC_ISO * (F_z / F_z,ISO)^(beta - 1) with
beta = 0.9 and F_z the load per tyre, weighted by the axle's weight share. Forces that oppose motion
(rolling, service brake) take their sign from the vehicle's motion mode (+1 forward, -1 backward), not
from the sign of the speed, so a truck at rest stays at rest (the mode logic lives in kernel.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from server.errors import UserInputError
from server.sim.plant.engine import interp1
from server.sim.trucks.params import Truck

ROLLING_LOAD_EXPONENT = 0.9  # VECTO's beta for the load dependence of the rolling resistance
GRADIENT_LIMIT_PCT = 100.0  # the road's steepest grade, up or down (45 deg): beyond any truck's climb

VP_MASS_KG = 0
VP_EQUIVALENT_MASS_KG = 1  # mass plus wheel inertias / r^2
VP_DYNAMIC_RADIUS_M = 2
VP_ROLLING_COEFFICIENT = 3
VP_DRAG_FACTOR_KG_M = 4  # 0.5 rho CdxA
VP_GRAVITY_M_S2 = 5
VP_BRAKE_MAX_FORCE_N = 6
VP_INV_DYNAMIC_RADIUS_PER_M = 7  # 1 / r, for the kernels to multiply by
VP_INV_EQUIVALENT_MASS_PER_KG = 8
VP_GRADIENT_OFFSET_PCT = 9  # added to the road's gradient everywhere (tuned at run time; 0 as built)
VP_HEAD_WIND_M_S = 10  # wind against the direction of travel (tuned at run time; 0 as built)
VP_SIZE = 11


def rolling_resistance_coefficient(truck: Truck) -> float:
    """The vehicle's weighted rolling resistance coefficient at its total mass (VECTO's formula)."""
    vehicle = truck.vehicle
    weight_n = vehicle.total_mass_kg * vehicle.gravity_m_s2
    total = 0.0
    for axle in vehicle.axles:
        tyres = 4 if axle.twin_tyres else 2
        load_per_tyre_n = axle.weight_share * weight_n / tyres
        if load_per_tyre_n <= 0.0:
            continue
        ratio = load_per_tyre_n / axle.reference_load_n
        load_factor = ratio ** (ROLLING_LOAD_EXPONENT - 1.0)
        total += axle.weight_share * axle.rolling_resistance_coefficient * load_factor
    return total


def vehicle_params(truck: Truck) -> np.ndarray:
    """The vehicle's scalars for the kernels (indices VP_*)."""
    vehicle = truck.vehicle
    p = np.zeros(VP_SIZE)
    radius = vehicle.dynamic_radius_m
    p[VP_MASS_KG] = vehicle.total_mass_kg
    p[VP_EQUIVALENT_MASS_KG] = vehicle.total_mass_kg + vehicle.wheel_inertia_kg_m2 / radius**2
    p[VP_DYNAMIC_RADIUS_M] = radius
    p[VP_ROLLING_COEFFICIENT] = rolling_resistance_coefficient(truck)
    p[VP_DRAG_FACTOR_KG_M] = 0.5 * vehicle.air_density_kg_m3 * vehicle.cdxa_m2
    p[VP_GRAVITY_M_S2] = vehicle.gravity_m_s2
    p[VP_BRAKE_MAX_FORCE_N] = vehicle.service_brake_max_force_n
    p[VP_INV_DYNAMIC_RADIUS_PER_M] = 1.0 / radius
    p[VP_INV_EQUIVALENT_MASS_PER_KG] = 1.0 / p[VP_EQUIVALENT_MASS_KG]
    return p


def road_arrays(points: list[tuple[float, float]] | None) -> tuple[np.ndarray, np.ndarray]:
    """Road gradient over distance as two arrays (distance_m increasing, gradient_pct), linear between
    points and held beyond the ends; a flat road when no points are given."""
    if not points:
        return np.array([0.0, 1.0]), np.array([0.0, 0.0])
    distance = np.array([p[0] for p in points], dtype=np.float64)
    gradient = np.array([p[1] for p in points], dtype=np.float64)
    if distance.size == 1:
        return np.array([distance[0], distance[0] + 1.0]), np.array([gradient[0], gradient[0]])
    if np.any(np.diff(distance) <= 0.0):
        raise UserInputError(f"road.distance_m must increase strictly, got {distance.tolist()}")
    if np.any(np.abs(gradient) > GRADIENT_LIMIT_PCT):
        limit = GRADIENT_LIMIT_PCT
        raise UserInputError(f"road.gradient_pct must be within [-{limit:g}, {limit:g}], "
                             f"got {gradient.tolist()}")
    return distance, gradient


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def road_gradient_pct(distance_m: float, road_distance_m: np.ndarray, road_gradient: np.ndarray) -> float:
    """Gradient at a distance, percent."""
    return interp1(distance_m, road_distance_m, road_gradient)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def slope_sin_cos(gradient_pct: float) -> tuple[float, float]:
    """sin and cos of the slope angle atan(gradient / 100)."""
    g = gradient_pct / 100.0
    root = math.sqrt(1.0 + g * g)
    return g / root, 1.0 / root


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def climbing_force_n(sin_slope: float, vp: np.ndarray) -> float:
    """m g sin(slope), N, positive uphill."""
    return vp[VP_MASS_KG] * vp[VP_GRAVITY_M_S2] * sin_slope


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def rolling_force_n(cos_slope: float, vp: np.ndarray) -> float:
    """Magnitude of the rolling resistance c_r m g cos(slope), N."""
    return vp[VP_ROLLING_COEFFICIENT] * vp[VP_MASS_KG] * vp[VP_GRAVITY_M_S2] * cos_slope


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def aero_force_n(speed_m_s: float, vp: np.ndarray) -> float:
    """0.5 rho CdxA a |a|, N, opposing the air speed a = v + head wind."""
    air_m_s = speed_m_s + vp[VP_HEAD_WIND_M_S]
    return vp[VP_DRAG_FACTOR_KG_M] * air_m_s * abs(air_m_s)


@njit(cache=True, nogil=True, _nrt=False, forceinline=True)
def brake_force_n(brake: float, vp: np.ndarray) -> float:
    """Magnitude of the service brake force for a brake input 0..1, N."""
    return brake * vp[VP_BRAKE_MAX_FORCE_N]
