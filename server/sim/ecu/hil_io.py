"""The bench's I/O frames (hil_io.dbc): what a real bench's I/O boards carry to the vehicle unit FMR.

The analog outputs go at the FMR's ADC resolution (12 bits over 0..5 V, one raw bit per ADC code), so an
FMR that converts them as the builtin one does (`sensors.sample_analog_sensors`' last lines) reads the very
values the builtin FMR reads; switches and levers as they are; the time frame that drives lockstep; and the
FMR's measurement frames, the decided values the bench records and actuates with full precision (what XCP
DAQ reads from a real ECU). Frames are packed and unpacked by cantools from the DBC.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

from server.errors import UserInputError
from server.sim.ecu import sensors as sn

HIL_DBC_PATH = Path(__file__).with_name("hil_io.dbc")
ADC_FULL_SCALE = 2**sn.ADC_BITS - 1
# the FMR's inputs among the analog sensors, in HIL_AnalogInputs' signal order
FMR_ANALOG_SENSORS = ("pedal", "pedal_redundant", "vehicle_speed_kmh")
ANALOG_SIGNALS = ("pedal_track1_v", "pedal_track2_v", "vehicle_speed_sensor_v")
# the FMR's measurement frames (one IEEE double each) and the status frame that closes its task
MEASUREMENTS = {
    "HIL_FmrTorqueDemand": "torque_demand_nm",
    "HIL_FmrEngineBrake": "engine_brake_request",
    "HIL_FmrRetarder": "retarder_request",
    "HIL_FmrCruiseSet": "cruise_set_kmh",
    "HIL_FmrSpeedLimit": "speed_limit_kmh",
}
STATUS = "HIL_FmrStatus"
TIMEOUT_ATTRIBUTE = "HilTimeoutMs"


def adc_voltage_v(code: int) -> float:
    """The volts the ECU computes from an ADC code (as `sensors.sample_analog_sensors` does)."""
    return code * sn.ADC_REFERENCE_V / ADC_FULL_SCALE


@dataclass(frozen=True)
class HilMessage:
    """One message of hil_io.dbc: its id, period (ms) and the timeout the receiver applies (ms, 0: none)."""

    name: str
    frame_id: int
    sender: str
    cycle_time_ms: int
    timeout_ms: int


class HilIo:
    """Codec for hil_io.dbc (cantools): raw values for the analog codes and the switches, physical values
    for the measurements."""

    def __init__(self, dbc_path: Path = HIL_DBC_PATH) -> None:
        import cantools

        self.database = cantools.database.load_file(str(dbc_path))
        self._by_name = {m.name: m for m in self.database.messages}
        self._by_id = {m.frame_id: m for m in self.database.messages}
        self.messages = {}
        for m in self.database.messages:
            timeout = m.dbc.attributes.get(TIMEOUT_ATTRIBUTE) if m.dbc is not None else None
            self.messages[m.name] = HilMessage(m.name, m.frame_id, m.senders[0], int(m.cycle_time or 0),
                                               int(timeout.value) if timeout is not None else 0)
        self.ids = {name: message.frame_id for name, message in self.messages.items()}

    @functools.cached_property
    def measurement_ids(self) -> dict[int, str]:
        """Frame id -> signal name of each measurement frame."""
        return {self.ids[name]: signal for name, signal in MEASUREMENTS.items()}

    def encode(self, name: str, values: dict[str, float], scaling: bool = True) -> bytes:
        """The bytes of message `name` (every signal given; raw values with `scaling=False`)."""
        return bytes(self._by_name[name].encode(values, scaling=scaling, strict=False))

    def decode(self, frame_id: int, data: bytes, scaling: bool = True) -> tuple[str, dict[str, float]]:
        """(message name, values) of a frame of this DBC; UserInputError for another id."""
        message = self._by_id.get(frame_id)
        if message is None:
            raise UserInputError(f"CAN frame id {frame_id:#x} is not in {HIL_DBC_PATH.name}")
        return message.name, message.decode(bytes(data), scaling=scaling, decode_choices=False)

    def knows(self, frame_id: int) -> bool:
        return frame_id in self._by_id
