"""The transmission's frames the vehicle unit FMR reads on the live vehicle network (J1939,
j1939_vehicle.dbc): ETC2 (selected and current gear, actual ratio) every 100 ms, and TSC1 to engine #1
every 10 ms while the gearbox shifts (speed/torque limit control, torque limit 0 % of the reference
torque: the torque interruption an automated gearbox asks of the engine), from transmission #1 (source
address 3).

With the FMR elsewhere (`--ecu process|external`) the bench sends them on the FMR's bus (`TransmissionFrames`)
and the FMR reads them (`TransmissionReader`); the builtin FMR gets the same two values without a bus
(`shift_override`, and ETC2's gear at ETC2's instants, `Fmr.receive_gear`), so a lockstep `process` run
equals the builtin one. A shift is a gear change while the truck moves (`loop.periods.gearbox_shifting`):
engaging the start gear at standstill with the clutch open asks nothing of the engine. The shift's torque
limit is a whole percent, so TSC1's 1 %/bit carries it exactly.
"""

from __future__ import annotations

import numpy as np

from server.errors import UserInputError
from server.sim.ecu import fmr as fm
from server.sim.ecu.frames import task_steps
from server.sim.ecu.j1939 import MessageLayout, VehicleDbc, message_key, pack_frames, vehicle_dbc

ETC2, TSC1 = "ETC2", "TSC1_TE"
MOVING_KMH = 0.5  # a gear change above this speed is a shift (TSC1); below it a start gear engaged standing
SHIFT_OVERRIDE_MODE = fm.TSC1_SPEED_TORQUE_LIMIT
SHIFT_TORQUE_LIMIT_PCT = 0.0  # indicated torque: the engine holds its own friction, the driveline gets none
SHIFT_OVERRIDE_PRIORITY = 1  # SPN 897: high (a shift is the transmission's)
J1939_BYTE_VALID_MAX = 250  # a one-byte parameter above this is an error or "not available" (J1939-71)
TSC1_TIMEOUT_PERIODS = 3  # free-running: an override ends after this many TSC1 periods with none


def shift_override(shifting: bool) -> tuple[int, float]:
    """(override control mode, torque limit %) the transmission asks of the engine: its shift's while it
    shifts, none otherwise (what the builtin FMR reads where the others read TSC1)."""
    return (SHIFT_OVERRIDE_MODE, SHIFT_TORQUE_LIMIT_PCT) if shifting else (fm.TSC1_NO_OVERRIDE, 0.0)


def _raw_field(layout: MessageLayout, name: str) -> tuple[int, int, float, float]:
    """(start bit, mask, factor, offset) of signal `name` of `layout`."""
    (signal,) = [s for s in layout.signals if s.name == name]
    return signal.start, (1 << signal.length) - 1, signal.factor, signal.offset


class TransmissionFrames:
    """The bench's transmission on the FMR's bus: `frames(step, gear, selected_gear, shifting)` gives the
    (29-bit id, 8 bytes) due at that step, ETC2 at its cycle and TSC1 at its cycle while the gearbox shifts.
    ETC2's current gear is the engaged one (0 while the shift has the gearbox in neutral), its selected gear
    the one the shift goes to (SPN 524), else the engaged one."""

    def __init__(self, gear_ratios: np.ndarray, step_s: float, dbc: VehicleDbc | None = None) -> None:
        dbc = dbc or vehicle_dbc()
        self.etc2, self.tsc1 = dbc.layouts[ETC2], dbc.layouts[TSC1]
        if self.etc2.cycle_ms != round(fm.ETC2_CYCLE_S * 1000):
            raise UserInputError(f"ETC2's cycle in the DBC ({self.etc2.cycle_ms} ms) is not the FMR's "
                                 f"{fm.ETC2_CYCLE_S * 1000:g} ms")
        self.etc2_period_steps = task_steps(self.etc2.cycle_ms / 1000.0, step_s, "ETC2's cycle")
        self.tsc1_period_steps = task_steps(self.tsc1.cycle_ms / 1000.0, step_s, "TSC1's cycle")
        self.ratios = np.asarray(gear_ratios, dtype=np.float64)  # [0] for neutral, then gear 1, 2 ...
        self._etc2: dict[tuple[int, int], bytes] = {}
        mode, torque_pct = shift_override(True)
        self._tsc1 = pack_frames(self.tsc1, {  # the shift's request: the same every time
            "EngOverrideCtrlMode": float(mode), "EngRqedSpeedCtrlConditions": 0.0,
            "OverrideCtrlModePriority": float(SHIFT_OVERRIDE_PRIORITY), "EngRqedSpeed_SpeedLimit": np.nan,
            "EngRqedTorque_TorqueLimit": torque_pct}, 1)[0].tobytes()

    def frames(self, step: int, gear: int, selected_gear: int, shifting: bool) -> list[tuple[int, bytes]]:
        out = []
        if step % self.etc2_period_steps == 0:
            out.append((self.etc2.can_id, self._etc2_data(gear, selected_gear)))
        if shifting and step % self.tsc1_period_steps == 0:
            out.append((self.tsc1.can_id, self._tsc1))
        return out

    def _etc2_data(self, gear: int, selected_gear: int) -> bytes:
        """ETC2's bytes for an engaged and a selected gear (packed once per pair: a task's frames cost a
        dictionary look-up)."""
        data = self._etc2.get((gear, selected_gear))
        if data is None:
            ratio = self.ratios[gear] if 0 < gear < self.ratios.size else np.nan
            values = {"TransSelectedGear": float(selected_gear), "TransActualGearRatio": ratio,
                      "TransCurrentGear": float(gear)}
            data = self._etc2[gear, selected_gear] = pack_frames(self.etc2, values, 1)[0].tobytes()
        return data


class TransmissionReader:
    """The FMR's side: ETC2's current gear and TSC1's override mode and torque from received frames (a raw
    bit read per one-byte field; "not available" gear or torque is no gear known / no override)."""

    def __init__(self, dbc: VehicleDbc | None = None) -> None:
        dbc = dbc or vehicle_dbc()
        etc2, tsc1 = dbc.layouts[ETC2], dbc.layouts[TSC1]
        self._names = {message_key(etc2.can_id): ETC2, message_key(tsc1.can_id): TSC1}
        self.tsc1_cycle_s = tsc1.cycle_ms / 1000.0
        self._gear = _raw_field(etc2, "TransCurrentGear")
        self._mode = _raw_field(tsc1, "EngOverrideCtrlMode")
        self._torque = _raw_field(tsc1, "EngRqedTorque_TorqueLimit")

    def message(self, can_id: int) -> str | None:
        """ETC2 or TSC1_TE for a frame of either at any priority, else None."""
        return self._names.get(message_key(can_id))

    @staticmethod
    def _value(field: tuple[int, int, float, float], word: int) -> float | None:
        start, mask, factor, offset = field
        raw = (word >> start) & mask
        return None if raw > J1939_BYTE_VALID_MAX else raw * factor + offset

    def gear(self, data: bytes) -> int | None:
        """ETC2's current gear (None: not available)."""
        value = self._value(self._gear, int.from_bytes(data, "little"))
        return None if value is None else int(value)

    def override(self, data: bytes) -> tuple[int, float]:
        """TSC1's (override control mode, torque %); no override when the torque is not available."""
        word = int.from_bytes(data, "little")
        mode = int((word >> self._mode[0]) & self._mode[1])
        torque = self._value(self._torque, word)
        return (fm.TSC1_NO_OVERRIDE, 0.0) if torque is None else (mode, torque)
