"""What may change while the closed loop runs (seeds/000, "on-line parameter tuning"): the catalogue.

Each tunable parameter has a name with its unit, a range, a description and the place in the loop's
arrays it writes (the compiled kernels hold views of those arrays, so a change acts from the next
step on). Calibration of the ECU (idle set point, governor gains, speed limiter, smoke limit, cruise
gains), the truck (payload) and its surroundings (gradient offset, head wind), and the sensors' noise.
Parameters are not part of `ClosedLoop.snapshot()` (they are the model, not the state): whoever
restores a snapshot taken under other values puts those values back with `apply_values`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np

from server.errors import UserInputError
from server.sim.ecu import fmr as fm
from server.sim.loop import periods as pk
from server.sim.loop.closed_loop import ClosedLoop
from server.sim.plant import vehicle as vh

# the PLD's `Pld.scalars` slots (pld_task_kernel's order)
PLD_IDLE_RPM, PLD_GOVERNOR_KP, PLD_GOVERNOR_KI = 0, 1, 2
NOISE_COLUMN = 4  # AnalogSensors.params: noise standard deviation in volts


@dataclass(frozen=True)
class TunableParam:
    """One parameter of the catalogue: name (unit suffix), allowed range, what it is."""

    name: str
    group: str
    unit: str
    min: float
    max: float
    description: str


def _scalar(array: Callable[[ClosedLoop], np.ndarray], index: int):
    """Getter and setter of one slot of an array of the loop."""
    return (lambda loop: float(array(loop)[index]),
            lambda loop, value: array(loop).__setitem__(index, value))


def _set_speed_limit(loop: ClosedLoop, value: float) -> None:
    loop.fmr.scalars[fm.FS_SPEED_LIMIT_KMH] = value
    loop.constants[pk.C_SPEED_LIMIT_KMH] = value  # the recorded speed_limit_kmh column


def _set_payload(loop: ClosedLoop, value: float) -> None:
    """A new payload: the truck's masses in the plant's vehicle scalars and the driver's tables."""
    truck = loop.truck
    loop.truck = replace(truck, vehicle=replace(truck.vehicle, payload_kg=value))
    vp = loop.plant.tables.vp
    kept = vp[[vh.VP_GRADIENT_OFFSET_PCT, vh.VP_HEAD_WIND_M_S]].copy()
    vp[:] = vh.vehicle_params(loop.truck)
    vp[[vh.VP_GRADIENT_OFFSET_PCT, vh.VP_HEAD_WIND_M_S]] = kept
    loop.driver.set_truck(loop.truck)


def _smoke_air_fuel_ratio(loop: ClosedLoop) -> float:
    return float(loop.pld.params.smoke_air_fuel_ratio.min())


def _set_smoke_air_fuel_ratio(loop: ClosedLoop, value: float) -> None:
    """The smoke limit's air/fuel ratio curve over speed (the loop's own copy, which the kernels read)
    scaled so that its least value is `value`."""
    curve = loop.pld.params.smoke_air_fuel_ratio
    curve *= value / curve.min()


def _noise_factor(loop: ClosedLoop) -> float:
    built = loop.analog_noise_v
    now = loop.analog.params[:, NOISE_COLUMN]
    return float(now[np.argmax(built)] / built.max())


def _set_noise_factor(loop: ClosedLoop, value: float) -> None:
    loop.analog.params[:, NOISE_COLUMN] = loop.analog_noise_v * value


CATALOGUE: tuple[TunableParam, ...] = (
    TunableParam("idle_speed_rpm", "ecu", "rpm", 450.0, 900.0, "PLD idle governor set point"),
    TunableParam("governor_kp_nm_per_rpm", "ecu", "Nm/rpm", 0.0, 40.0, "PLD idle governor proportional gain"),
    TunableParam("governor_ki_nm_per_rpm_s", "ecu", "Nm/(rpm s)", 0.0, 80.0,
                 "PLD idle governor integral gain"),
    TunableParam("speed_limit_kmh", "ecu", "km/h", 30.0, 130.0, "FMR road speed limiter"),
    TunableParam("smoke_min_air_fuel_ratio", "ecu", "", 10.0, 40.0,
                 "PLD smoke limit: the least air/fuel ratio the quantity may reach (the calibrated "
                 "curve over speed scaled to it)"),
    TunableParam("cruise_kp_nm_per_kmh", "ecu", "Nm/(km/h)", 0.0, 5000.0,
                 "FMR cruise control proportional gain"),
    TunableParam("cruise_ki_nm_per_kmh_s", "ecu", "Nm/(km/h s)", 0.0, 2000.0,
                 "FMR cruise control integral gain"),
    TunableParam("payload_kg", "truck", "kg", 0.0, 40000.0,
                 "payload (the truck's mass is curb mass + payload)"),
    TunableParam("road_gradient_offset_pct", "road", "%", -15.0, 15.0,
                 "added to the road's gradient everywhere (positive uphill)"),
    TunableParam("head_wind_m_s", "road", "m/s", -20.0, 30.0,
                 "wind against the direction of travel (negative: tail wind)"),
    TunableParam("sensor_noise_factor", "sensors", "", 0.0, 20.0,
                 "every analog sensor's noise as a multiple of its specification (1: as specified)"),
)
BY_NAME = {p.name: p for p in CATALOGUE}

_ACCESS: dict[str, tuple[Callable[[ClosedLoop], float], Callable[[ClosedLoop, float], None]]] = {
    "idle_speed_rpm": _scalar(lambda loop: loop.pld.scalars, PLD_IDLE_RPM),
    "governor_kp_nm_per_rpm": _scalar(lambda loop: loop.pld.scalars, PLD_GOVERNOR_KP),
    "governor_ki_nm_per_rpm_s": _scalar(lambda loop: loop.pld.scalars, PLD_GOVERNOR_KI),
    "speed_limit_kmh": (lambda loop: float(loop.fmr.scalars[fm.FS_SPEED_LIMIT_KMH]), _set_speed_limit),
    "smoke_min_air_fuel_ratio": (_smoke_air_fuel_ratio, _set_smoke_air_fuel_ratio),
    "cruise_kp_nm_per_kmh": _scalar(lambda loop: loop.fmr.scalars, fm.FS_CRUISE_KP),
    "cruise_ki_nm_per_kmh_s": _scalar(lambda loop: loop.fmr.scalars, fm.FS_CRUISE_KI),
    "payload_kg": (lambda loop: float(loop.truck.vehicle.payload_kg), _set_payload),
    "road_gradient_offset_pct": _scalar(lambda loop: loop.plant.tables.vp, vh.VP_GRADIENT_OFFSET_PCT),
    "head_wind_m_s": _scalar(lambda loop: loop.plant.tables.vp, vh.VP_HEAD_WIND_M_S),
    "sensor_noise_factor": (_noise_factor, _set_noise_factor),
}


def check_value(name: str, value: object) -> float:
    """The value as a float within the parameter's range, or a UserInputError naming both."""
    param = BY_NAME.get(name)
    if param is None:
        raise UserInputError(f"unknown parameter {name!r}; parameters are {', '.join(BY_NAME)}")
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and param.min <= value <= param.max):
        raise UserInputError(f"{name} must be a number within [{param.min:g}, {param.max:g}] {param.unit}, "
                             f"got {value!r}".rstrip())
    return float(value)


def current_values(loop: ClosedLoop) -> dict[str, float]:
    """Every parameter's present value, in catalogue order."""
    return {p.name: _ACCESS[p.name][0](loop) for p in CATALOGUE}


def apply_values(loop: ClosedLoop, values: Mapping[str, object]) -> dict[str, float]:
    """Check every value first (nothing changes if one is bad), then set them; returns the values set."""
    checked = {name: check_value(name, value) for name, value in values.items()}
    for name, value in checked.items():
        _ACCESS[name][1](loop, value)
    return checked
