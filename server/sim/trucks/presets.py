"""The built-in truck preset (the source's 420 kW V8 in a 40 t truck, each value's origin beside it) and
`load_truck`, which resolves a preset name or a VECTO job file (`.vecto`)."""

from __future__ import annotations

import math
from pathlib import Path

from server.errors import UserInputError
from server.sim.trucks.params import (
    DIESEL_LOWER_HEATING_VALUE_J_KG,
    AccelerationLimits,
    Clutch,
    DriveShaft,
    Engine,
    EngineCurves,
    FuelMap,
    Gear,
    Gearbox,
    Retarder,
    ShiftPolygon,
    Truck,
    Vehicle,
    WheelAxle,
)
from server.sim.trucks.vecto import truck_from_vecto


def _v8_full_load() -> EngineCurves:
    """OM 502 LA-class 420 kW curve: 2700 Nm from 1080 to 1300 rpm, 420 kW at 1800 rpm; drag curve is
    VECTO's generic 12.73 l drag curve scaled by displacement (15.93 / 12.73)."""
    speed = (560.0, 800.0, 1000.0, 1080.0, 1300.0, 1500.0, 1800.0, 2000.0, 2100.0, 2200.0)
    full = (1350.0, 2000.0, 2550.0, 2700.0, 2700.0, 2550.0, 2228.0, 1850.0, 1200.0, 0.0)
    vecto_drag_12l = (-149.0, -149.0, -160.0, -168.0, -191.0, -219.0, -264.0, -301.0, -320.0, -340.0)
    scale = 15.93 / 12.73
    drag = tuple(round(d * scale, 1) for d in vecto_drag_12l)
    return EngineCurves(speed, full, drag, tuple(0.6 if n < 1600 else 0.25 for n in speed))


def indicated_fuel_map(
    curves: EngineCurves, cylinders: int, indicated_efficiency: float, heating_value_j_kg: float
) -> FuelMap:
    """A fuel map from the engine model itself (not measured): fuel = (M + M_friction) omega / (eta_i H_u),
    zero at and below the drag torque, on a rectangular grid of the curve speeds and torques from
    below the strongest drag to 110 % of the highest full-load torque."""
    del cylinders  # the mean-torque relation is the same for any cylinder count
    top = max(curves.full_load_torque_nm)
    lowest = min(curves.drag_torque_nm) - 100.0
    speeds, torques, fuels = [], [], []
    for n, drag in zip(curves.speed_rpm, curves.drag_torque_nm, strict=True):
        omega = n * math.pi / 30.0
        for k in range(-1, 12):
            torque = lowest if k < 0 else top * 0.1 * k
            indicated_power_w = max(torque - drag, 0.0) * omega
            speeds.append(n)
            torques.append(torque)
            fuels.append(indicated_power_w / (indicated_efficiency * heating_value_j_kg) * 3.6e6)
    return FuelMap(tuple(speeds), tuple(torques), tuple(fuels))


def _v8_420kw_40t() -> Truck:
    curves = _v8_full_load()
    eta_i = 0.46  # indicated efficiency of a modern HD diesel (about 200 g/kWh at 420 kW)
    engine = Engine(
        name="OM 502 LA-class V8, 15.93 l, 420 kW",
        cylinders=8,
        bore_m=0.130,  # OM 502 LA: bore 130 mm
        stroke_m=0.150,  # OM 502 LA: stroke 150 mm (8 x 1.99 l = 15.93 l)
        conrod_m=0.255,  # chosen: rod/crank ratio 3.4, usual for HD diesels (lambda = 0.29)
        compression_ratio=17.25,  # OM 502 LA published compression ratio
        oscillating_mass_kg=4.5,  # chosen: piston, rings, pin and 1/3 of the rod for a 130 mm bore
        polytropic_exponent=1.35,  # DESIGN.md / 001 §3.2
        phi_max_deg=30.0,  # chosen: peak effective torque about 4.6 kNm per cylinder at full load
        firing_order=(1, 5, 7, 2, 6, 3, 4, 8),  # Mercedes-Benz 90-degree V8 (OM 442 / OM 502)
        idle_speed_rpm=560.0,  # VECTO generic engine idle, within the OM 502 LA's 560-600 rpm
        inertia_kg_m2=5.5,  # chosen: VECTO generic 12.73 l gives 5.1471; a little more for the V8
        curves=curves,
        fuel_map=indicated_fuel_map(curves, 8, eta_i, DIESEL_LOWER_HEATING_VALUE_J_KG),
        indicated_efficiency=eta_i,
        engine_brake_speed_rpm=(560.0, 1000.0, 1500.0, 2000.0, 2300.0),
        engine_brake_torque_nm=(150.0, 550.0, 1000.0, 1200.0, 1250.0),  # chosen: about 300 kW at 2300 rpm
    )
    # ZF 16 S 2220 TD-class direct-drive ratios (rounded); 98 % per indirect gear, 99.5 % direct.
    ratios = (16.41, 13.80, 11.54, 9.70, 8.02, 6.74, 5.46, 4.58,
              3.57, 3.00, 2.51, 2.11, 1.74, 1.46, 1.19, 1.00)
    gears = tuple(Gear(r, 0.995 if r == 1.0 else 0.98) for r in ratios)
    gearbox = Gearbox(
        gears=gears,
        input_inertia_kg_m2=0.5,  # chosen: clutch disc and input shaft of a 430 mm clutch
        shift_time_s=1.0,  # chosen: AMT torque interruption (VECTO's generic AMT uses 2 s)
        shift_polygon=ShiftPolygon((-400.0, 800.0, 1500.0, 2700.0), (560.0, 600.0, 800.0, 1100.0),
                                   (1300.0, 1300.0, 1450.0, 1900.0)),  # chosen, shaped like VECTO's .vgbs
    )
    vecto_axles = (  # VECTO generic 40 t truck .vveh (engineering): inertia, share, RRC ISO, Fz ISO, twin
        WheelAxle(14.9, 0.2, 0.0055, 31300.0, False),
        WheelAxle(14.9, 0.25, 0.0065, 31300.0, True),
        WheelAxle(19.2, 0.183333337, 0.00555, 37500.0, False),
        WheelAxle(19.2, 0.1833333, 0.00555, 37500.0, False),
        WheelAxle(19.2, 0.1833333, 0.005555, 37500.0, False),
    )
    vehicle = Vehicle(
        curb_mass_kg=7100.0,  # VECTO generic tractor CurbWeight
        curb_mass_extra_kg=7500.0,  # VECTO generic trailer CurbWeightExtra
        payload_kg=25400.0,  # fills the 40 t gross combination mass (VECTO MassMax 40 t)
        cdxa_m2=6.2985,  # VECTO generic CdA
        dynamic_radius_m=0.4882675,  # VECTO generic rdyn 488.2675 mm
        axles=vecto_axles,
        service_brake_max_force_n=240000.0,  # chosen: about 0.6 g at 40 t
    )
    return Truck(
        name="v8_420kw_40t",
        engine=engine,
        clutch=Clutch(max_torque_nm=3500.0),  # chosen: 1.3 x peak engine torque
        gearbox=gearbox,
        axle=Gear(2.59, 0.97),  # VECTO generic axle ratio; 97 % efficiency, typical hypoid axle
        shaft=DriveShaft(stiffness_nm_per_rad=1.0e6, damping_nm_s_per_rad=2000.0),  # chosen: 2.2 Hz in
        # gear 1, 26 Hz in gear 16 (locked clutch); light damping as the source's oscillations show
        retarder=Retarder(max_torque_nm=3500.0, full_torque_speed_rpm=1000.0),  # chosen: Voith VR 115 class
        vehicle=vehicle,
        acceleration_limits=AccelerationLimits(  # VECTO declaration table Truck.vacc
            (0.0, 25.0, 50.0, 60.0, 120.0), (1.0, 1.0, 0.642857143, 0.5, 0.5), (-1.0, -1.0, -1.0, -0.5, -0.5)
        ),
        source="built-in preset; values and their origins documented in server/sim/trucks/presets.py",
    )


PRESETS = {"v8_420kw_40t": _v8_420kw_40t}
DEFAULT_TRUCK = "v8_420kw_40t"


def load_truck(name_or_path: str | Path) -> Truck:
    """A built-in preset by name, or a VECTO job file (`.vecto`) through `server.sim.trucks.vecto`."""
    text = str(name_or_path)
    if text in PRESETS:
        return PRESETS[text]()
    if text.lower().endswith(".vecto"):
        path = Path(text)
        if not path.is_file():
            raise UserInputError(f"truck: VECTO job file {path} does not exist")
        return truck_from_vecto(path)
    raise UserInputError(
        f"truck must be a preset ({', '.join(sorted(PRESETS))}) or a VECTO job file ending in .vecto, "
        f"got {text!r}"
    )
