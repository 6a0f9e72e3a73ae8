"""The signal catalogue: what each recorded signal is, for recordings' channel comments, the API and the
cockpit's trace picker. Units follow from the names (`recording.unit_for_signal`)."""

from __future__ import annotations

import re

DESCRIPTIONS = {
    "time_s": "simulated time",
    "engine_speed_rpm": "crankshaft speed (the plant's true value)",
    "engine_torque_nm": "crankshaft torque: the cylinders' indicated torque less friction",
    "crank_angle_deg": "crank angle within the 720 deg cycle, 0 at cylinder 1's firing TDC",
    "vehicle_speed_kmh": "truck speed",
    "distance_m": "distance driven",
    "road_gradient_pct": "road gradient under the truck (positive uphill), with the tuned offset",
    "gear": "engaged gear, 0 in neutral and while shifting",
    "clutch": "clutch engagement 0 open .. 1 closed",
    "clutch_locked": "1 while the clutch sticks (engine and gearbox input turn together)",
    "driveshaft_torque_nm": "torque in the elastic drive shaft",
    "fuel_rate_gph": "fuel mass flow",
    "charge_air_pressure_bar": "charge-air (boost) pressure, absolute",
    "gearbox_input_speed_rpm": "gearbox input shaft speed",
    "brake": "service brake 0..1",
    "retarder_torque_nm": "hydraulic retarder torque at the gearbox output",
    "engine_brake_torque_nm": "engine brake torque",
    "injection_quantity_mg": "injected fuel per cylinder and stroke, mean over the cylinders",
    "engine_speed_measured_rpm": "engine speed the ECU measures from the 60-2 crank wheel's tooth periods",
    "pedal": "accelerator pedal 0..1",
    "pulse_width_ms": "injection pulse width, mean over the active cylinders",
    "injectors_active": "injection valves switched on",
    "smoke_limited": "1 while the PLD's smoke limit holds the quantity down",
    "speed_limit_kmh": "the FMR's road speed limit",
    "cruise_set_kmh": "cruise control set speed, 0 when off",
    "torque_demand_nm": "the FMR's torque demand to the PLD over CAN",
    "engine_brake_request": "the FMR's engine brake request 0..1",
    "retarder_request": "the FMR's retarder request 0..1",
    "turbo_speed_rpm": "turbocharger shaft speed (physical turbo; 0 with the LOLIMOT model)",
}
_CYLINDER = re.compile(r"^cyl(\d+)_(torque_nm|pulse_width_ms)$")


def signal_description(name: str) -> str:
    """What a signal is ("" for a name the catalogue does not know)."""
    if name in DESCRIPTIONS:
        return DESCRIPTIONS[name]
    match = _CYLINDER.match(name)
    if match:
        what = "indicated torque less friction" if match.group(2) == "torque_nm" else "injection pulse width"
        return f"cylinder {match.group(1)}: {what}"
    return ""
