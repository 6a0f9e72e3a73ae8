"""J1939-73 diagnostics of the bench's ECU on the vehicle network: the bench's DTCs as SPN and FMI, DM1
(active DTCs with lamps and occurrence counts) every second and on change, as one frame for at most one
DTC and as a BAM (J1939-21 TP.CM + TP.DT, broadcast) for more; DM2 (previously active DTCs) and the
acknowledgement (J1939-21 PGN 59392) that answer requests.

Each DTC record names the input it is on (`source`) and the check that confirmed it; the SPN is that
part's and the FMI says what the check saw (`dtc_spn_fmi`; the table is in README "J1939 diagnostics").
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from server.sim.ecu.j1939 import ADDRESS_ENGINE, GLOBAL_ADDRESS, frame_id

PGN_DM1 = 65226
PGN_DM2 = 65227
PGN_DM3 = 65228
PGN_DM11 = 65235
PGN_REQUEST = 59904
PGN_ACKNOWLEDGEMENT = 59392
ACK_POSITIVE, ACK_NEGATIVE = 0, 1
PGN_TP_CM = 60416
PGN_TP_DT = 60160
TP_CM_BAM = 32
BAM_PACKET_INTERVAL_S = 0.05  # J1939-21: 50..200 ms between the packets of a BAM
DM1_PERIOD_S = 1.0
DM_PRIORITY = 6
TP_PRIORITY = 7
LAMP_OFF, LAMP_ON = 0, 1
FLASH_NONE = 3  # "unavailable / do not flash"

# the part each DTC source is: its SPN, and whether a fault on it is emission-related (the MIL)
SOURCE_SPN = {
    "pedal": (91, False),  # accelerator pedal position 1
    "pedal_redundant": (29, False),  # accelerator pedal position 2
    "vehicle_speed_kmh": (84, False),  # wheel-based vehicle speed
    "charge_air_pressure_bar": (102, True),  # engine intake manifold #1 pressure (boost)
    "charge_air_temperature_degc": (105, True),  # engine intake manifold 1 temperature
    "fuel_temperature_degc": (174, False),  # engine fuel temperature 1
    "coolant_temperature_degc": (110, False),  # engine coolant temperature
    "fmr": (639, False),  # J1939 network #1: the vehicle unit's requests stopped
}
INJECTOR_SPN_FIRST = 651  # engine injector cylinder #1 (651..666 for cylinders 1..16)
# what the confirming check saw -> FMI
CHECK_FMI = {
    "range_low": 4,  # voltage below normal, or shorted to low source
    "range_high": 3,  # voltage above normal, or shorted to high source
    "rate": 10,  # abnormal rate of change
    "frozen": 2,  # data erratic, intermittent or incorrect (a live sensor never holds its code)
    "cross_check": 2,  # data erratic, intermittent or incorrect (two tracks disagree)
    "circuit_open": 5,  # current below normal or open circuit
    "timeout": 9,  # abnormal update rate
}
FMI_TEXT = {2: "data erratic, intermittent or incorrect", 3: "voltage above normal or shorted to high source",
            4: "voltage below normal or shorted to low source", 5: "current below normal or open circuit",
            9: "abnormal update rate", 10: "abnormal rate of change", 31: "condition exists"}
SPN_TEXT = {91: "accelerator pedal position 1", 29: "accelerator pedal position 2",
            84: "wheel-based vehicle speed", 102: "engine intake manifold #1 pressure",
            105: "engine intake manifold 1 temperature", 174: "engine fuel temperature 1",
            110: "engine coolant temperature", 639: "J1939 network #1",
            **{INJECTOR_SPN_FIRST + i: f"engine injector cylinder #{i + 1}" for i in range(16)}}
_CYLINDER = re.compile(r"^cyl(\d+)$")


@dataclass(frozen=True)
class Dtc:
    """One DTC as J1939-73 carries it."""

    spn: int
    fmi: int
    occurrences: int
    emission_related: bool


def dtc_spn_fmi(source: str, check: str) -> tuple[int, int, bool]:
    """(SPN, FMI, emission-related) of a DTC on `source` confirmed by `check` (FMI 31, "condition exists",
    for a check the table does not know)."""
    cylinder = _CYLINDER.match(source)
    if cylinder:
        spn, emission = INJECTOR_SPN_FIRST + int(cylinder.group(1)) - 1, True
    else:
        spn, emission = SOURCE_SPN.get(source, (0, False))
    return spn, CHECK_FMI.get(check, 31), emission


def _confirmed_by(records: Sequence, time_s: float, counts: dict[tuple[int, int], int]) -> Iterator:
    """Each record confirmed at or before `time_s` as ((SPN, FMI), emission-related, record, still active
    then), counting in `counts` how many times each (SPN, FMI) was confirmed so far."""
    for r in records:
        if r.set_time_s > time_s + 1e-9:
            continue
        spn, fmi, emission = dtc_spn_fmi(r.source, r.check)
        counts[(spn, fmi)] = counts.get((spn, fmi), 0) + 1
        yield (spn, fmi), emission, r, r.clear_time_s is None or r.clear_time_s > time_s + 1e-9


def active_dtcs(records: Sequence, time_s: float) -> tuple[Dtc, ...]:
    """The DTCs active at `time_s` (confirmed at or before it, not healed by then), each with the number
    of times it was confirmed so far, in the order they were first confirmed."""
    counts: dict[tuple[int, int], int] = {}
    active: dict[tuple[int, int], bool] = {}
    for key, emission, _, still_active in _confirmed_by(records, time_s, counts):
        if still_active:
            active[key] = emission
    return tuple(Dtc(k[0], k[1], min(counts[k], 126), emission) for k, emission in active.items())


def previously_active_dtcs(records: Sequence, time_s: float, since_s: float = -np.inf) -> tuple[Dtc, ...]:
    """The DTCs that were active and are not at `time_s` (healed, or cleared by a tester) and last ended
    after `since_s` (the last DM3), each with the number of times it was confirmed so far, in the order
    they last ended."""
    counts: dict[tuple[int, int], int] = {}
    ended: dict[tuple[int, int], tuple[float, bool]] = {}
    active = set()
    for key, emission, r, still_active in _confirmed_by(records, time_s, counts):
        if still_active:
            active.add(key)
        elif r.clear_time_s > since_s + 1e-9:
            ended[key] = (max(r.clear_time_s, ended.get(key, (-np.inf, False))[0]), emission)
    keys = sorted((k for k in ended if k not in active), key=lambda k: ended[k][0])
    return tuple(Dtc(k[0], k[1], min(counts[k], 126), ended[k][1]) for k in keys)


def dm1_payload(dtcs: Sequence[Dtc], red_stop: bool) -> bytes:
    """DM1's bytes: lamps (MIL for an emission-related DTC, amber warning for any, red stop while the
    ECU is in limp-home, protect off), flash bytes, then the DTCs (`dtc_payload`)."""
    mil = any(d.emission_related for d in dtcs)
    lamps = (LAMP_OFF | (LAMP_ON if dtcs else LAMP_OFF) << 2 | (LAMP_ON if red_stop else LAMP_OFF) << 4
             | (LAMP_ON if mil else LAMP_OFF) << 6)
    return dtc_payload(lamps, dtcs)


def dm2_payload(dtcs: Sequence[Dtc]) -> bytes:
    """DM2's bytes: the lamps off (a previously active DTC lights none), then the DTCs (`dtc_payload`)."""
    return dtc_payload(LAMP_OFF, dtcs)


def dtc_payload(lamps: int, dtcs: Sequence[Dtc]) -> bytes:
    """A DM's bytes: the lamp byte, the flash byte, then four bytes per DTC (SPN 19 bits, FMI 5,
    occurrence count 7, conversion method 0); with no DTC the "no DTC" entry (all zero), padded to 8."""
    flash = FLASH_NONE | FLASH_NONE << 2 | FLASH_NONE << 4 | FLASH_NONE << 6
    body = bytearray([lamps, flash])
    for d in dtcs or (Dtc(0, 0, 0, False),):
        body += bytes([d.spn & 0xFF, (d.spn >> 8) & 0xFF, ((d.spn >> 11) & 0xE0) | d.fmi,
                       d.occurrences & 0x7F])
    return bytes(body.ljust(8, b"\xff"))


def acknowledgement_frame(time_s: float, control: int, pgn: int, requester: int,
                          source: int) -> tuple[float, int, bytes]:
    """J1939-21's acknowledgement (control 0 positive, 1 negative) of a request for `pgn` from `requester`,
    sent to global with the requester's address in byte 5."""
    data = bytes([control, 0xFF, 0xFF, 0xFF, requester, pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16])
    return time_s, frame_id(DM_PRIORITY, PGN_ACKNOWLEDGEMENT, source, GLOBAL_ADDRESS), data


def broadcast_frames(time_s: float, pgn: int, payload: bytes, source: int,
                     priority: int = DM_PRIORITY) -> list[tuple[float, int, bytes]]:
    """(time, id, data) of a parameter group sent to all: one frame up to 8 bytes, else a BAM: TP.CM
    (BAM, size, packets, PGN) at `time_s`, then the TP.DT packets 50 ms apart, the last padded with 0xFF."""
    if len(payload) <= 8:
        return [(time_s, frame_id(priority, pgn, source), payload)]
    packets = -(-len(payload) // 7)
    size = len(payload)
    cm = bytes([TP_CM_BAM, size & 0xFF, size >> 8, packets, 0xFF, pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16])
    frames = [(time_s, frame_id(TP_PRIORITY, PGN_TP_CM, source, GLOBAL_ADDRESS), cm)]
    for n in range(packets):
        chunk = payload[7 * n: 7 * n + 7].ljust(7, b"\xff")
        frames.append((round(time_s + (n + 1) * BAM_PACKET_INTERVAL_S, 9),
                       frame_id(TP_PRIORITY, PGN_TP_DT, source, GLOBAL_ADDRESS), bytes([n + 1]) + chunk))
    return frames


class Dm1Sender:
    """The engine ECU's DM1 over a run, task by task or a burst of tasks at once (the same frames either
    way): every second and at the first task on which the active DTCs change, never while its previous
    BAM is still going (it waits for the BAM's end). Frames due after the burst's last task are held
    until a later burst reaches them (`pending`) or the run ends (`flush`)."""

    def __init__(self, records: Callable[[], Sequence], source: int = ADDRESS_ENGINE) -> None:
        self.records = records
        self.source = source
        self.next_periodic_s = 0.0
        self.busy_until_s = -np.inf
        self.last_active: tuple[Dtc, ...] | None = None
        self.change_due = False
        self.pending: list[tuple[float, int, bytes]] = []

    def frames(self, time_s: np.ndarray, limp_home: np.ndarray) -> list[tuple[float, int, bytes]]:
        """The DM1 frames of the tasks at `time_s` (their limp-home flags beside), in time order."""
        records = self.records()
        ticks = np.rint(time_s * 1000.0).astype(np.int64)
        changed = {round(t * 1000.0) for r in records for t in (r.set_time_s, r.clear_time_s)
                   if t is not None}
        change_rows = np.flatnonzero(np.isin(ticks, sorted(changed)))
        end_s = time_s[-1] + 1e-9
        out = [f for f in self.pending if f[0] <= end_s]
        self.pending = [f for f in self.pending if f[0] > end_s]
        i = 0
        while i < len(time_s):
            t = float(time_s[i])
            periodic = t >= self.next_periodic_s - 1e-9
            change = self.change_due or i in change_rows
            if not (periodic or change):
                later = change_rows[change_rows > i]
                i = min(int(np.searchsorted(time_s, self.next_periodic_s - 1e-9)),
                        int(later[0]) if len(later) else len(time_s))
                continue
            if t < self.busy_until_s - 1e-9:  # the previous BAM is still going: wait for its end
                self.change_due = change
                i = max(i + 1, int(np.searchsorted(time_s, self.busy_until_s - 1e-9)))
                continue
            self.change_due = False
            active = active_dtcs(records, t)
            if periodic or active != self.last_active:
                payload = dm1_payload(active, bool(limp_home[i] > 0.5))
                sent = broadcast_frames(t, PGN_DM1, payload, self.source)
                self.last_active = active
                self.busy_until_s = sent[-1][0] + BAM_PACKET_INTERVAL_S if len(sent) > 1 else t
                if periodic:
                    self.next_periodic_s = t + DM1_PERIOD_S
                out += [f for f in sent if f[0] <= end_s]
                self.pending += [f for f in sent if f[0] > end_s]
            i += 1
        return sorted(out, key=lambda f: f[0])

    def flush(self) -> list[tuple[float, int, bytes]]:
        out, self.pending = self.pending, []
        return out
