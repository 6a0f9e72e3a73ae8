"""What may change while the closed loop runs (seeds/000, "on-line parameter tuning"): the catalogue.

Each tunable parameter has a name with its unit, a range, a description and the place in the loop's
arrays it writes (the compiled kernels hold views of those arrays, so a change acts from the next
step on). Calibration of the ECU (idle set point, governor gains, speed limiter, smoke limit, cruise
gains), the truck (payload) and its surroundings (gradient offset, head wind), and the sensors' noise;
and the ECU's curves and maps (TABLES: the PLD's full-load, smoke-limit and PT1 curves, its torque and
start-of-injection maps, the FMR's pedal map), set whole, each value within the table's range.
Parameters are not part of `ClosedLoop.snapshot()` (they are the model, not the state): whoever
restores a snapshot taken under other values puts those values back with `apply_values`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Literal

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


@dataclass(frozen=True)
class TableAxis:
    """An axis of curves and maps (read-only: its points are the truck's); `points` reads them off a loop."""

    name: str
    unit: str
    description: str
    points: Callable[[ClosedLoop], np.ndarray]


@dataclass(frozen=True)
class TunableTable:
    """A curve (one axis) or map (two: rows along the first) of the ECU, set whole: every value within
    [min, max] and, where `rising` says so, rising along the first axis at every point of the second."""

    name: str
    group: str
    unit: str
    min: float
    max: float
    description: str
    axes: tuple[TableAxis, ...]
    array: Callable[[ClosedLoop], np.ndarray]  # the loop's own array, which the kernels read
    rising: Literal["", "strictly", "not falling"] = ""


_FULL_LOAD_SPEED = TableAxis("pld_full_load_speed_axis_rpm", "rpm",
                             "PLD full-load and smoke-limit curves: engine speed",
                             lambda loop: loop.pld.params.full_load_speed_rpm)
_QUANTITY = TableAxis("pld_quantity_axis_mg", "mg", "PLD maps: injection quantity per stroke",
                      lambda loop: loop.pld.params.quantity_axis_mg)
_PLD_SPEED = TableAxis("pld_speed_axis_rpm", "rpm", "PLD maps: engine speed",
                       lambda loop: loop.pld.params.speed_axis_rpm)
_PEDAL = TableAxis("fmr_pedal_axis", "", "FMR pedal map: accelerator pedal 0..1",
                   lambda loop: loop.fmr.params.pedal_axis)
_FMR_SPEED = TableAxis("fmr_speed_axis_rpm", "rpm", "FMR pedal map: engine speed",
                       lambda loop: loop.fmr.params.speed_axis_rpm)
AXES: tuple[TableAxis, ...] = (_FULL_LOAD_SPEED, _QUANTITY, _PLD_SPEED, _PEDAL, _FMR_SPEED)

TABLES: tuple[TunableTable, ...] = (
    TunableTable("pld_full_load_torque_nm", "ecu", "Nm", 0.0, 5000.0,
                 "PLD full-load torque over engine speed", (_FULL_LOAD_SPEED,),
                 lambda loop: loop.pld.params.full_load_torque_nm),
    TunableTable("pld_smoke_air_fuel_ratio", "ecu", "", 10.0, 120.0,
                 "PLD smoke limit: least air/fuel ratio over engine speed (smoke_min_air_fuel_ratio is its "
                 "least value and scales it)", (_FULL_LOAD_SPEED,),
                 lambda loop: loop.pld.params.smoke_air_fuel_ratio),
    TunableTable("pld_full_load_pt1_s", "ecu", "s", 0.0, 10.0,
                 "PLD transient full-load limit: PT1 time constant over engine speed (0: none)",
                 (_FULL_LOAD_SPEED,), lambda loop: loop.pld.params.full_load_pt1_s),
    TunableTable("pld_torque_map_nm", "ecu", "Nm", -5000.0, 10000.0,
                 "PLD torque map: engine torque over quantity and speed (rising strictly with quantity)",
                 (_QUANTITY, _PLD_SPEED), lambda loop: loop.pld.params.torque_map_nm, "strictly"),
    TunableTable("pld_soi_map_deg", "ecu", "deg", 0.0, 30.0,
                 "PLD start of injection before firing TDC over quantity and speed", (_QUANTITY, _PLD_SPEED),
                 lambda loop: loop.pld.params.soi_map_deg),
    TunableTable("fmr_pedal_map_nm", "ecu", "Nm", -5000.0, 5000.0,
                 "FMR torque demand over pedal and engine speed (not falling with pedal)",
                 (_PEDAL, _FMR_SPEED),
                 lambda loop: loop.fmr.params.pedal_map_nm, "not falling"),
)
TABLES_BY_NAME = {t.name: t for t in TABLES}
# what the vehicle unit FMR holds: a run with an FMR elsewhere (`ecu: process|external`) refuses them, since
# the bench's builtin FMR they would change is not the one running
FMR_OWNED = frozenset({"speed_limit_kmh", "cruise_kp_nm_per_kmh", "cruise_ki_nm_per_kmh_s",
                       "fmr_pedal_map_nm"})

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


def _index(shape: tuple[int, ...], flat: int) -> str:
    return "[" + ", ".join(str(int(i)) for i in np.unravel_index(flat, shape)) + "]"


def check_table(name: str, value: object, shape: tuple[int, ...]) -> list:
    """The table's values as nested lists of floats of `shape`, each within its range and rising as the
    table asks, or a UserInputError naming the table, the first bad point and what is allowed."""
    table = TABLES_BY_NAME[name]
    axes = ", ".join(a.name for a in table.axes)
    where = f"{name} ({' x '.join(str(n) for n in shape)} values over {axes})"
    array = np.array(value, dtype=np.float64) if _numbers(value, len(shape)) else None
    if array is None or array.shape != shape:
        got = f"shape {list(array.shape)}" if array is not None else str(value)[:80]
        raise UserInputError(f"{where} must be numbers of shape {list(shape)}, got {got}")
    bad = ~(np.isfinite(array) & (array >= table.min) & (array <= table.max))
    if bad.any():
        flat = int(np.flatnonzero(bad)[0])
        unit = f" {table.unit}" if table.unit else ""
        raise UserInputError(f"{where}: every value must be within [{table.min:g}, {table.max:g}]{unit}, "
                             f"got {float(array.flat[flat])!r} at {_index(shape, flat)}")
    if table.rising:
        steps = np.diff(array, axis=0)
        falls = steps <= 0 if table.rising == "strictly" else steps < 0
        if falls.any():
            i, j = (int(k) for k in np.argwhere(falls)[0])
            how = "rise strictly" if table.rising == "strictly" else "not fall"
            raise UserInputError(f"{where} must {how} along {table.axes[0].name}, got {array[i, j]:g} at "
                                 f"[{i}, {j}] and {array[i + 1, j]:g} at [{i + 1}, {j}]")
    return array.tolist()


def _numbers(value: object, depth: int) -> bool:
    """Whether `value` is lists nested `depth` deep of numbers (never booleans or strings)."""
    if depth == 0:
        return isinstance(value, int | float) and not isinstance(value, bool)
    return isinstance(value, list | tuple) and all(_numbers(v, depth - 1) for v in value)


def _check(loop: ClosedLoop, name: str, value: object) -> float | list:
    if name in FMR_OWNED and loop.remote is not None:
        raise UserInputError(f"{name} is the FMR's, and this run's FMR is a unit of its own (ecu "
                             f"{loop.ecu.kind}): tune it on that FMR; the bench's builtin FMR is not running")
    if name in TABLES_BY_NAME:
        return check_table(name, value, TABLES_BY_NAME[name].array(loop).shape)
    if name not in BY_NAME:
        raise UserInputError(f"unknown parameter {name!r}; parameters are {', '.join(BY_NAME)}; tables are "
                             f"{', '.join(TABLES_BY_NAME)}")
    return check_value(name, value)


def current_values(loop: ClosedLoop) -> dict[str, float | list]:
    """Every parameter's present value, in catalogue order, then every table's (nested lists of floats)."""
    values: dict[str, float | list] = {p.name: _ACCESS[p.name][0](loop) for p in CATALOGUE}
    return values | {t.name: t.array(loop).tolist() for t in TABLES}


def axis_points(loop: ClosedLoop) -> dict[str, list[float]]:
    """Every table axis's points (the truck's, read-only)."""
    return {a.name: a.points(loop).tolist() for a in AXES}


def apply_values(loop: ClosedLoop, values: Mapping[str, object]) -> dict[str, float | list]:
    """Check every value first (nothing changes if one is bad), then set them in their order (a table
    written into the loop's own array); returns the values set."""
    checked = {name: _check(loop, name, value) for name, value in values.items()}
    for name, value in checked.items():
        if name in TABLES_BY_NAME:
            TABLES_BY_NAME[name].array(loop)[...] = value
        else:
            _ACCESS[name][1](loop, value)
    return checked


def change_text(name: str, before: float | list, after: float | list) -> str:
    """What a change did, for the run's events: `old -> new`, or a table's changed points (`[i] old -> new`,
    the first few)."""
    if name not in TABLES_BY_NAME:
        return f"{before:g} -> {after:g}"
    old, new = np.array(before), np.array(after)
    changed = np.flatnonzero(old != new)
    parts = [f"{_index(old.shape, i)} {old.flat[i]:g} -> {new.flat[i]:g}" for i in changed[:4]]
    more = f" and {changed.size - 4} more" if changed.size > 4 else ""
    return ", ".join(parts) + more if parts else "no point changed"
