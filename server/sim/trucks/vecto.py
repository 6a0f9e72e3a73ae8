"""VECTO job import: a .vecto job and the files it names, read as VECTO simulates them, as a bench truck.

`read_job` reads the job. Engineering mode takes every value from the files. Declaration mode
(`SavedInDeclMode`) takes the trailer/body mass, the payload, the axle load shares, the trailer
axles, the wheel inertias and the acceleration limits from VECTO's declaration tables for the
vehicle's class and the chosen mission (default: the job's first) and loading (empty, reference or
full: none, the table's reference payload, or what the gross vehicle mass rating leaves after curb and
body), as VECTO does; the tables are looked up in `declaration_tables/` beside the job's folder, then
in `server.paths.vecto_dir()`. `mission_for_run` picks the mission a cycle is named after.
The gearbox's shift rules (torque reserve, start-off torque reserve, speed and acceleration, the least
time between shifts, gear skipping, early upshift) go into `Gearbox` for the driver's strategy.

`truck_from_vecto` maps the job onto `server.sim.trucks.params.Truck`. What VECTO does not describe
(cylinders, bore, stroke, conrod, compression ratio, oscillating mass, combustion shape, clutch,
shaft elasticity, brake force, retarder capacity) comes from the documented defaults below.
Not carried over: declaration-mode shift polygons (VECTO computes them from the full-load curve
by the ACEA White Book 2016 method; the truck then has none), the cross-wind correction of CdxA,
the WHTC correction factors and the auxiliaries.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from server.errors import UserInputError
from server.paths import vecto_dir
from server.sim.trucks.params import (
    DIESEL_LOWER_HEATING_VALUE_J_KG,
    GRAVITY_M_S2,
    Clutch,
    DriveShaft,
    Engine,
    EngineCurves,
    Gear,
    Gearbox,
    LossMap,
    Retarder,
    Truck,
    Vehicle,
    WheelAxle,
)
from server.sim.trucks.params import AccelerationLimits as TruckAccelerationLimits
from server.sim.trucks.params import FuelMap as TruckFuelMap
from server.sim.trucks.params import ShiftPolygon as TruckShiftPolygon
from server.sim.trucks.vecto_formats import (
    NO_FILE,
    AccelerationLimits,
    FuelMap,
    FullLoadCurve,
    JsonFile,
    RetarderLossMap,
    ShiftPolygon,
    TransmissionLossMap,
    read_json,
    read_rows,
    read_vacc,
    read_vfld,
    read_vgbs,
    read_vmap,
    read_vrlm,
    read_vtlm,
)

DECLARATION_TABLES = "declaration_tables"
# Trailer axles VECTO adds in declaration mode for missions with a trailer (standard semitrailer
# tyres); the engineering job of the same generic truck lists exactly these values for its trailer.
TRAILER_WHEELS = "385/65 R22.5"
TRAILER_RRC_ISO = 0.00555
TRAILER_FZ_ISO_N = 37500.0


@dataclass(frozen=True)
class VectoAxle:
    """One axle: its share of the vehicle's weight, tyres, rolling resistance and wheel inertia.

    `trailer` marks the axles VECTO adds in declaration mode; engineering jobs list every axle
    themselves and do not say which belong to the trailer.
    """

    wheels: str
    twin_tyres: bool
    weight_share: float
    rolling_resistance_iso: float
    tyre_test_load_n: float
    wheel_inertia_per_wheel_kg_m2: float
    trailer: bool

    @property
    def tyre_count(self) -> int:
        """4 with twin tyres, else 2 (VECTO's w_i)."""
        return 4 if self.twin_tyres else 2

    @property
    def inertia_kg_m2(self) -> float:
        """Rotational inertia of all the axle's wheels: VECTO's inertia is per wheel (its VehicleData sums
        tyre count x axle inertia)."""
        return self.wheel_inertia_per_wheel_kg_m2 * self.tyre_count


@dataclass(frozen=True)
class VectoVehicle:
    """.vveh with declaration-mode values filled in: masses, air drag, wheel radius, axles, retarder."""

    path: Path
    category: str
    axle_configuration: str
    curb_mass_kg: float
    body_trailer_mass_kg: float
    cargo_mass_kg: float
    gross_vehicle_mass_rating_kg: float
    cdxa_m2: float
    cross_wind_correction: str
    dynamic_radius_m: float
    axles: tuple[VectoAxle, ...]
    retarder_type: str
    retarder_ratio: float
    retarder_losses: RetarderLossMap | None

    @property
    def total_mass_kg(self) -> float:
        """Curb + body/trailer + cargo: the mass VECTO simulates."""
        return self.curb_mass_kg + self.body_trailer_mass_kg + self.cargo_mass_kg


@dataclass(frozen=True)
class VectoEngine:
    """.veng: displacement, idle speed, inertia, full-load/drag curve and fuel map."""

    path: Path
    model_name: str
    displacement_m3: float
    idle_speed_rpm: float
    inertia_kg_m2: float
    full_load: FullLoadCurve
    fuel_map: FuelMap
    whtc_correction_urban: float
    whtc_correction_rural: float
    whtc_correction_motorway: float


@dataclass(frozen=True)
class VectoGear:
    """One gear (or the axle): ratio, loss map or constant efficiency, shift polygon if given."""

    ratio: float
    loss_map: TransmissionLossMap | None
    efficiency: float | None
    shift_polygon: ShiftPolygon | None


@dataclass(frozen=True)
class VectoGearbox:
    """.vgbx: the axle (VECTO's gear 0) and the gears 1..n with the shift parameters."""

    path: Path
    model_name: str
    gearbox_type: str
    inertia_kg_m2: float
    traction_interruption_s: float
    axle: VectoGear
    gears: tuple[VectoGear, ...]
    torque_reserve: float  # TqReserve, as a share (the file gives percent)
    start_torque_reserve: float  # StartTqReserve, as a share
    start_speed_m_s: float  # StartSpeed
    start_acceleration_m_s2: float  # StartAcc
    min_shift_interval_s: float  # ShiftTime
    skip_gears: bool  # SkipGears
    early_upshift: bool  # EaryShiftUp (VECTO's spelling; EarlyShiftUp accepted)


@dataclass(frozen=True)
class VectoJob:
    """The job with its vehicle, engine and gearbox, the driver's acceleration limits and its cycles."""

    path: Path
    declaration_mode: bool
    mission: str | None
    loading: str | None  # declaration mode: empty, reference or full
    vehicle: VectoVehicle
    engine: VectoEngine
    gearbox: VectoGearbox
    acceleration_limits: AccelerationLimits | None
    cycles: tuple[str, ...]


def _required_file(doc: JsonFile, key: str) -> Path:
    path = doc.file(key)
    if path is None:
        raise UserInputError(f"{doc.path}: key '{doc.key_name(key)}' must name a file, got {doc.text(key)!r}")
    return path


def _optional_file(doc: JsonFile, key: str) -> Path | None:
    return doc.file(key) if doc.has(key) else None


def declaration_tables_dir(job_path: Path) -> Path:
    """declaration_tables/ beside the job's folder if present, else the one in `vecto_dir()`."""
    beside = job_path.parent.parent / DECLARATION_TABLES
    if beside.is_dir():
        return beside
    return vecto_dir() / DECLARATION_TABLES


def _squash(text: str) -> str:
    """`Long Haul` and `Long haul` and `LongHaul` -> `longhaul`: how mission names are compared."""
    return re.sub(r"[\s_-]+", "", text).lower()


@dataclass(frozen=True)
class _Segment:
    """The declaration segment table's row for one vehicle and one mission."""

    path: Path
    line_number: int
    mission: str
    vehicle_class: str
    acceleration_file: str
    body_trailer_mass_kg: float
    cargo_mass_kg: float
    truck_axle_shares: tuple[float, ...]
    trailer_axle_shares: tuple[float, ...]


_DECLARATION_MISSIONS = (
    "Long haul", "Regional delivery", "Urban delivery", "Municipal utility", "Construction",
    "Heavy Urban", "Urban", "Suburban", "Interurban", "Coach",
)


@dataclass(frozen=True)
class _TableRow:
    """One row of a declaration table, its cells found by (squashed) column name."""

    path: Path
    line_number: int
    cells: dict[str, str]

    def text(self, column: str) -> str:
        key = _squash(column)
        if key not in self.cells:
            raise UserInputError(f"{self.path}: line {self.line_number}: no value in column {column!r}")
        return self.cells[key]

    def number(self, column: str) -> float:
        text = self.text(column)
        try:
            return float(text)
        except ValueError:
            raise UserInputError(
                f"{self.path}: line {self.line_number}: column {column!r} must be a number, got {text!r}"
            ) from None

    def truck_axle_shares(self, column: str) -> tuple[float, ...]:
        """`20/25` -> (0.20, 0.25): percent of the weight on each truck axle."""
        return tuple(self._percent(part, column) for part in self.text(column).split("/"))

    def trailer_axle_shares(self, column: str) -> tuple[float, ...]:
        """`55/3` -> three axles of 0.55/3: percent of the weight on the trailer over its axle count."""
        text = self.text(column)
        if text in ("", "-"):
            return ()
        parts = text.split("/")
        if len(parts) != 2 or not parts[1].isdigit() or int(parts[1]) < 1:
            raise UserInputError(
                f"{self.path}: line {self.line_number}: column {column!r} must be PERCENT/AXLES, got {text!r}"
            )
        count = int(parts[1])
        return (self._percent(parts[0], column) / count,) * count

    def _percent(self, text: str, column: str) -> float:
        try:
            return float(text) / 100.0
        except ValueError:
            raise UserInputError(
                f"{self.path}: line {self.line_number}: column {column!r} must be percentages, got {text!r}"
            ) from None


def _read_declaration_table(path: Path, referrer: str) -> tuple[list[str], list[_TableRow]]:
    _, header, rows = read_rows(path, referrer)
    keys = [_squash(column) for column in header]
    return header, [_TableRow(path, n, dict(zip(keys, cells, strict=False))) for n, cells in rows]


def _segment_row(job: JsonFile, vehicle: JsonFile, tables: Path) -> _TableRow:
    """The vehicle's row (its class) in SegmentTable.csv: category, axle configuration, GVW rating."""
    table_path = tables / "SegmentTable.csv"
    _, rows = _read_declaration_table(table_path, f"declaration mode of {job.path}")
    category = vehicle.text("VehCat")
    axle_configuration = vehicle.text("AxleConfig.Type")
    gvw_t = vehicle.number("MassMax", lower_bound=0.0)
    for row in rows:
        if row.text("Valid") != "1" or row.text("Vehicle Category") != category:
            continue
        if row.text("Axle Conf.") != axle_configuration:
            continue
        if row.number("GVW_Min") < gvw_t <= row.number("GVW_Max"):
            return row
    raise UserInputError(
        f"{vehicle.path}: no valid declaration segment in {table_path} for category {category!r}, "
        f"axle configuration {axle_configuration!r}, gross vehicle mass rating {gvw_t:g} t"
    )


def _row_missions(row: _TableRow) -> tuple[str, ...]:
    """The missions a segment row defines for its class (marked 1)."""
    return tuple(name for name in _DECLARATION_MISSIONS if row.text(name) == "1")


def _find_segment(job: JsonFile, vehicle: JsonFile, mission: str | None, loading: str,
                  tables: Path) -> _Segment:
    """The vehicle's class in SegmentTable.csv for the mission (default: the job's first), with the
    cargo of the loading: the table's reference payload, none (empty), or what the gross vehicle mass
    rating leaves after curb and body or trailer (full), as VECTO's declaration mode loads it."""
    cycles = job.strings("Cycles")
    wanted = mission if mission is not None else (cycles[0] if cycles else "")
    known = {_squash(name): name for name in _DECLARATION_MISSIONS}
    if _squash(wanted) not in known:
        where = "the mission" if mission is not None else "key 'Body.Cycles[0]' (the declaration mission)"
        raise UserInputError(
            f"{job.path}: {where} must be one of {', '.join(_DECLARATION_MISSIONS)}, got {wanted!r}"
        )
    mission_name = known[_squash(wanted)]
    row = _segment_row(job, vehicle, tables)
    gvw_t = vehicle.number("MassMax", lower_bound=0.0)
    defined = _row_missions(row)
    if mission_name not in defined:
        raise UserInputError(
            f"{job.path}: the mission {mission_name!r} is not defined for a {vehicle.text('VehCat')} "
            f"{vehicle.text('AxleConfig.Type')} of {gvw_t:g} t ({row.path} line {row.line_number}); "
            f"its missions are {', '.join(defined)}"
        )
    suffix = "Long haul" if mission_name == "Long haul" else "Other"
    body_trailer = row.number(f"Mass Extra - {mission_name}")
    if loading == "reference":
        cargo = row.number(f"Payload - {mission_name}")
    elif loading == "empty":
        cargo = 0.0
    else:
        cargo = max(gvw_t * 1000.0 - vehicle.number("CurbWeight", lower_bound=0.0) - body_trailer, 0.0)
    return _Segment(
        path=row.path,
        line_number=row.line_number,
        mission=mission_name,
        vehicle_class=row.text("HDV class"),
        acceleration_file=row.text(".vacc file"),
        body_trailer_mass_kg=body_trailer,
        cargo_mass_kg=cargo,
        truck_axle_shares=row.truck_axle_shares(f"Truck Axles - {suffix}"),
        trailer_axle_shares=row.trailer_axle_shares(f"Trailer Axles - {suffix}"),
    )


# VECTO 2 and VECTO 3 spellings of the retarder types, compared squashed.
_NO_RETARDER = {"none", "", "lossesincludedingearbox", "lossesincludedintransmission"}
_SECONDARY_RETARDERS = {"secondary", "transmissionoutputretarder"}
_PRIMARY_RETARDERS = {"primary", "transmissioninputretarder", "engineretarder"}
_RETARDER_TYPES = ("None", "Losses included in Gearbox", "Secondary", "TransmissionOutputRetarder")


def _wheel_inertias(tables: Path, referrer: str) -> dict[str, float]:
    """Wheels.csv: per-wheel inertia by tyre size."""
    _, rows = _read_declaration_table(tables / "Wheels.csv", referrer)
    return {row.text("Wheel"): row.number("Inertia") for row in rows}


def read_vehicle(
    path: Path, referenced_by: str, segment: _Segment | None, tables: Path | None
) -> VectoVehicle:
    """The vehicle file; with a declaration segment, masses, axles and inertias come from the tables."""
    doc = read_json(path, referenced_by)
    curb = doc.number("CurbWeight", lower_bound=0.0)
    axle_docs = doc.items("AxleConfig.Axles", min_count=1)
    if segment is None:
        body_trailer = doc.number("CurbWeightExtra", lower_bound=0.0)
        cargo = doc.number("Loading", lower_bound=0.0)
        shares = [axle.number("AxleWeightShare", 0.0, 1.0) for axle in axle_docs]
        inertias = [axle.number("Inertia", lower_bound=0.0) for axle in axle_docs]
        trailer_axles: list[VectoAxle] = []
    else:
        assert tables is not None
        body_trailer, cargo = segment.body_trailer_mass_kg, segment.cargo_mass_kg
        if len(segment.truck_axle_shares) != len(axle_docs):
            raise UserInputError(
                f"{path}: key 'Body.AxleConfig.Axles' has {len(axle_docs)} axles, the declaration segment "
                f"(class {segment.vehicle_class}, {segment.path} line {segment.line_number}) "
                f"{len(segment.truck_axle_shares)}"
            )
        shares = list(segment.truck_axle_shares)
        wheel_table = _wheel_inertias(tables, f"declaration mode of {path}")
        inertias = []
        for axle in axle_docs:
            wheels = axle.text("Wheels")
            if wheels not in wheel_table:
                raise UserInputError(
                    f"{path}: key '{axle.key_name('Wheels')}' = {wheels!r} is not in {tables / 'Wheels.csv'}"
                )
            inertias.append(wheel_table[wheels])
        if TRAILER_WHEELS not in wheel_table:
            raise UserInputError(f"{tables / 'Wheels.csv'}: no row for the trailer wheels {TRAILER_WHEELS!r}")
        trailer_axles = [
            VectoAxle(
                wheels=TRAILER_WHEELS,
                twin_tyres=False,
                weight_share=share,
                rolling_resistance_iso=TRAILER_RRC_ISO,
                tyre_test_load_n=TRAILER_FZ_ISO_N,
                wheel_inertia_per_wheel_kg_m2=wheel_table[TRAILER_WHEELS],
                trailer=True,
            )
            for share in segment.trailer_axle_shares
        ]
    axles = [
        VectoAxle(
            wheels=axle.text("Wheels"),
            twin_tyres=axle.flag("TwinTyres"),
            weight_share=share,
            rolling_resistance_iso=axle.number("RRCISO", 0.0, 1.0),
            tyre_test_load_n=axle.number("FzISO", lower_bound=1.0),
            wheel_inertia_per_wheel_kg_m2=inertia,
            trailer=False,
        )
        for axle, share, inertia in zip(axle_docs, shares, inertias, strict=True)
    ] + trailer_axles
    share_sum = sum(axle.weight_share for axle in axles)
    if abs(share_sum - 1.0) > 1e-3:
        raise UserInputError(
            f"{path}: the axle weight shares ('Body.AxleConfig.Axles[*].AxleWeightShare'"
            f"{' and the declaration segment' if segment else ''}) must add up to 1, got {share_sum:.6g}"
        )
    retarder_type = doc.text("Retarder.Type") if doc.has("Retarder.Type") else "None"
    retarder_losses = None
    retarder_ratio = 1.0
    kind = _squash(retarder_type)
    if kind in _PRIMARY_RETARDERS:
        raise UserInputError(
            f"{path}: key 'Body.Retarder.Type' = {retarder_type!r}: a retarder on the gearbox input is not "
            f"supported; the bench's retarder sits on the gearbox output ({', '.join(_RETARDER_TYPES)})"
        )
    if kind in _SECONDARY_RETARDERS:
        retarder_ratio = doc.number("Retarder.Ratio", lower_bound=1e-3)
        retarder_losses = read_vrlm(_required_file(doc, "Retarder.File"), doc.where("Retarder.File"))
    elif kind not in _NO_RETARDER:
        raise UserInputError(
            f"{path}: key 'Body.Retarder.Type' must be one of {', '.join(_RETARDER_TYPES)}, "
            f"got {retarder_type!r}"
        )
    return VectoVehicle(
        path=path,
        category=doc.text("VehCat"),
        axle_configuration=doc.text("AxleConfig.Type"),
        curb_mass_kg=curb,
        body_trailer_mass_kg=body_trailer,
        cargo_mass_kg=cargo,
        gross_vehicle_mass_rating_kg=doc.number("MassMax", lower_bound=0.0) * 1000.0,
        cdxa_m2=doc.number("CdA", lower_bound=0.0),
        cross_wind_correction=doc.text("CdCorrMode") if doc.has("CdCorrMode") else "Off",
        dynamic_radius_m=doc.number("rdyn", lower_bound=1.0) / 1000.0,
        axles=tuple(axles),
        retarder_type=retarder_type,
        retarder_ratio=retarder_ratio,
        retarder_losses=retarder_losses,
    )


def read_engine(path: Path, referenced_by: str) -> VectoEngine:
    """The engine file and its full-load curve and fuel map."""
    doc = read_json(path, referenced_by)

    def whtc(key: str) -> float:
        return doc.number(key, lower_bound=0.0) if doc.has(key) else 1.0

    return VectoEngine(
        path=path,
        model_name=doc.text("ModelName") if doc.has("ModelName") else "",
        displacement_m3=doc.number("Displacement", lower_bound=1.0) * 1e-6,
        idle_speed_rpm=doc.number("IdlingSpeed", lower_bound=1.0),
        inertia_kg_m2=doc.number("Inertia", lower_bound=0.0),
        full_load=read_vfld(_required_file(doc, "FullLoadCurve"), doc.where("FullLoadCurve")),
        fuel_map=read_vmap(_required_file(doc, "FuelMap"), doc.where("FuelMap")),
        whtc_correction_urban=whtc("WHTC-Urban"),
        whtc_correction_rural=whtc("WHTC-Rural"),
        whtc_correction_motorway=whtc("WHTC-Motorway"),
    )


def _read_gear(
    gear: JsonFile, polygons: dict[Path, ShiftPolygon], loss_maps: dict[Path, TransmissionLossMap]
) -> VectoGear:
    """One gear; loss maps and shift polygons named by several gears are read once."""
    ratio = gear.number("Ratio", lower_bound=1e-3)
    loss_path = _optional_file(gear, "LossMap")
    loss_map = None
    efficiency = None
    if loss_path is not None:
        if loss_path not in loss_maps:
            loss_maps[loss_path] = read_vtlm(loss_path, gear.where("LossMap"))
        loss_map = loss_maps[loss_path]
    elif gear.has("Efficiency"):
        efficiency = gear.number("Efficiency", 0.5, 1.0)
    else:
        raise UserInputError(f"{gear.path}: key '{gear.key_name('LossMap')}' or 'Efficiency' must be given")
    limit_key = _torque_limit_key(gear)
    if limit_key is not None:
        raise UserInputError(
            f"{gear.path}: key '{gear.key_name(limit_key)}' limits the gear's torque; the bench's gearbox "
            f"has no per-gear torque limit (use <NOFILE> or leave it empty)"
        )
    polygon_path = _optional_file(gear, "ShiftPolygon")
    polygon = None
    if polygon_path is not None:
        if polygon_path not in polygons:
            polygons[polygon_path] = read_vgbs(polygon_path, gear.where("ShiftPolygon"))
        polygon = polygons[polygon_path]
    return VectoGear(ratio, loss_map, efficiency, polygon)


def _torque_limit_key(gear: JsonFile) -> str | None:
    """The key by which a gear limits its torque (a FullLoadCurve file, a MaxTorque value), if any."""
    if gear.has("FullLoadCurve") and gear.file("FullLoadCurve") is not None:
        return "FullLoadCurve"
    max_torque = gear.body.get("MaxTorque")
    if max_torque is not None and str(max_torque).strip() not in ("", NO_FILE):
        return "MaxTorque"
    return None


def read_gearbox(path: Path, referenced_by: str) -> VectoGearbox:
    """The gearbox file: VECTO's `Gears[0]` is the axle, the rest are the gears from first to top."""
    doc = read_json(path, referenced_by)
    if doc.has("TorqueConverter.Enabled") and doc.flag("TorqueConverter.Enabled"):
        raise UserInputError(
            f"{path}: key 'Body.TorqueConverter.Enabled' is true; the bench has a friction clutch, "
            f"not a torque converter"
        )
    gear_docs = doc.items("Gears", min_count=2)
    polygons: dict[Path, ShiftPolygon] = {}
    loss_maps: dict[Path, TransmissionLossMap] = {}
    gears = [_read_gear(gear, polygons, loss_maps) for gear in gear_docs]
    defaults = Gearbox.__dataclass_fields__

    def number(key: str, field: str, lo: float, hi: float, scale: float = 1.0) -> float:
        """The file's value (times `scale`), else VECTO's generic AMT's (the bench's default)."""
        return doc.number(key, lo, hi) * scale if doc.has(key) else defaults[field].default

    def flag(keys: tuple[str, ...], field: str) -> bool:
        present = [key for key in keys if doc.has(key)]
        return doc.flag(present[0]) if present else defaults[field].default

    return VectoGearbox(
        path=path,
        model_name=doc.text("ModelName") if doc.has("ModelName") else "",
        gearbox_type=doc.text("GearboxType") if doc.has("GearboxType") else "AMT",
        inertia_kg_m2=doc.number("Inertia", lower_bound=0.0),
        traction_interruption_s=doc.number("TracInt", lower_bound=0.0),
        axle=gears[0],
        gears=tuple(gears[1:]),
        torque_reserve=number("TqReserve", "torque_reserve", 0.0, 90.0, 0.01),
        start_torque_reserve=number("StartTqReserve", "start_torque_reserve", 0.0, 90.0, 0.01),
        start_speed_m_s=number("StartSpeed", "start_speed_m_s", 0.1, 10.0),
        start_acceleration_m_s2=number("StartAcc", "start_acceleration_m_s2", 0.0, 5.0),
        min_shift_interval_s=number("ShiftTime", "min_shift_interval_s", 0.0, 30.0),
        skip_gears=flag(("SkipGears",), "skip_gears"),
        early_upshift=flag(("EaryShiftUp", "EarlyShiftUp"), "early_upshift"),
    )


LOADINGS = ("empty", "reference", "full")


def read_job(path: str | Path, mission: str | None = None, loading: str | None = None) -> VectoJob:
    """Read a .vecto job and every file it names; `mission` picks the declaration mission (default: the
    job's first) and `loading` its loading (LOADINGS; default: reference)."""
    job_path = Path(path)
    if loading is not None and loading not in LOADINGS:
        raise UserInputError(f"loading must be one of {', '.join(LOADINGS)}, got {loading!r}")
    if job_path.suffix.lower() != ".vecto":
        raise UserInputError(f"{job_path}: expected a VECTO job file ending in .vecto")
    job = read_json(job_path)
    declaration = job.flag("SavedInDeclMode") if job.has("SavedInDeclMode") else False
    if job.has("EngineOnlyMode") and job.flag("EngineOnlyMode"):
        raise UserInputError(f"{job_path}: key 'Body.EngineOnlyMode' is true; a truck needs a vehicle job")
    segment = None
    tables = None
    acceleration_path = _optional_file(job, "VACC")
    acceleration_referrer = job.where("VACC")
    if declaration:
        tables = declaration_tables_dir(job_path)
        vehicle_path = _required_file(job, "VehicleFile")
        segment = _find_segment(job, read_json(vehicle_path, job.where("VehicleFile")), mission,
                                loading or "reference", tables)
        acceleration_path = tables / segment.acceleration_file
        acceleration_referrer = f"{segment.path} line {segment.line_number}"
    elif mission is not None or loading is not None:
        raise UserInputError(f"{job_path}: a mission or a loading can only be chosen for a declaration-mode "
                             f"job (this one is in engineering mode: its vehicle file gives the masses)")
    vehicle = read_vehicle(_required_file(job, "VehicleFile"), job.where("VehicleFile"), segment, tables)
    engine = read_engine(_required_file(job, "EngineFile"), job.where("EngineFile"))
    gearbox = read_gearbox(_required_file(job, "GearboxFile"), job.where("GearboxFile"))
    limits = read_vacc(acceleration_path, acceleration_referrer) if acceleration_path is not None else None
    return VectoJob(
        path=job_path,
        declaration_mode=declaration,
        mission=segment.mission if segment else None,
        loading=(loading or "reference") if segment else None,
        vehicle=vehicle,
        engine=engine,
        gearbox=gearbox,
        acceleration_limits=limits,
        cycles=tuple(job.strings("Cycles")) if job.has("Cycles") else (),
    )


MISSION_CYCLES = "cycles_mission"


def job_cycle_paths(job: VectoJob) -> tuple[Path, ...]:
    """The drive cycles the job names: a declaration job's missions as the official cycles
    (`Long Haul` -> cycles_mission/LongHaul.vdri beside the job's folder, else in `vecto_dir()`),
    an engineering job's paths relative to its folder (Windows separators accepted)."""
    if not job.declaration_mode:
        return tuple(job.path.parent / name.replace("\\", "/") for name in job.cycles)
    folder = job.path.parent.parent / MISSION_CYCLES
    if not folder.is_dir():
        folder = vecto_dir() / MISSION_CYCLES
    names = ("".join(word.capitalize() for word in mission.split()) + ".vdri" for mission in job.cycles)
    return tuple(folder / name for name in names)


# --- mapping onto the bench's truck ------------------------------------------------------------
# What VECTO does not describe comes from these defaults, each with where it comes from.
CYLINDER_DISPLACEMENT_TARGET_L = 2.0  # HD truck diesels sweep 1.8-2.6 l per cylinder (DC13, D13, OM 471)
STROKE_TO_BORE = 1.2  # Scania DC13 160/130 = 1.23, Volvo D13 158/131 = 1.21, MB OM 471 156/132 = 1.18
CRANK_TO_CONROD = 0.29  # lambda = r / l, as the v8_420kw_40t preset (rod/crank 3.4, usual for HD diesels)
COMPRESSION_RATIO = 17.5  # Euro VI HD diesels run about 17-18.5
PRESET_BORE_M = 0.130  # the preset's bore, for which an oscillating mass of 4.5 kg was chosen
PRESET_OSCILLATING_MASS_KG = 4.5  # scaled with bore cubed (geometric similarity) for other bores
POLYTROPIC_EXPONENT = 1.35  # DESIGN.md / seeds 001 section 3.2
PHI_MAX_DEG = 30.0  # effective-torque maximum after firing TDC, as the preset
FIRING_ORDERS = {  # common firing orders with equal intervals; 8 is the preset's Mercedes-Benz V8
    4: (1, 3, 4, 2),
    6: (1, 5, 3, 6, 2, 4),
    8: (1, 5, 7, 2, 6, 3, 4, 8),
    10: (1, 6, 5, 10, 2, 7, 3, 8, 4, 9),
    12: (1, 12, 5, 8, 3, 10, 6, 7, 2, 11, 4, 9),
}
EFFICIENCY_LOAD_SHARE = 0.5  # eta_i is the median over fuel-map points at >= 50 % of full load
GEARBOX_INPUT_INERTIA_KG_M2 = 0.5  # used when the .vgbx gives 0: the preset's clutch disc and input shaft
CLUTCH_TORQUE_PER_PEAK = 1.3  # clutch capacity = 1.3 x peak full-load torque, as the preset
SERVICE_BRAKE_DECELERATION_G = 0.6  # service brake force = 0.6 g x total mass (the preset: 240 kN at 40 t)
RETARDER_MAX_TORQUE_NM = 3500.0  # VECTO models only the retarder's drag loss; capacity as the preset
RETARDER_FULL_TORQUE_SPEED_RPM = 1000.0  # as the preset
PRESET_SHAFT = DriveShaft(stiffness_nm_per_rad=1.0e6, damping_nm_s_per_rad=2000.0)  # VECTO has no shaft
# elasticity; the preset's values (a similar 40 t truck)


def engine_geometry(displacement_m3: float) -> tuple[int, float, float, float, float]:
    """Cylinders, bore, stroke, conrod length and oscillating mass for a displacement VECTO gives.

    An even cylinder count near 2 l per cylinder (4..12), bore and stroke from the per-cylinder
    volume at stroke/bore 1.2, conrod from lambda 0.29, oscillating mass scaled from the preset.
    """
    displacement_l = displacement_m3 * 1000.0
    cylinders = int(min(12, max(4, 2 * round(displacement_l / (2 * CYLINDER_DISPLACEMENT_TARGET_L)))))
    per_cylinder_m3 = displacement_m3 / cylinders
    bore_m = (4.0 * per_cylinder_m3 / (math.pi * STROKE_TO_BORE)) ** (1.0 / 3.0)
    stroke_m = STROKE_TO_BORE * bore_m
    conrod_m = stroke_m / 2.0 / CRANK_TO_CONROD
    oscillating_mass_kg = PRESET_OSCILLATING_MASS_KG * (bore_m / PRESET_BORE_M) ** 3
    return cylinders, bore_m, stroke_m, conrod_m, oscillating_mass_kg


def indicated_efficiency(engine: VectoEngine) -> float:
    """eta_i = (M - M_drag) * omega / (fuel flow * H_u): the median over the fuel map's points at high load.

    The drag curve stands for the friction torque, as the engine model uses it, so a quantity of
    fuel gives the torque the fuel map says it does.
    """
    curve, fuel = engine.full_load, engine.fuel_map
    drag = np.interp(fuel.engine_speed_rpm, curve.engine_speed_rpm, curve.drag_torque_nm)
    full = np.interp(fuel.engine_speed_rpm, curve.engine_speed_rpm, curve.full_load_torque_nm)
    loaded = (fuel.engine_torque_nm >= EFFICIENCY_LOAD_SHARE * full) & (fuel.fuel_rate_g_h > 0.0)
    if not np.any(loaded):
        raise UserInputError(
            f"{fuel.path}: no point at >= {EFFICIENCY_LOAD_SHARE:.0%} of full load with fuel > 0; "
            f"cannot derive the indicated efficiency"
        )
    omega = fuel.engine_speed_rpm[loaded] * math.pi / 30.0
    indicated_power_w = (fuel.engine_torque_nm[loaded] - drag[loaded]) * omega
    fuel_power_w = fuel.fuel_rate_g_h[loaded] / 3.6e6 * DIESEL_LOWER_HEATING_VALUE_J_KG
    return float(np.median(indicated_power_w / fuel_power_w))


def _values(array: np.ndarray) -> tuple[float, ...]:
    return tuple(float(x) for x in np.asarray(array).ravel())


def _loss_map(grid: TransmissionLossMap) -> LossMap:
    speeds = np.repeat(grid.input_speed_rpm, grid.input_torque_nm.size)
    torques = np.tile(grid.input_torque_nm, grid.input_speed_rpm.size)
    return LossMap(_values(speeds), _values(torques), _values(grid.torque_loss_nm))


def _gear(gear: VectoGear) -> Gear:
    if gear.loss_map is not None:
        return Gear(gear.ratio, loss_map=_loss_map(gear.loss_map))
    assert gear.efficiency is not None
    return Gear(gear.ratio, efficiency=gear.efficiency)


def _shift_polygon(gearbox: VectoGearbox) -> TruckShiftPolygon | None:
    """The gearbox's one shift polygon; VECTO allows one per gear, the bench holds one for all."""
    polygons = {gear.shift_polygon.path for gear in gearbox.gears if gear.shift_polygon is not None}
    if not polygons:
        return None
    if len(polygons) > 1:
        raise UserInputError(
            f"{gearbox.path}: the gears name {len(polygons)} different shift polygons "
            f"({', '.join(sorted(p.name for p in polygons))}); the bench takes one polygon for all gears"
        )
    polygon = next(gear.shift_polygon for gear in gearbox.gears if gear.shift_polygon is not None)
    assert polygon is not None
    return TruckShiftPolygon(
        _values(polygon.engine_torque_nm),
        _values(polygon.downshift_speed_rpm),
        _values(polygon.upshift_speed_rpm),
    )


def _acceleration_limits(job: VectoJob) -> TruckAccelerationLimits:
    """The job's .vacc; without one (engineering `<NOFILE>`), the declaration table's Truck.vacc."""
    limits = job.acceleration_limits
    if limits is None:
        default_path = declaration_tables_dir(job.path) / "Truck.vacc"
        limits = read_vacc(default_path, f"{job.path} (no VACC file given)")
    return TruckAccelerationLimits(
        _values(limits.vehicle_speed_kmh),
        _values(limits.max_acceleration_m_s2),
        _values(limits.max_deceleration_m_s2),
    )


def truck_from_job(job: VectoJob) -> Truck:
    """The bench's truck for a read VECTO job; a value the truck refuses is reported with the job's path."""
    try:
        return _truck(job)
    except UserInputError as exc:
        raise UserInputError(f"{job.path}: {exc}") from None


def _truck(job: VectoJob) -> Truck:
    """VECTO's values, and documented defaults for the rest."""
    vecto_engine = job.engine
    cylinders, bore_m, stroke_m, conrod_m, oscillating_mass_kg = engine_geometry(vecto_engine.displacement_m3)
    curve = vecto_engine.full_load
    engine = Engine(
        name=f"{vecto_engine.model_name or vecto_engine.path.stem} "
        f"({vecto_engine.displacement_m3 * 1000:.2f} l, {cylinders} cylinders derived)",
        cylinders=cylinders,
        bore_m=bore_m,
        stroke_m=stroke_m,
        conrod_m=conrod_m,
        compression_ratio=COMPRESSION_RATIO,
        oscillating_mass_kg=oscillating_mass_kg,
        polytropic_exponent=POLYTROPIC_EXPONENT,
        phi_max_deg=PHI_MAX_DEG,
        firing_order=FIRING_ORDERS[cylinders],
        idle_speed_rpm=vecto_engine.idle_speed_rpm,
        inertia_kg_m2=vecto_engine.inertia_kg_m2,
        curves=EngineCurves(
            _values(curve.engine_speed_rpm),
            _values(curve.full_load_torque_nm),
            _values(curve.drag_torque_nm),
            _values(curve.pt1_time_constant_s),
        ),
        fuel_map=TruckFuelMap(
            _values(vecto_engine.fuel_map.engine_speed_rpm),
            _values(vecto_engine.fuel_map.engine_torque_nm),
            _values(vecto_engine.fuel_map.fuel_rate_g_h),
        ),
        indicated_efficiency=indicated_efficiency(vecto_engine),
    )
    vecto_gearbox = job.gearbox
    gearbox = Gearbox(
        gears=tuple(_gear(gear) for gear in vecto_gearbox.gears),
        input_inertia_kg_m2=vecto_gearbox.inertia_kg_m2 or GEARBOX_INPUT_INERTIA_KG_M2,
        shift_time_s=vecto_gearbox.traction_interruption_s,
        shift_polygon=_shift_polygon(vecto_gearbox),
        torque_reserve=vecto_gearbox.torque_reserve,
        start_torque_reserve=vecto_gearbox.start_torque_reserve,
        start_speed_m_s=vecto_gearbox.start_speed_m_s,
        start_acceleration_m_s2=vecto_gearbox.start_acceleration_m_s2,
        min_shift_interval_s=vecto_gearbox.min_shift_interval_s,
        skip_gears=vecto_gearbox.skip_gears,
        early_upshift=vecto_gearbox.early_upshift,
    )
    vecto_vehicle = job.vehicle
    vehicle = Vehicle(
        curb_mass_kg=vecto_vehicle.curb_mass_kg,
        curb_mass_extra_kg=vecto_vehicle.body_trailer_mass_kg,
        payload_kg=vecto_vehicle.cargo_mass_kg,
        cdxa_m2=vecto_vehicle.cdxa_m2,
        dynamic_radius_m=vecto_vehicle.dynamic_radius_m,
        axles=tuple(
            WheelAxle(
                inertia_kg_m2=axle.inertia_kg_m2,
                weight_share=axle.weight_share,
                rolling_resistance_coefficient=axle.rolling_resistance_iso,
                reference_load_n=axle.tyre_test_load_n,
                twin_tyres=axle.twin_tyres,
            )
            for axle in vecto_vehicle.axles
        ),
        service_brake_max_force_n=SERVICE_BRAKE_DECELERATION_G * GRAVITY_M_S2 * vecto_vehicle.total_mass_kg,
    )
    losses = vecto_vehicle.retarder_losses
    retarder = Retarder() if losses is None else Retarder(
        max_torque_nm=RETARDER_MAX_TORQUE_NM,
        full_torque_speed_rpm=RETARDER_FULL_TORQUE_SPEED_RPM,
        ratio=vecto_vehicle.retarder_ratio,
        loss_speed_rpm=_values(losses.retarder_speed_rpm),
        loss_torque_nm=_values(losses.loss_torque_nm),
    )
    mode = (f"declaration mode, mission {job.mission}, {job.loading} loading" if job.declaration_mode
            else "engineering mode")
    not_applied = []
    if _squash(vecto_vehicle.cross_wind_correction) not in ("off", "nocorrection", ""):
        not_applied.append(f"cross-wind correction {vecto_vehicle.cross_wind_correction}")
    if gearbox.shift_polygon is None:
        not_applied.append("shift polygons (none given)")
    omitted = f"; not applied: {', '.join(not_applied)}" if not_applied else ""
    return Truck(
        name=job.path.stem,
        engine=engine,
        clutch=Clutch(max_torque_nm=CLUTCH_TORQUE_PER_PEAK * float(curve.full_load_torque_nm.max())),
        gearbox=gearbox,
        axle=_gear(vecto_gearbox.axle),
        shaft=PRESET_SHAFT,
        retarder=retarder,
        vehicle=vehicle,
        acceleration_limits=_acceleration_limits(job),
        source=f"VECTO job {job.path} ({mode}){omitted}; defaults for the rest in server/sim/trucks/vecto.py",
    )


def truck_from_vecto(path: str | Path, mission: str | None = None, loading: str | None = None) -> Truck:
    """Import a VECTO job (.vecto) as a bench truck; `mission` and `loading`: the declaration mission
    (default: the job's first) and loading (default: reference)."""
    return truck_from_job(read_job(path, mission, loading))


@dataclass(frozen=True)
class MissionChoice:
    """Which declaration mission and loading a run uses, and why that mission."""

    mission: str
    loading: str
    chosen_by: str  # "given", "the cycle's name" or "the job's first mission"


def mission_of_cycle(cycle_path: str | Path) -> str | None:
    """The VECTO mission a cycle file is named after (`RegionalDelivery.vdri` -> 'Regional delivery')."""
    stem = _squash(Path(cycle_path).stem)
    return next((name for name in _DECLARATION_MISSIONS if _squash(name) == stem), None)


def declaration_mode(path: str | Path) -> bool:
    """True for a job saved in declaration mode (its masses come from the segment table)."""
    job = read_json(Path(path))
    return job.flag("SavedInDeclMode") if job.has("SavedInDeclMode") else False


def mission_for_run(path: str | Path, cycle_path: str | Path, mission: str | None,
                    loading: str | None) -> MissionChoice:
    """The mission a declaration-mode job drives a cycle with: the one given; else the one the cycle is
    named after when the vehicle's class has it; else the job's first; and the loading (reference)."""
    if mission is not None:
        known = {_squash(name): name for name in _DECLARATION_MISSIONS}
        return MissionChoice(known.get(_squash(mission), mission), loading or "reference", "given")
    named = mission_of_cycle(cycle_path)
    job_path = Path(path)
    job = read_json(job_path)
    vehicle = read_json(_required_file(job, "VehicleFile"), job.where("VehicleFile"))
    row = _segment_row(job, vehicle, declaration_tables_dir(job_path))
    if named is not None and named in _row_missions(row):
        return MissionChoice(named, loading or "reference", "the cycle's name")
    cycles = job.strings("Cycles") if job.has("Cycles") else ()
    first = cycles[0] if cycles else _row_missions(row)[0]
    return MissionChoice(first, loading or "reference", "the job's first mission")
