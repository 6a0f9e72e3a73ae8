"""The bench's I/O frames (hil_io.dbc): what a real bench's I/O boards carry to the vehicle unit FMR.

The analog outputs go at the FMR's ADC resolution (12 bits over 0..5 V, one raw bit per ADC code), so an
FMR that converts them as the builtin one does (`sensors.sample_analog_sensors`' last lines) reads the very
values the builtin FMR reads, with the switches and levers in the same frame; the time frame that drives
lockstep; and the FMR's measurement frames, the decided values the bench records and actuates with full
precision (what XCP DAQ reads from a real ECU), each sent when it changed and at least every 100 ms.

Frames are packed and unpacked as raw integers from bit layouts read once from the DBC (cantools parses
it; the per-frame work is a few shifts, a cantools encode or decode cost about ten times as much), the
measurements as IEEE doubles.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from server.errors import UserInputError
from server.sim.ecu import sensors as sn

HIL_DBC_PATH = Path(__file__).with_name("hil_io.dbc")
ADC_FULL_SCALE = 2**sn.ADC_BITS - 1
# the FMR's inputs among the analog sensors, in HIL_Inputs' first signals' order
FMR_ANALOG_SENSORS = ("pedal", "pedal_redundant", "vehicle_speed_kmh")
TIME, INPUTS, STATUS = "HIL_Time", "HIL_Inputs", "HIL_FmrStatus"
# the FMR's measurement frames (one IEEE double each), bit k of the status frame's measured_mask each
MEASUREMENTS = {
    "HIL_FmrTorqueDemand": "torque_demand_nm",
    "HIL_FmrEngineBrake": "engine_brake_request",
    "HIL_FmrRetarder": "retarder_request",
    "HIL_FmrCruiseSet": "cruise_set_kmh",
    "HIL_FmrSpeedLimit": "speed_limit_kmh",
}
MEASUREMENT_REFRESH_TASKS = 10  # a measurement frame goes at least every 10 tasks (100 ms), else on change
RETARDER_LEVER_SCALE = 0.004
INPUT_AGE_SCALE_S = 1e-4  # HIL_FmrStatus.input_age_ms: 0.1 ms a bit
INPUT_AGE_MAX = 2047  # its 11 bits: a hold this long or longer
TIMEOUT_ATTRIBUTE = "HilTimeoutMs"
ARRIVAL_STAMP_WINDOW_S = 60.0  # a receive stamp older than this, or in the future, is not one
_DOUBLE = struct.Struct("<d")


def adc_voltage_v(code: int) -> float:
    """The volts the ECU computes from an ADC code (as `sensors.sample_analog_sensors` does)."""
    return code * sn.ADC_REFERENCE_V / ADC_FULL_SCALE


def arrival_time_s(message, now_s: float) -> float:
    """When a received frame arrived (epoch seconds): the kernel's receive time stamp where the interface
    gives one (udp_multicast, SocketCAN), else `now_s` (a virtual bus's stamp is the sender's, or 0)."""
    stamp = message.timestamp
    return stamp if 0.0 <= now_s - stamp < ARRIVAL_STAMP_WINDOW_S else now_s


@dataclass(frozen=True)
class HilMessage:
    """One message of hil_io.dbc: its id, period (ms), the timeout the receiver applies (ms, 0: none) and
    its integer signals as (name, start bit, length) in DBC order (none for a measurement's double)."""

    name: str
    frame_id: int
    sender: str
    cycle_time_ms: int
    timeout_ms: int
    fields: tuple[tuple[str, int, int], ...]


class HilIo:
    """Codec for hil_io.dbc: raw integer signals in DBC order (`pack`, `unpack`), doubles for the
    measurements (`pack_double`, `unpack_double`)."""

    def __init__(self, dbc_path: Path = HIL_DBC_PATH) -> None:
        import cantools

        database = cantools.database.load_file(str(dbc_path))
        self.messages: dict[str, HilMessage] = {}
        for m in database.messages:
            timeout = m.dbc.attributes.get(TIMEOUT_ATTRIBUTE) if m.dbc is not None else None
            fields = tuple((s.name, s.start, s.length) for s in m.signals if not s.is_float)
            if any(s.byte_order != "little_endian" or (s.is_signed and not s.is_float) for s in m.signals):
                raise UserInputError(f"{dbc_path.name} {m.name}: only little-endian unsigned integer or "
                                     f"double signals")
            self.messages[m.name] = HilMessage(m.name, m.frame_id, m.senders[0], int(m.cycle_time or 0),
                                               int(timeout.value) if timeout is not None else 0, fields)
        self.ids = {name: message.frame_id for name, message in self.messages.items()}
        self.measurement_ids = {self.ids[name]: signal for name, signal in MEASUREMENTS.items()}
        self._layout = {name: tuple((start, (1 << length) - 1) for _, start, length in message.fields)
                        for name, message in self.messages.items()}
        self._layout_by_id = {self.ids[name]: layout for name, layout in self._layout.items()}

    def pack(self, name: str, raw: tuple[int, ...]) -> bytes:
        """The 8 bytes of message `name` from its raw signal values in DBC order (each within its bits)."""
        word = 0
        for k, ((start, mask), value) in enumerate(zip(self._layout[name], raw, strict=True)):
            if not 0 <= value <= mask:
                field = self.messages[name].fields[k][0]
                raise UserInputError(f"{name}.{field} must be a raw value within [0, {mask}], got {value}")
            word |= value << start
        return word.to_bytes(8, "little")

    def unpack(self, frame_id: int, data: bytes) -> tuple[int, ...]:
        """The raw signal values of a frame of this DBC in DBC order; UserInputError for another id."""
        layout = self._layout_by_id.get(frame_id)
        if layout is None:
            raise UserInputError(f"CAN frame id {frame_id:#x} is not an integer frame of {HIL_DBC_PATH.name}")
        word = int.from_bytes(data, "little")
        return tuple((word >> start) & mask for start, mask in layout)

    @staticmethod
    def pack_double(value: float) -> bytes:
        return _DOUBLE.pack(value)

    @staticmethod
    def unpack_double(data: bytes) -> float:
        return _DOUBLE.unpack(data)[0]
