"""The CAN frames the two ECU units send (their signals in the DBC's order) and the tasks' periods in
whole base steps, shared by FMR and PLD: each unit writes its own frames and checks the other's."""

from __future__ import annotations

import numpy as np

from server.errors import UserInputError
from server.sim.ecu.can_bus import TruckCan

# frames the PLD sends and their signal order
PLD_FRAMES = {
    "PLD_EngineState": ("engine_speed_rpm", "engine_torque_nm", "injection_quantity_mg", "smoke_limited",
                        "full_load_limited", "idle_governor_active", "engine_brake_active", "state_counter"),
    "PLD_EngineSensors": ("charge_air_pressure_bar", "fuel_temperature_degc", "coolant_temperature_degc",
                          "charge_air_temperature_degc", "pulse_width_ms"),
    "PLD_Diagnostics": ("active_dtc_count", "latest_dtc_code", "limp_home", "injector_fault_mask"),
}

# frames the FMR sends (rows of `Fmr.sends`: layout row, period steps) and their signal order
FMR_FRAMES = {
    "FMR_EngineRequest": ("torque_demand_nm", "engine_speed_reference_rpm", "engine_brake_request",
                          "retarder_request", "torque_reduction_request", "request_counter"),
    "FMR_VehicleState": ("vehicle_speed_kmh", "speed_limit_kmh", "cruise_set_kmh", "cruise_state",
                         "pto_active", "limp_home"),
    "FMR_Diagnostics": ("active_dtc_count", "latest_dtc_code", "limp_home"),
}


def task_steps(task_s: float, step_s: float, name: str) -> int:
    """A task period in whole base steps (so nothing drifts), or a UserInputError naming the field."""
    steps = round(task_s / step_s)
    if steps < 1 or abs(steps * step_s - task_s) > 1e-9 * task_s:
        raise UserInputError(f"{name}={task_s:g} s must be a whole number of base steps of {step_s:g} s")
    return steps


def frame_sends(codec: TruckCan, step_s: float, frames: dict[str, tuple[str, ...]]) -> np.ndarray:
    """Rows (layout row, period steps, latency steps) of the frames a unit sends, in `frames` order; the DBC
    must carry exactly these signals in this order (the frame kernels write them so)."""
    timing = codec.timing(step_s)
    rows = []
    for name, signals in frames.items():
        if codec.signal_names(name) != signals:
            raise UserInputError(f"CAN message {name} in the DBC must carry {list(signals)}, "
                                 f"got {list(codec.signal_names(name))}")
        rows.append((codec.index[name], timing[name].period_steps, timing[name].latency_steps))
    return np.array(rows, dtype=np.int64)
