"""What the cockpit's vehicle-network panel shows: each J1939 parameter group seen on a live run's vehicle
network (the bench's own frames, and on a live bus what other nodes sent and the bench answered) with its
name, PGN, source and destination, count, rate in simulated time and its latest data decoded with the
vehicle DBC's units (None where the bits are all 1s: "not available", J1939-71); a DM1 or DM2 (a BAM
reassembled) with its DTCs as SPN/FMI and their text.

`note` takes a burst's frames with numpy (the last frame and the count of each identifier), so a run in
fast mode pays a few array operations per burst; decoding happens only when the panel asks (`view`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from server.sim.ecu.dm import (
    FMI_TEXT,
    PGN_ACKNOWLEDGEMENT,
    PGN_DM1,
    PGN_DM2,
    PGN_DM3,
    PGN_DM11,
    PGN_REQUEST,
    PGN_TP_CM,
    PGN_TP_DT,
    SPN_TEXT,
    TP_CM_BAM,
)
from server.sim.ecu.j1939 import ADDRESS_NAMES, VehicleDbc, frame_id, parse_id, vehicle_dbc

PGN_ADDRESS_CLAIMED = 60928
GROUP_NAMES = {PGN_REQUEST: "Request", PGN_ACKNOWLEDGEMENT: "Acknowledgement", PGN_TP_CM: "TP.CM",
               PGN_TP_DT: "TP.DT", PGN_ADDRESS_CLAIMED: "Address claimed", PGN_DM1: "DM1", PGN_DM2: "DM2",
               PGN_DM3: "DM3", PGN_DM11: "DM11"}
DTC_GROUPS = (PGN_DM1, PGN_DM2)
TP_FORMATS = (PGN_TP_CM >> 8, PGN_TP_DT >> 8)


@dataclass
class Seen:
    """One identifier's account: how many frames, the first and last simulated instants, the last data."""

    count: int
    first_s: float
    last_s: float
    data: bytes


@dataclass
class Bam:
    pgn: int
    size: int
    packets: int
    received: dict[int, bytes]


class VehicleMonitor:
    """See the module docstring."""

    def __init__(self, dbc: VehicleDbc | None = None) -> None:
        self.dbc = dbc or vehicle_dbc()
        self.by_id = {m.frame_id: m for m in self.dbc.database.messages}
        self.by_pgn = {parse_id(m.frame_id).pgn: m for m in self.dbc.database.messages}  # another source's
        self.seen: dict[int, Seen] = {}
        self._bams: dict[int, Bam] = {}  # source -> the BAM it is sending

    def note(self, time_s: np.ndarray, can_id: np.ndarray, data: list[bytes] | np.ndarray) -> None:
        """A burst's frames in time order (8 bytes each as an (n, 8) array, or a list of byte strings)."""
        if len(time_s) == 0:
            return
        ids, first_index, counts = np.unique(can_id, return_index=True, return_counts=True)
        last_index = len(can_id) - 1 - np.unique(can_id[::-1], return_index=True)[1]
        for i, n, first, last in zip(ids.tolist(), counts.tolist(), first_index.tolist(),
                                     last_index.tolist(), strict=True):
            self._add(i, n, float(time_s[first]), float(time_s[last]), bytes(data[last]))
        transport = np.flatnonzero(np.isin((np.asarray(can_id) >> 16) & 0xFF, TP_FORMATS))
        for k in transport.tolist():
            self._transport(float(time_s[k]), int(can_id[k]), bytes(data[k]))

    def note_frames(self, frames: list[tuple[float, int, bytes]]) -> None:
        """Frames as (simulated time, id, data) tuples (a live bus's, in time order)."""
        if frames:
            self.note(np.array([f[0] for f in frames]), np.array([f[1] for f in frames], dtype=np.uint32),
                      [f[2] for f in frames])

    def _add(self, can_id: int, count: int, first_s: float, last_s: float, data: bytes) -> None:
        seen = self.seen.get(can_id)
        if seen is None:
            self.seen[can_id] = Seen(count, first_s, last_s, data)
        else:
            seen.count += count
            seen.last_s, seen.data = last_s, data

    def _transport(self, time_s: float, can_id: int, data: bytes) -> None:
        """A BAM's announcement and packets; once whole, the group counts as a frame of its own PGN."""
        j = parse_id(can_id)
        if j.pgn == PGN_TP_CM and len(data) == 8 and data[0] == TP_CM_BAM:
            self._bams[j.source] = Bam(data[5] | data[6] << 8 | data[7] << 16, data[1] | data[2] << 8,
                                       data[3], {})
        elif j.pgn == PGN_TP_DT and j.source in self._bams and len(data) >= 2:
            bam = self._bams[j.source]
            bam.received[data[0]] = data[1:8]
            if len(bam.received) == bam.packets:
                del self._bams[j.source]
                payload = b"".join(bam.received[n] for n in sorted(bam.received))[:bam.size]
                self._add(frame_id(6, bam.pgn, j.source), 1, time_s, time_s, payload)

    def view(self) -> list[dict]:
        """Every parameter group seen, by source and PGN, decoded (see the module docstring)."""
        out = []
        for can_id, seen in sorted(self.seen.items(), key=lambda kv: (kv[0] & 0xFF, parse_id(kv[0]).pgn)):
            j = parse_id(can_id)
            message = self.by_id.get(can_id) or self.by_pgn.get(j.pgn)
            name = message.name if message is not None else GROUP_NAMES.get(j.pgn, "unknown")
            span_s = seen.last_s - seen.first_s
            row = {"name": name, "id": f"0x{can_id:08X}", "pgn": j.pgn, "priority": j.priority,
                   "source": j.source, "source_name": ADDRESS_NAMES.get(j.source, ""),
                   "destination": j.destination, "destination_name": ADDRESS_NAMES.get(j.destination, ""),
                   "count": seen.count, "rate_hz": (seen.count - 1) / span_s if span_s > 0 else None,
                   "last_s": seen.last_s, "data": seen.data.hex(), "signals": [], "dtcs": None}
            if j.pgn in DTC_GROUPS:
                row["dtcs"] = decode_dtcs(seen.data)
            elif message is not None and len(seen.data) == 8:
                row["signals"] = decode_signals(message, seen.data)
            out.append(row)
        return out


def decode_signals(message, data: bytes) -> list[dict]:
    """A message's signals with their units; None for a signal of all 1s ("not available")."""
    values = message.decode(data, decode_choices=False)
    raw = message.decode(data, decode_choices=False, scaling=False)
    return [{"name": s.name, "unit": s.unit or "",
             "value": None if s.length > 1 and raw[s.name] == (1 << s.length) - 1 else float(values[s.name])}
            for s in message.signals]


def decode_dtcs(payload: bytes) -> list[dict]:
    """A DM1's or DM2's DTCs (after the lamp and flash bytes, four bytes each), the "none" entry left out."""
    dtcs = []
    for k in range(2, len(payload) - 3, 4):
        b = payload[k:k + 4]
        spn = b[0] | b[1] << 8 | (b[2] & 0xE0) << 11
        fmi = b[2] & 0x1F
        if spn == 0 and fmi == 0 or b == b"\xff\xff\xff\xff":
            continue
        text = f"{SPN_TEXT.get(spn, f'SPN {spn}')}: {FMI_TEXT.get(fmi, f'FMI {fmi}')}"
        dtcs.append({"spn": spn, "fmi": fmi, "occurrences": b[3] & 0x7F, "text": text})
    return dtcs


def filtered(rows: list[dict], source: int | None, pgn: int | None) -> list[dict]:
    """The rows of one source address and / or one PGN (None: any)."""
    return [r for r in rows if (source is None or r["source"] == source) and (pgn is None or r["pgn"] == pgn)]

