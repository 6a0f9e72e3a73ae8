"""SAE J1939 on the bench's vehicle network: 29-bit identifiers (priority, PGN, source and destination
address), the standard source addresses, and the vehicle DBC (`j1939_vehicle.dbc`) packed column-wise.

`pack_frames` turns arrays of physical values into frame bytes for many instants at once (numpy, from the
DBC's own bit layouts), so a run's whole network costs a few array operations per burst of rows; cantools
reads the same bytes back. As J1939-71 asks, bits no signal uses are sent as 1s and a value the bench does
not have (NaN) as "not available" (all 1s in the signal's bits).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from server.errors import UserInputError

VEHICLE_DBC_PATH = Path(__file__).with_name("j1939_vehicle.dbc")
GLOBAL_ADDRESS = 255
# J1939's preferred source addresses of the units on the bench's vehicle network
ADDRESS_ENGINE = 0
ADDRESS_TRANSMISSION = 3
ADDRESS_BRAKES = 11
ADDRESS_ENGINE_RETARDER = 15
ADDRESS_DRIVELINE_RETARDER = 16
ADDRESS_INSTRUMENT_CLUSTER = 23
ADDRESS_NAMES = {ADDRESS_ENGINE: "engine #1", ADDRESS_TRANSMISSION: "transmission #1",
                 ADDRESS_BRAKES: "brakes - system controller", ADDRESS_ENGINE_RETARDER: "retarder - engine",
                 ADDRESS_DRIVELINE_RETARDER: "retarder - driveline",
                 ADDRESS_INSTRUMENT_CLUSTER: "instrument cluster #1", GLOBAL_ADDRESS: "global"}
PDU2_FIRST_PF = 240  # PDU format from 240 on: broadcast, the low byte is a group extension
PRIORITY_BITS = 0x7 << 26  # an identifier's priority, bits 26-28


def message_key(can_id: int) -> int:
    """A 29-bit identifier without its priority: the PGN and addresses, which name the message
    (J1939-21: a receiver takes a message at any priority)."""
    return can_id & ~PRIORITY_BITS


@dataclass(frozen=True)
class J1939Id:
    """The fields of a 29-bit J1939 identifier."""

    priority: int
    pgn: int
    source: int
    destination: int  # GLOBAL_ADDRESS for a PDU2 (broadcast) PGN


def frame_id(priority: int, pgn: int, source: int, destination: int = GLOBAL_ADDRESS) -> int:
    """The 29-bit identifier of a parameter group from `source` (to `destination` for a PDU1 PGN)."""
    if not (0 <= priority <= 7 and 0 <= pgn < 1 << 18 and 0 <= source <= 255 and 0 <= destination <= 255):
        raise UserInputError(f"J1939 id: priority 0..7, PGN 0..262143, addresses 0..255, got priority "
                             f"{priority}, PGN {pgn}, source {source}, destination {destination}")
    if (pgn >> 8) & 0xFF < PDU2_FIRST_PF:
        pgn = (pgn & 0x3FF00) | destination
    return (priority << 26) | (pgn << 8) | source


def parse_id(can_id: int) -> J1939Id:
    """Priority, PGN, source and destination of a 29-bit identifier."""
    priority = (can_id >> 26) & 0x7
    pdu_format = (can_id >> 16) & 0xFF
    pdu_specific = (can_id >> 8) & 0xFF
    page = (can_id >> 24) & 0x3
    if pdu_format < PDU2_FIRST_PF:
        return J1939Id(priority, (page << 16) | (pdu_format << 8), can_id & 0xFF, pdu_specific)
    return J1939Id(priority, (page << 16) | (pdu_format << 8) | pdu_specific, can_id & 0xFF, GLOBAL_ADDRESS)


@dataclass(frozen=True)
class SignalLayout:
    """Where one signal sits (little-endian bit start and length, J1939 byte order) and its scaling."""

    name: str
    start: int
    length: int
    factor: float
    offset: float
    minimum: float
    maximum: float


@dataclass(frozen=True)
class MessageLayout:
    name: str
    can_id: int
    cycle_ms: int
    signals: tuple[SignalLayout, ...]


class VehicleDbc:
    """j1939_vehicle.dbc through cantools: its messages' layouts, rates and ids."""

    def __init__(self, dbc_path: Path = VEHICLE_DBC_PATH) -> None:
        import cantools

        self.database = cantools.database.load_file(str(dbc_path))
        self.layouts: dict[str, MessageLayout] = {}
        for m in self.database.messages:
            if m.protocol != "j1939" or not m.is_extended_frame:
                raise UserInputError(f"{dbc_path.name}: message {m.name} must be a J1939 (29-bit) group")
            signals = []
            for s in m.signals:
                if s.byte_order != "little_endian" or s.is_signed:
                    raise UserInputError(f"{dbc_path.name}: {m.name}.{s.name} must be unsigned, J1939 order")
                signals.append(SignalLayout(s.name, s.start, s.length, float(s.scale), float(s.offset),
                                            float(s.minimum), float(s.maximum)))
            self.layouts[m.name] = MessageLayout(m.name, m.frame_id, int(m.cycle_time or 0), tuple(signals))

    def decode(self, can_id: int, data: bytes) -> tuple[str, dict[str, float]]:
        """(message name, physical values) of a frame of this DBC."""
        message = self.database.get_message_by_frame_id(can_id)
        return message.name, message.decode(bytes(data), decode_choices=False)


@functools.cache
def vehicle_dbc() -> VehicleDbc:
    return VehicleDbc()


def pack_frames(layout: MessageLayout, values: dict[str, np.ndarray], count: int) -> np.ndarray:
    """`count` frames of `layout` as a (count, 8) uint8 array from physical values per signal (rounded to
    the nearest bit, clipped to the signal's range; NaN or a signal not given: not available)."""
    words = np.full(count, np.uint64(0xFFFF_FFFF_FFFF_FFFF), dtype=np.uint64)
    for s in layout.signals:
        if s.name not in values:
            continue
        physical = np.broadcast_to(np.asarray(values[s.name], dtype=np.float64), (count,))
        all_ones = (1 << s.length) - 1
        raw = np.rint((np.clip(physical, s.minimum, s.maximum) - s.offset) / s.factor)
        raw = np.where(np.isnan(physical), all_ones, raw).astype(np.uint64)
        mask = np.uint64(all_ones << s.start)
        words = (words & ~mask) | (raw << np.uint64(s.start))
    return words.astype("<u8").view(np.uint8).reshape(count, 8)


# an extended data frame with 8 bytes: SOF, 11+18 id bits, SRR, IDE, RTR, r1, r0, DLC 4, 64 data, CRC 15,
# CRC and ACK delimiters, ACK, EOF 7 and the 3-bit interframe space; stuff bits (one after five equal bits,
# SOF to CRC: 118 bits) add at most 29
FRAME_BITS = 131
FRAME_BITS_WORST_STUFFING = FRAME_BITS + (118 - 1) // 4
J1939_BITRATES = (250_000, 500_000)  # J1939-11/-14 (and -15: 250 kbit/s)
SHIFT_ONLY = ("TSC1_TE",)  # sent only while the gearbox shifts


def vehicle_network_load(dbc: VehicleDbc | None = None) -> dict:
    """The vehicle network's load at its standard rates: frames per second, kbit/s and percent of 250 and
    500 kbit/s, with no stuff bits and with the worst case of them, steadily and while the gearbox shifts
    (TSC1 on top). A DM1 BAM (more than one DTC) adds a few frames a second, left out."""
    layouts = (dbc or vehicle_dbc()).layouts.values()
    steady = sum(1000.0 / m.cycle_ms for m in layouts if m.name not in SHIFT_ONLY)
    shifting = steady + sum(1000.0 / m.cycle_ms for m in layouts if m.name in SHIFT_ONLY)
    out = {"frame_bits": FRAME_BITS, "frame_bits_worst_stuffing": FRAME_BITS_WORST_STUFFING}
    for case, frames_per_s in (("steady", steady), ("while_shifting", shifting)):
        figures = {"frames_per_s": frames_per_s}
        for bits_name, bits in (("", FRAME_BITS), ("_worst_stuffing", FRAME_BITS_WORST_STUFFING)):
            figures[f"kbit_per_s{bits_name}"] = frames_per_s * bits / 1000.0
            for rate in J1939_BITRATES:
                figures[f"percent_of_{rate // 1000}k{bits_name}"] = 100.0 * frames_per_s * bits / rate
        out[case] = figures
    return out
