"""Truck parameter sets: immutable, validated, one class per physical part (the model side of the bench).

A `Truck` holds everything the plant needs; `plant.kernel.compile_truck` turns it into flat numpy arrays
once. Curves and maps are tuples of floats so a truck is hashable and cannot change after validation.
Sign conventions follow VECTO: drag torque is negative, deceleration limits are negative. This module
reads no file: the presets and the VECTO import build their trucks from these types.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from server.errors import UserInputError

GRAVITY_M_S2 = 9.81  # VECTO's constant g
AIR_DENSITY_KG_M3 = 1.188  # VECTO's constant air density
AMBIENT_PRESSURE_BAR = 1.013  # standard atmosphere at sea level
DIESEL_LOWER_HEATING_VALUE_J_KG = 42.7e6  # EN 590 diesel, typical lower heating value


def _check_positive(owner: str, name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise UserInputError(f"{owner}.{name} must be a finite number > 0, got {value}")


def _check_range(owner: str, name: str, value: float, lo: float, hi: float) -> None:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise UserInputError(f"{owner}.{name} must be within [{lo:g}, {hi:g}], got {value}")


def _check_increasing(owner: str, name: str, values: tuple[float, ...], min_points: int = 2) -> None:
    if len(values) < min_points:
        raise UserInputError(f"{owner}.{name} needs at least {min_points} points, got {len(values)}")
    for i in range(1, len(values)):
        if not values[i] > values[i - 1]:
            raise UserInputError(
                f"{owner}.{name} must increase strictly: point {i} ({values[i]:g}) "
                f"follows {values[i - 1]:g}"
            )


def _check_same_length(owner: str, names: tuple[str, ...], *columns: tuple[float, ...]) -> None:
    lengths = {len(c) for c in columns}
    if len(lengths) != 1:
        sizes = ", ".join(f"{n}={len(c)}" for n, c in zip(names, columns, strict=True))
        raise UserInputError(f"{owner}: columns must have the same length, got {sizes}")
    for name, column in zip(names, columns, strict=True):
        for i, v in enumerate(column):
            if not math.isfinite(v):
                raise UserInputError(f"{owner}.{name}[{i}] must be finite, got {v}")


@dataclass(frozen=True)
class EngineCurves:
    """Full-load and drag (motoring) torque over engine speed, as in a VECTO .vfld file.

    The drag curve is the engine's whole friction and pumping torque when motored without fuel
    (negative, VECTO convention); the model uses -drag_torque_nm as the friction torque.
    """

    speed_rpm: tuple[float, ...]  # engine speed points, rpm, strictly increasing
    full_load_torque_nm: tuple[float, ...]  # highest mean crankshaft torque at each speed, Nm
    drag_torque_nm: tuple[float, ...]  # motoring torque at each speed, Nm, <= 0
    full_load_pt1_s: tuple[float, ...]  # VECTO <PT1>: time constant of full-load build-up, s

    def __post_init__(self) -> None:
        names = ("speed_rpm", "full_load_torque_nm", "drag_torque_nm", "full_load_pt1_s")
        _check_same_length("engine.curves", names, self.speed_rpm, self.full_load_torque_nm,
                           self.drag_torque_nm, self.full_load_pt1_s)
        _check_increasing("engine.curves", "speed_rpm", self.speed_rpm)
        for i, (full, drag) in enumerate(zip(self.full_load_torque_nm, self.drag_torque_nm, strict=True)):
            if drag > 0.0:
                raise UserInputError(f"engine.curves.drag_torque_nm[{i}] must be <= 0, got {drag:g}")
            if full < drag:
                raise UserInputError(
                    f"engine.curves.full_load_torque_nm[{i}] must be >= the drag torque {drag:g}, "
                    f"got {full:g}"
                )


@dataclass(frozen=True)
class FuelMap:
    """Fuel consumption at scattered (speed, torque) points, as in a VECTO .vmap file."""

    speed_rpm: tuple[float, ...]  # engine speed of each point, rpm
    torque_nm: tuple[float, ...]  # mean crankshaft torque of each point, Nm
    fuel_rate_gph: tuple[float, ...]  # fuel mass flow at that point, g/h, >= 0

    def __post_init__(self) -> None:
        names = ("speed_rpm", "torque_nm", "fuel_rate_gph")
        _check_same_length("engine.fuel_map", names, self.speed_rpm, self.torque_nm, self.fuel_rate_gph)
        if len(self.speed_rpm) < 3:
            raise UserInputError(f"engine.fuel_map needs at least 3 points, got {len(self.speed_rpm)}")
        for i, fuel in enumerate(self.fuel_rate_gph):
            if fuel < 0.0:
                raise UserInputError(f"engine.fuel_map.fuel_rate_gph[{i}] must be >= 0, got {fuel:g}")


@dataclass(frozen=True)
class Engine:
    """A reciprocating four-stroke diesel: crank geometry, combustion-torque shape, curves and maps.

    VECTO gives displacement, idle speed, inertia, curves and fuel map; the crank-gear values
    (cylinders, bore, stroke, conrod, compression ratio, oscillating mass) and the combustion
    shape (polytropic exponent, phi_max) come from the preset or documented defaults.
    """

    name: str
    cylinders: int  # number of cylinders, 1..16
    bore_m: float  # cylinder bore, m
    stroke_m: float  # piston stroke, m (crank radius = stroke / 2)
    conrod_m: float  # connecting-rod length between centres, m (> crank radius)
    compression_ratio: float  # (V_d + V_c) / V_c
    oscillating_mass_kg: float  # per cylinder: piston, rings, pin and the oscillating share of the rod, kg
    polytropic_exponent: float  # n of p * V^n = const in compression and expansion (about 1.35)
    phi_max_deg: float  # crank angle after firing TDC of the effective-torque maximum, deg (001 §3.2)
    firing_order: tuple[int, ...]  # cylinder numbers (1-based) in firing order, equal intervals 720/cylinders
    idle_speed_rpm: float  # idle speed, rpm
    inertia_kg_m2: float  # crankshaft, flywheel and clutch primary side, kg m^2
    curves: EngineCurves  # full-load and drag torque over speed
    fuel_map: FuelMap  # fuel consumption map
    indicated_efficiency: float  # eta_i of M_ind = eta_i * q * H_u / (4 pi) per cylinder (001 §3.2)
    fuel_lower_heating_value_j_kg: float = DIESEL_LOWER_HEATING_VALUE_J_KG  # H_u, J/kg
    engine_brake_speed_rpm: tuple[float, ...] = (0.0, 1.0)  # engine (exhaust/decompression) brake curve, rpm
    engine_brake_torque_nm: tuple[float, ...] = (0.0, 0.0)  # its braking torque magnitude, Nm, >= 0

    def __post_init__(self) -> None:
        owner = "engine"
        if not 1 <= self.cylinders <= 16:
            raise UserInputError(f"engine.cylinders must be within [1, 16], got {self.cylinders}")
        for name in ("bore_m", "stroke_m", "conrod_m", "oscillating_mass_kg", "idle_speed_rpm",
                     "inertia_kg_m2", "fuel_lower_heating_value_j_kg"):
            _check_positive(owner, name, getattr(self, name))
        if self.conrod_m <= self.stroke_m / 2.0:
            raise UserInputError(
                f"engine.conrod_m must exceed the crank radius {self.stroke_m / 2.0:g} m, "
                f"got {self.conrod_m:g}"
            )
        _check_range(owner, "compression_ratio", self.compression_ratio, 4.0, 30.0)
        _check_range(owner, "polytropic_exponent", self.polytropic_exponent, 1.0, 1.6)
        _check_range(owner, "phi_max_deg", self.phi_max_deg, 1.0, 90.0)
        _check_range(owner, "indicated_efficiency", self.indicated_efficiency, 0.05, 0.7)
        if sorted(self.firing_order) != list(range(1, self.cylinders + 1)):
            raise UserInputError(
                f"engine.firing_order must name each cylinder 1..{self.cylinders} once, "
                f"got {self.firing_order}"
            )
        _check_same_length(owner, ("engine_brake_speed_rpm", "engine_brake_torque_nm"),
                           self.engine_brake_speed_rpm, self.engine_brake_torque_nm)
        _check_increasing(owner, "engine_brake_speed_rpm", self.engine_brake_speed_rpm)
        for i, t in enumerate(self.engine_brake_torque_nm):
            if t < 0.0:
                raise UserInputError(f"engine.engine_brake_torque_nm[{i}] must be >= 0, got {t:g}")

    @property
    def displacement_l(self) -> float:
        """Swept volume of all cylinders, litres."""
        return self.cylinders * math.pi / 4.0 * self.bore_m**2 * self.stroke_m * 1000.0

    @property
    def firing_interval_deg(self) -> float:
        """Crank angle between two firings, deg (90 for a V8)."""
        return 720.0 / self.cylinders


@dataclass(frozen=True)
class LossMap:
    """Torque loss of a gear or axle over input speed and input torque, as in a VECTO .vtlm file."""

    input_speed_rpm: tuple[float, ...]  # input shaft speed of each point, rpm
    input_torque_nm: tuple[float, ...]  # input torque of each point, Nm (< 0: driven from the wheels)
    torque_loss_nm: tuple[float, ...]  # loss at the input side, Nm, >= 0

    def __post_init__(self) -> None:
        names = ("input_speed_rpm", "input_torque_nm", "torque_loss_nm")
        _check_same_length("loss_map", names, self.input_speed_rpm, self.input_torque_nm, self.torque_loss_nm)
        if len(self.input_speed_rpm) < 4:
            raise UserInputError(f"loss_map needs at least 4 points, got {len(self.input_speed_rpm)}")
        for i, loss in enumerate(self.torque_loss_nm):
            if loss < 0.0:
                raise UserInputError(f"loss_map.torque_loss_nm[{i}] must be >= 0, got {loss:g}")


@dataclass(frozen=True)
class Gear:
    """One gear (or the axle): ratio input/output speed, and its losses as a map or an efficiency."""

    ratio: float  # input speed / output speed, > 0
    efficiency: float = 1.0  # used when loss_map is None: loss = (1 - efficiency) * |input torque|
    loss_map: LossMap | None = None  # VECTO loss map, preferred over the efficiency when present

    def __post_init__(self) -> None:
        _check_positive("gear", "ratio", self.ratio)
        _check_range("gear", "efficiency", self.efficiency, 0.5, 1.0)


@dataclass(frozen=True)
class ShiftPolygon:
    """Shift lines over engine torque, as in a VECTO .vgbs file (used by the driver/ECU, not the plant)."""

    torque_nm: tuple[float, ...]  # engine torque points, Nm, strictly increasing
    downshift_speed_rpm: tuple[float, ...]  # shift down below this engine speed, rpm
    upshift_speed_rpm: tuple[float, ...]  # shift up above this engine speed, rpm

    def __post_init__(self) -> None:
        names = ("torque_nm", "downshift_speed_rpm", "upshift_speed_rpm")
        _check_same_length("gearbox.shift_polygon", names, self.torque_nm, self.downshift_speed_rpm,
                           self.upshift_speed_rpm)
        _check_increasing("gearbox.shift_polygon", "torque_nm", self.torque_nm)


@dataclass(frozen=True)
class Gearbox:
    """Step gearbox: gears 1..N, torque interrupted for `shift_time_s` at every shift; with the shift
    strategy's settings of a VECTO gearbox file (.vgbx; the defaults are VECTO's generic AMT's)."""

    gears: tuple[Gear, ...]  # gear 1 first; ratios strictly decreasing
    input_inertia_kg_m2: float  # clutch disc, input shaft and what turns with it, kg m^2
    shift_time_s: float  # torque interruption per shift, s (VECTO TracInt)
    shift_polygon: ShiftPolygon | None = None
    torque_reserve: float = 0.2  # share of full load an early upshift or a skip must leave spare (TqReserve)
    start_torque_reserve: float = 0.2  # the same for the start gear at start-off (StartTqReserve)
    start_speed_m_s: float = 2.0  # the start gear is chosen for this speed (StartSpeed)
    start_acceleration_m_s2: float = 0.6  # ... and this acceleration (StartAcc)
    min_shift_interval_s: float = 2.0  # least time between two shifts (ShiftTime)
    skip_gears: bool = True  # shifts may skip gears (SkipGears)
    early_upshift: bool = True  # upshift inside the polygon when the next gear has the reserve (EaryShiftUp)

    def __post_init__(self) -> None:
        if not 1 <= len(self.gears) <= 24:
            raise UserInputError(f"gearbox.gears must hold 1..24 gears, got {len(self.gears)}")
        for i in range(1, len(self.gears)):
            if not self.gears[i].ratio < self.gears[i - 1].ratio:
                raise UserInputError(
                    f"gearbox.gears ratios must decrease: gear {i + 1} ({self.gears[i].ratio:g}) "
                    f"follows {self.gears[i - 1].ratio:g}"
                )
        _check_positive("gearbox", "input_inertia_kg_m2", self.input_inertia_kg_m2)
        _check_range("gearbox", "shift_time_s", self.shift_time_s, 0.0, 10.0)
        _check_range("gearbox", "torque_reserve", self.torque_reserve, 0.0, 0.9)
        _check_range("gearbox", "start_torque_reserve", self.start_torque_reserve, 0.0, 0.9)
        _check_range("gearbox", "start_speed_m_s", self.start_speed_m_s, 0.1, 10.0)
        _check_range("gearbox", "start_acceleration_m_s2", self.start_acceleration_m_s2, 0.0, 5.0)
        _check_range("gearbox", "min_shift_interval_s", self.min_shift_interval_s, 0.0, 30.0)
        for name in ("skip_gears", "early_upshift"):
            if not isinstance(getattr(self, name), bool):
                raise UserInputError(f"gearbox.{name} must be true or false, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class Clutch:
    """Dry friction clutch between engine and gearbox; its torque capacity scales with the clutch input."""

    max_torque_nm: float  # transmissible torque when fully engaged, Nm

    def __post_init__(self) -> None:
        _check_positive("clutch", "max_torque_nm", self.max_torque_nm)


@dataclass(frozen=True)
class DriveShaft:
    """The elasticity of the two-mass oscillator, lumped at the wheels (propshaft, axle, half-shafts)."""

    stiffness_nm_per_rad: float  # torsional stiffness at the wheel side, Nm/rad
    damping_nm_s_per_rad: float  # viscous damping at the wheel side, Nm s/rad

    def __post_init__(self) -> None:
        _check_positive("shaft", "stiffness_nm_per_rad", self.stiffness_nm_per_rad)
        if not (math.isfinite(self.damping_nm_s_per_rad) and self.damping_nm_s_per_rad >= 0.0):
            raise UserInputError(f"shaft.damping_nm_s_per_rad must be >= 0, got {self.damping_nm_s_per_rad}")


def shaft_from_natural_frequency(
    frequency_hz: float, relaxation_time_s: float, engine_side_inertia_kg_m2: float,
    vehicle_side_inertia_kg_m2: float,
) -> DriveShaft:
    """Stiffness and damping giving a two-mass oscillator the dominant natural frequency and the
    relaxation (amplitude decay) time asked for (001 §3.4); inertias at the wheel side.

    J = J1 J2 / (J1 + J2); k = J (2 pi f)^2; the amplitude decays as exp(-t c / (2 J)), so c = 2 J / tau.
    """
    _check_positive("shaft", "frequency_hz", frequency_hz)
    _check_positive("shaft", "relaxation_time_s", relaxation_time_s)
    _check_positive("shaft", "engine_side_inertia_kg_m2", engine_side_inertia_kg_m2)
    _check_positive("shaft", "vehicle_side_inertia_kg_m2", vehicle_side_inertia_kg_m2)
    reduced = engine_side_inertia_kg_m2 * vehicle_side_inertia_kg_m2 / (
        engine_side_inertia_kg_m2 + vehicle_side_inertia_kg_m2
    )
    return DriveShaft(reduced * (2.0 * math.pi * frequency_hz) ** 2, 2.0 * reduced / relaxation_time_s)


@dataclass(frozen=True)
class Retarder:
    """Hydraulic retarder on the gearbox output: braking torque min(T_max, T_max (n/n_full)^2) times
    the retarder input, plus its drag loss when idle (VECTO .vrlm, over retarder speed)."""

    max_torque_nm: float = 0.0  # highest braking torque at the gearbox output, Nm (0: no retarder)
    full_torque_speed_rpm: float = 1000.0  # gearbox-output speed from which max_torque_nm is available, rpm
    ratio: float = 1.0  # retarder speed / gearbox output speed (VECTO "Ratio")
    loss_speed_rpm: tuple[float, ...] = (0.0, 1.0)  # retarder speed points of the drag loss, rpm
    loss_torque_nm: tuple[float, ...] = (0.0, 0.0)  # drag loss at the retarder, Nm, >= 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_torque_nm) and self.max_torque_nm >= 0.0):
            raise UserInputError(f"retarder.max_torque_nm must be >= 0, got {self.max_torque_nm}")
        _check_positive("retarder", "full_torque_speed_rpm", self.full_torque_speed_rpm)
        _check_positive("retarder", "ratio", self.ratio)
        _check_same_length("retarder", ("loss_speed_rpm", "loss_torque_nm"), self.loss_speed_rpm,
                           self.loss_torque_nm)
        _check_increasing("retarder", "loss_speed_rpm", self.loss_speed_rpm)
        for i, t in enumerate(self.loss_torque_nm):
            if t < 0.0:
                raise UserInputError(f"retarder.loss_torque_nm[{i}] must be >= 0, got {t:g}")


@dataclass(frozen=True)
class WheelAxle:
    """One axle of the vehicle as VECTO describes it (.vveh AxleConfig.Axles)."""

    inertia_kg_m2: float  # rotating inertia of the axle's wheels, kg m^2
    weight_share: float  # share of the vehicle weight on this axle, 0..1
    rolling_resistance_coefficient: float  # RRC at the ISO reference load (VECTO RRCISO), -
    reference_load_n: float  # ISO reference load per tyre (VECTO FzISO), N
    twin_tyres: bool = False  # four tyres on the axle instead of two

    def __post_init__(self) -> None:
        _check_positive("axle", "inertia_kg_m2", self.inertia_kg_m2)
        _check_range("axle", "weight_share", self.weight_share, 0.0, 1.0)
        _check_range("axle", "rolling_resistance_coefficient", self.rolling_resistance_coefficient, 0.0, 0.05)
        _check_positive("axle", "reference_load_n", self.reference_load_n)


@dataclass(frozen=True)
class Vehicle:
    """Masses, air drag, wheel radius, axles and the service brake."""

    curb_mass_kg: float  # tractor kerb mass (VECTO CurbWeight), kg
    curb_mass_extra_kg: float  # trailer or body (VECTO CurbWeightExtra), kg
    payload_kg: float  # loading (VECTO Loading), kg
    cdxa_m2: float  # drag coefficient times frontal area (VECTO CdA), m^2
    dynamic_radius_m: float  # dynamic tyre radius of the driven wheels (VECTO rdyn / 1000), m
    axles: tuple[WheelAxle, ...]  # all axles; weight shares sum to 1
    service_brake_max_force_n: float  # brake force at the wheels at full brake input, N
    air_density_kg_m3: float = AIR_DENSITY_KG_M3
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        _check_positive("vehicle", "curb_mass_kg", self.curb_mass_kg)
        for name in ("curb_mass_extra_kg", "payload_kg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise UserInputError(f"vehicle.{name} must be a finite number >= 0, got {value}")
        for name in ("cdxa_m2", "dynamic_radius_m", "service_brake_max_force_n", "air_density_kg_m3",
                     "gravity_m_s2"):
            _check_positive("vehicle", name, getattr(self, name))
        if not self.axles:
            raise UserInputError("vehicle.axles must hold at least one axle")
        share = sum(a.weight_share for a in self.axles)
        if abs(share - 1.0) > 1e-3:
            raise UserInputError(f"vehicle.axles weight_share must sum to 1 (within 0.001), got {share:.6f}")

    @property
    def total_mass_kg(self) -> float:
        """Mass moved: kerb, trailer and payload, kg."""
        return self.curb_mass_kg + self.curb_mass_extra_kg + self.payload_kg

    @property
    def wheel_inertia_kg_m2(self) -> float:
        """All wheels' rotating inertia, kg m^2."""
        return sum(a.inertia_kg_m2 for a in self.axles)


@dataclass(frozen=True)
class AccelerationLimits:
    """Driver acceleration limits over vehicle speed, as in a VECTO .vacc file (for the driver model)."""

    speed_kmh: tuple[float, ...]  # vehicle speed points, km/h, strictly increasing
    max_accel_m_s2: tuple[float, ...]  # highest acceleration, m/s^2, > 0
    max_decel_m_s2: tuple[float, ...]  # strongest deceleration, m/s^2, < 0 (VECTO convention)

    def __post_init__(self) -> None:
        names = ("speed_kmh", "max_accel_m_s2", "max_decel_m_s2")
        _check_same_length("acceleration_limits", names, self.speed_kmh, self.max_accel_m_s2,
                           self.max_decel_m_s2)
        _check_increasing("acceleration_limits", "speed_kmh", self.speed_kmh)


@dataclass(frozen=True)
class Truck:
    """A complete truck: engine, clutch, gearbox, final drive, shaft, retarder, vehicle, driver limits."""

    name: str
    engine: Engine
    clutch: Clutch
    gearbox: Gearbox
    axle: Gear  # final drive (differential): ratio and loss
    shaft: DriveShaft
    retarder: Retarder
    vehicle: Vehicle
    acceleration_limits: AccelerationLimits
    source: str = field(default="", compare=False)  # where the values come from (preset text or job path)
