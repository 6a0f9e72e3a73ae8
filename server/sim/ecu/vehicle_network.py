"""The truck's J1939 vehicle network of a run, from its rows: the engine side (EEC1, EEC2, EEC3, CCVS1,
LFE1, ET1, IC1, ERC1 of the engine retarder; what the vehicle unit FMR and the injection unit PLD know)
and the restbus, the simulated rest of the truck (ETC1, ETC2 and TSC1 from the transmission, EBC1 from the
brakes, ERC1 from the driveline retarder).

Each message goes at its DBC cycle time (GenMsgCycleTime) on the ECU tasks whose time is a whole number
of cycles, with the values of that task's row, stamped with the task's simulated time; TSC1 only while the
gearbox shifts. A frame depends on its own row alone, so a burst of rows gives the very frames a producer
called once per task would (`network_frames` is the same on any split of the rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from server.errors import UserInputError
from server.sim.ecu.j1939 import (
    ADDRESS_DRIVELINE_RETARDER,
    ADDRESS_ENGINE,
    ADDRESS_TRANSMISSION,
    VehicleDbc,
    pack_frames,
    vehicle_dbc,
)
from server.sim.ecu.restbus import (
    MOVING_KMH,
    SHIFT_OVERRIDE_MODE,
    SHIFT_OVERRIDE_PRIORITY,
    SHIFT_TORQUE_LIMIT_PCT,
)
from server.sim.trucks.params import AMBIENT_PRESSURE_BAR, Truck

NA = np.nan  # "not available" on the bus
FUEL_DENSITY_G_L = 832.0  # VECTO's diesel (trip.FUEL_DENSITY_KG_L)
COOLANT_TEMPERATURE_DEGC = 85.0  # the closed loop's constant sensor values (closed_loop.py)
FUEL_TEMPERATURE_DEGC = 40.0
CHARGE_AIR_TEMPERATURE_DEGC = 47.0
KICKDOWN_PEDAL = 0.95  # pedal travel from which the kick-down switch is closed
LOW_IDLE_PEDAL = 0.02  # pedal travel below which the low idle switch is closed
RPM_PER_RAD_S = 30.0 / np.pi
ENGINE_SIDE = ("EEC", "CCVS", "LFE", "ET1", "IC1", "ERC1_ER")  # messages the engine's ECUs send
ROWS_NEEDED = ("time_s", "engine_speed_measured_rpm", "engine_mean_torque_nm", "torque_demand_nm", "pedal",
               "vehicle_speed_kmh", "cruise_set_kmh", "speed_limit_kmh", "brake", "clutch", "clutch_locked",
               "fuel_rate_gph", "charge_air_pressure_bar", "gear", "gearbox_input_speed_rpm",
               "retarder_torque_nm", "retarder_request", "engine_brake_torque_nm", "engine_brake_request")


@dataclass(frozen=True)
class BusFrames:
    """CAN frames in time order: simulated time (s), 29-bit identifiers and 8 data bytes each."""

    time_s: np.ndarray
    can_id: np.ndarray
    data: np.ndarray

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    @staticmethod
    def concatenate(parts: list[BusFrames]) -> BusFrames:
        if not parts:
            return BusFrames(np.zeros(0), np.zeros(0, dtype=np.uint32), np.zeros((0, 8), dtype=np.uint8))
        frames = BusFrames(np.concatenate([p.time_s for p in parts]),
                           np.concatenate([p.can_id for p in parts]), np.concatenate([p.data for p in parts]))
        order = np.argsort(frames.time_s, kind="stable")
        return BusFrames(frames.time_s[order], frames.can_id[order], frames.data[order])


class VehicleNetwork:
    """The J1939 frames a run's rows give (see the module docstring): `frames(rows)` per burst."""

    def __init__(self, truck: Truck, names: tuple[str, ...], task_s: float, dbc: VehicleDbc | None = None,
                 engine_side: bool = True) -> None:
        missing = [n for n in ROWS_NEEDED if n not in names]
        if missing:
            raise UserInputError(f"the vehicle network needs the run's column {missing[0]!r}")
        self.dbc = dbc or vehicle_dbc()
        self.column = {n: names.index(n) for n in ROWS_NEEDED}
        self.task_ms = round(task_s * 1000.0)
        for layout in self.dbc.layouts.values():
            if layout.cycle_ms % self.task_ms:
                raise UserInputError(f"{layout.name}'s cycle {layout.cycle_ms} ms is not a whole number of "
                                     f"ECU tasks of {self.task_ms} ms")
        curves = truck.engine.curves
        self.speed_points_rpm = np.asarray(curves.speed_rpm)
        self.full_load_nm = np.asarray(curves.full_load_torque_nm)
        self.friction_nm = -np.asarray(curves.drag_torque_nm)
        self.reference_torque_nm = float(self.full_load_nm.max())  # SPN 544, engine reference torque
        self.idle_speed_rpm = truck.engine.idle_speed_rpm
        self.ratios = np.array([0.0, *(g.ratio for g in truck.gearbox.gears)])
        self.axle_ratio = truck.axle.ratio
        self.wheel_radius_m = truck.vehicle.dynamic_radius_m
        self.retarder_reference_nm = truck.retarder.max_torque_nm
        self.engine_brake_reference_nm = float(max(truck.engine.engine_brake_torque_nm))
        # the engine side is the FMR's to send when the FMR runs elsewhere (it sends them itself)
        self.messages = [name for name in self.dbc.layouts if name != "DM1"
                         and (engine_side or not name.startswith(ENGINE_SIDE))]
        if self.retarder_reference_nm <= 0.0:
            self.messages.remove("ERC1_RD")
        if self.engine_brake_reference_nm <= 0.0 and "ERC1_ER" in self.messages:
            self.messages.remove("ERC1_ER")

    def frames(self, rows: np.ndarray) -> BusFrames:
        """The frames of the tasks in `rows` (one row per ECU task, the loop's columns), in time order."""
        time_s = rows[:, self.column["time_s"]]
        tick_ms = np.rint(time_s * 1000.0).astype(np.int64)
        values = self.physical_values(rows)
        parts = []
        for name in self.messages:
            layout = self.dbc.layouts[name]
            due = tick_ms % layout.cycle_ms == 0
            if name == "TSC1_TE":
                due &= values["shifting"]
            if not due.any():
                continue
            count = int(due.sum())
            message = {k: np.broadcast_to(v, time_s.shape)[due] for k, v in values[name].items()}
            parts.append(BusFrames(time_s[due], np.full(count, layout.can_id, dtype=np.uint32),
                                   pack_frames(layout, message, count)))
        return BusFrames.concatenate(parts)

    def physical_values(self, rows: np.ndarray) -> dict:
        """Each message's signals in physical units (arrays over the rows, or constants), from the rows."""
        c = {n: rows[:, i] for n, i in self.column.items()}
        speed = c["engine_speed_measured_rpm"]
        reference = self.reference_torque_nm
        friction = np.interp(speed, self.speed_points_rpm, self.friction_nm)
        full_load = np.interp(speed, self.speed_points_rpm, self.full_load_nm)
        torque = c["engine_mean_torque_nm"]
        pedal = c["pedal"]
        gear = np.rint(c["gear"]).astype(np.int64)
        vehicle_kmh = c["vehicle_speed_kmh"]
        shifting = (gear == 0) & (vehicle_kmh > MOVING_KMH)
        cruise = c["cruise_set_kmh"] > 0.0
        fuel_l_h = c["fuel_rate_gph"] / FUEL_DENSITY_G_L
        input_rpm = c["gearbox_input_speed_rpm"]
        output_rpm = vehicle_kmh / 3.6 / self.wheel_radius_m * self.axle_ratio * RPM_PER_RAD_S
        torque_mode = np.where(shifting, 6, np.where(cruise & (pedal < LOW_IDLE_PEDAL), 2,
                                                     np.where(pedal >= LOW_IDLE_PEDAL, 1, 0)))
        slip = np.where(c["clutch_locked"] > 0.5, 0.0,
                        np.clip((speed - input_rpm) / np.maximum(speed, 1.0), 0.0, 1.0) * 100.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            economy = np.where(fuel_l_h > 0.0, vehicle_kmh / fuel_l_h, NA)
            load = np.where(full_load > 0.0, np.maximum(torque, 0.0) / full_load * 100.0, NA)
        engine_brake = self.engine_brake_reference_nm or 1.0
        retarder = self.retarder_reference_nm or 1.0
        return {
            "shifting": shifting,
            "EEC1": {"EngineTorqueMode": torque_mode,
                     "DriversDemandEngPercentTorque": (c["torque_demand_nm"] + friction) / reference * 100.0,
                     "ActualEngPercentTorque": (torque + friction) / reference * 100.0,
                     "EngineSpeed": speed,
                     "SrcAddrssOfCtrllngDvcForEngCtrl": np.where(shifting, ADDRESS_TRANSMISSION,
                                                                 ADDRESS_ENGINE),
                     "EngineStarterMode": 0.0},
            "EEC2": {"AccelPedal1LowIdleSwitch": (pedal < LOW_IDLE_PEDAL).astype(float),
                     "AccelPedalKickdownSwitch": (pedal >= KICKDOWN_PEDAL).astype(float),
                     "RoadSpeedLimitStatus": np.where(vehicle_kmh >= c["speed_limit_kmh"] - 1.0, 0.0, 1.0),
                     "AccelPedalPos1": pedal * 100.0,
                     "EngPercentLoadAtCurrentSpeed": load,
                     "ActMaxAvailEngPercentTorque": full_load / reference * 100.0},
            "EEC3": {"NominalFrictionPercentTorque": friction / reference * 100.0,
                     "EngsDesiredOperatingSpeed": self.idle_speed_rpm},
            "CCVS1": {"ParkingBrakeSwitch": 0.0, "WheelBasedVehicleSpeed": vehicle_kmh,
                      "CruiseCtrlActive": cruise.astype(float),
                      "CruiseCtrlEnableSwitch": cruise.astype(float),
                      "BrakeSwitch": (c["brake"] > 0.0).astype(float),
                      "ClutchSwitch": (c["clutch_locked"] < 0.5).astype(float),
                      "CruiseCtrlSetSwitch": 0.0, "CruiseCtrlCoastSwitch": 0.0, "CruiseCtrlResumeSwitch": 0.0,
                      "CruiseCtrlAccelerateSwitch": 0.0,
                      "CruiseCtrlSetSpeed": np.where(cruise, c["cruise_set_kmh"], NA),
                      "PtoGovernorState": 31.0, "CruiseCtrlStates": cruise.astype(float)},
            "LFE1": {"EngineFuelRate": fuel_l_h, "EngInstantaneousFuelEconomy": economy},
            "ET1": {"EngCoolantTemp": COOLANT_TEMPERATURE_DEGC, "EngFuelTemp1": FUEL_TEMPERATURE_DEGC},
            "IC1": {"EngIntakeManifold1Press": np.maximum(c["charge_air_pressure_bar"] - AMBIENT_PRESSURE_BAR,
                                                          0.0) * 100.0,
                    "EngIntakeManifold1Temp": CHARGE_AIR_TEMPERATURE_DEGC,
                    "EngAirInletPress": AMBIENT_PRESSURE_BAR * 100.0},
            "ERC1_ER": {"RetarderTorqueMode": (c["engine_brake_request"] > 0.0).astype(float),
                        "ActualRetarderPercentTorque": -np.abs(c["engine_brake_torque_nm"]) / engine_brake
                        * 100.0,
                        "IntendedRetarderPercentTorque": -c["engine_brake_request"] * 100.0,
                        "SrcAddrssOfCtrllngDvcFrRtrdrCtrl": float(ADDRESS_ENGINE),
                        "DrvrsDmandRetarderPercentTorque": -c["engine_brake_request"] * 100.0},
            "ETC1": {"TransDrivelineEngaged": ((gear > 0) & (c["clutch_locked"] > 0.5)).astype(float),
                     "TorqueConverterLockupEngaged": NA, "TransShiftInProcess": shifting.astype(float),
                     "TransOutputShaftSpeed": output_rpm, "PercentClutchSlip": slip,
                     "TransInputShaftSpeed": input_rpm,
                     "SrcAddrssOfCtrllngDvcForTrnsCtrl": float(ADDRESS_TRANSMISSION)},
            "ETC2": {"TransSelectedGear": gear.astype(float),
                     "TransActualGearRatio": np.where(gear > 0, self.ratios[np.clip(gear, 0, None)], NA),
                     "TransCurrentGear": gear.astype(float)},
            "TSC1_TE": {"EngOverrideCtrlMode": float(SHIFT_OVERRIDE_MODE), "EngRqedSpeedCtrlConditions": 0.0,
                        "OverrideCtrlModePriority": float(SHIFT_OVERRIDE_PRIORITY),
                        "EngRqedSpeed_SpeedLimit": NA, "EngRqedTorque_TorqueLimit": SHIFT_TORQUE_LIMIT_PCT},
            "EBC1": {"ASREngCtrlActive": 0.0, "ASRBrakeCtrlActive": 0.0, "AntiLockBrakingActive": 0.0,
                     "EBSBrakeSwitch": (c["brake"] > 0.0).astype(float), "BrakePedalPos": c["brake"] * 100.0,
                     "EngRetarderSelection": c["engine_brake_request"] * 100.0},
            "ERC1_RD": {"RetarderTorqueMode": (c["retarder_request"] > 0.0).astype(float),
                        "ActualRetarderPercentTorque": -np.abs(c["retarder_torque_nm"]) / retarder * 100.0,
                        "IntendedRetarderPercentTorque": -c["retarder_request"] * 100.0,
                        "SrcAddrssOfCtrllngDvcFrRtrdrCtrl": float(ADDRESS_DRIVELINE_RETARDER),
                        "DrvrsDmandRetarderPercentTorque": -c["retarder_request"] * 100.0},
        }

