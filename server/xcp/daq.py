"""Dynamic DAQ lists of one master (FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY, SET_DAQ_PTR, WRITE_DAQ,
SET_DAQ_LIST_MODE, START_STOP_DAQ_LIST, START_STOP_SYNCH) and their sampling: rows of the ECU's tasks in,
data transfer objects out (an absolute ODT number, on the first ODT a 4-byte timestamp in microseconds of
simulated time, then the ODT entries' bytes from the measurement segment)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from server.xcp.codes import (
    DAQ_LIST_RUNNING,
    DAQ_LIST_SELECTED,
    DAQ_MODE_DIRECTION_STIM,
    DAQ_MODE_PID_OFF,
    DAQ_MODE_TIMESTAMP,
    Err,
    XcpError,
)
from server.xcp.events import EVENTS, MAX_DAQ, MAX_DTO, MAX_ODT_ENTRY_BYTES, MAX_PIDS
from server.xcp.memory import MEAS_BASE, MemoryMap

NO_BIT_OFFSET = 0xFF
TIMESTAMP_BYTES = 4
MAX_ODTS_PER_LIST = 0xFC
MAX_ENTRIES_PER_ODT = 0xFF


@dataclass
class Entry:
    ext: int = 0
    address: int = 0
    size: int = 0


@dataclass
class DaqList:
    odts: list[list[Entry]] = field(default_factory=list)
    mode: int = 0
    event: int = 0
    prescaler: int = 1
    priority: int = 0
    selected: bool = False
    running: bool = False
    first_pid: int = 0
    seen: int = 0  # event occurrences since it started (for the prescaler)
    plan: list[np.ndarray] = field(default_factory=list)  # per ODT: the row's byte offsets it sends

    @property
    def timestamped(self) -> bool:
        return bool(self.mode & DAQ_MODE_TIMESTAMP)


class Daq:
    """One master's DAQ configuration and its running lists (see the module docstring)."""

    def __init__(self) -> None:
        self.lists: list[DaqList] = []
        self.ptr: tuple[int, int, int] | None = None
        self._phase = "free"  # free -> daq -> odt -> entry: the order dynamic allocation must follow

    @property
    def running(self) -> bool:
        return any(d.running for d in self.lists)

    def free(self) -> None:
        self.lists, self.ptr, self._phase = [], None, "daq"

    def alloc_daq(self, count: int) -> None:
        if self._phase != "daq":
            raise XcpError(Err.SEQUENCE, "ALLOC_DAQ comes right after FREE_DAQ")
        if not 0 < count <= MAX_DAQ:
            raise XcpError(Err.OUT_OF_RANGE if count else Err.CMD_SYNTAX, f"at most {MAX_DAQ} DAQ lists")
        self.lists = [DaqList() for _ in range(count)]
        self._phase = "odt"

    def alloc_odt(self, daq: int, count: int) -> None:
        if self._phase != "odt":
            raise XcpError(Err.SEQUENCE, "ALLOC_ODT comes after ALLOC_DAQ and before ALLOC_ODT_ENTRY")
        target = self._list(daq)
        if count < 1 or sum(len(d.odts) for d in self.lists) + count > MAX_PIDS:
            raise XcpError(Err.MEMORY_OVERFLOW, f"at most {MAX_PIDS} ODTs in all")
        target.odts = [[] for _ in range(count)]
        for i, d in enumerate(self.lists):
            d.first_pid = sum(len(x.odts) for x in self.lists[:i])

    def alloc_odt_entry(self, daq: int, odt: int, count: int) -> None:
        if self._phase not in ("odt", "entry"):
            raise XcpError(Err.SEQUENCE, "ALLOC_ODT_ENTRY comes after ALLOC_ODT")
        odts = self._list(daq).odts
        if not 0 <= odt < len(odts):
            raise XcpError(Err.OUT_OF_RANGE, f"DAQ list {daq} has {len(odts)} ODTs")
        if not 0 < count <= MAX_ENTRIES_PER_ODT:
            raise XcpError(Err.OUT_OF_RANGE, f"1..{MAX_ENTRIES_PER_ODT} entries per ODT")
        odts[odt] = [Entry() for _ in range(count)]
        self._phase = "entry"

    def set_ptr(self, daq: int, odt: int, entry: int) -> None:
        odts = self._list(daq).odts
        if not (0 <= odt < len(odts) and 0 <= entry < len(odts[odt])):
            raise XcpError(Err.OUT_OF_RANGE, f"no entry {entry} in ODT {odt} of DAQ list {daq}")
        if self.lists[daq].running:
            raise XcpError(Err.DAQ_ACTIVE, f"DAQ list {daq} is running")
        self.ptr = (daq, odt, entry)

    def write(self, bit_offset: int, size: int, ext: int, address: int, memory: MemoryMap) -> None:
        if self.ptr is None:
            raise XcpError(Err.SEQUENCE, "WRITE_DAQ needs SET_DAQ_PTR first")
        if bit_offset != NO_BIT_OFFSET:
            raise XcpError(Err.OUT_OF_RANGE, "bit-wise ODT entries are not supported (bit offset 0xFF)")
        if not 0 < size <= MAX_ODT_ENTRY_BYTES:
            raise XcpError(Err.OUT_OF_RANGE, f"an ODT entry has 1..{MAX_ODT_ENTRY_BYTES} bytes")
        if ext != 0 or memory.segment_of(address, size) != "meas":
            raise XcpError(Err.OUT_OF_RANGE, f"0x{address:08X}+{size}: DAQ samples the measurement segment")
        daq, odt, entry = self.ptr
        entries = self.lists[daq].odts[odt]
        if entry >= len(entries):
            raise XcpError(Err.OUT_OF_RANGE, f"ODT {odt} of DAQ list {daq} has {len(entries)} entries")
        entries[entry] = Entry(ext, address, size)
        self.ptr = (daq, odt, entry + 1)

    def set_mode(self, mode: int, daq: int, event: int, prescaler: int, priority: int) -> None:
        target = self._list(daq)
        if mode & DAQ_MODE_DIRECTION_STIM or mode & DAQ_MODE_PID_OFF:
            raise XcpError(Err.MODE_NOT_VALID, "DAQ only, with identification field (no STIM, no PID_OFF)")
        if not 0 <= event < len(EVENTS):
            raise XcpError(Err.OUT_OF_RANGE, f"event channels are 0..{len(EVENTS) - 1}")
        if prescaler < 1:
            raise XcpError(Err.OUT_OF_RANGE, "prescaler must be at least 1")
        target.mode, target.event, target.prescaler, target.priority = mode, event, prescaler, priority

    def mode_of(self, daq: int) -> tuple[int, int, int, int]:
        d = self._list(daq)
        flags = (d.mode & DAQ_MODE_TIMESTAMP) | (DAQ_LIST_SELECTED if d.selected else 0) | (
            DAQ_LIST_RUNNING if d.running else 0)
        return flags, d.event, d.prescaler, d.priority

    def start_stop(self, mode: int, daq: int) -> int:
        """Stop (0), start (1) or select (2) a list; returns its first PID."""
        target = self._list(daq)
        if mode not in (0, 1, 2):
            raise XcpError(Err.MODE_NOT_VALID, "START_STOP_DAQ_LIST mode is 0 stop, 1 start or 2 select")
        if mode == 1:
            self._start(target)
        elif mode == 0:
            target.running = False
        else:
            target.selected = True
        return target.first_pid

    def synch(self, mode: int) -> None:
        """Stop all (0), start the selected (1), stop the selected (2)."""
        if mode not in (0, 1, 2):
            raise XcpError(Err.MODE_NOT_VALID, "START_STOP_SYNCH mode: 0 stop all, 1 start, 2 stop selected")
        for d in self.lists:
            if mode == 0:
                d.running = False
            elif d.selected:
                if mode == 1:
                    self._start(d)
                else:
                    d.running = False
                d.selected = False

    def _start(self, d: DaqList) -> None:
        if not d.odts or any(not odt or any(e.size == 0 for e in odt) for odt in d.odts):
            raise XcpError(Err.DAQ_CONFIG, "every ODT of the list needs its entries written")
        plan = []
        for k, odt in enumerate(d.odts):
            offsets = np.concatenate([np.arange(e.address - MEAS_BASE, e.address - MEAS_BASE + e.size)
                                      for e in odt])
            header = 1 + (TIMESTAMP_BYTES if k == 0 and d.timestamped else 0)
            if header + offsets.size > MAX_DTO:
                raise XcpError(Err.DAQ_CONFIG, f"ODT {k}: {header + offsets.size} bytes, MAX_DTO {MAX_DTO}")
            plan.append(offsets)
        d.plan, d.seen, d.running = plan, 0, True

    def widest_offset(self) -> int:
        """The largest row byte offset a running list reads (-1: none)."""
        return max((int(offsets.max()) for d in self.lists if d.running for offsets in d.plan), default=-1)

    def _list(self, daq: int) -> DaqList:
        if not 0 <= daq < len(self.lists):
            raise XcpError(Err.OUT_OF_RANGE, f"DAQ lists are 0..{len(self.lists) - 1}")
        return self.lists[daq]

    def sample(self, row_bytes: np.ndarray,
               occurrences: dict[int, tuple[np.ndarray, np.ndarray]]) -> list[bytes]:
        """The DTOs of the running lists for a batch of rows: `row_bytes` the rows as bytes (one row of
        little-endian float64s per line), `occurrences` each event's (row indices, times in s)."""
        packets: list[bytes] = []
        for d in self.lists:
            if not d.running:
                continue
            rows, times = occurrences[d.event]
            keep = (d.seen + np.arange(rows.size)) % d.prescaler == 0
            d.seen += rows.size
            rows, times = rows[keep], times[keep]
            if rows.size == 0:
                continue
            selected = row_bytes[rows]
            stamps = (np.rint(times * 1e6).astype(np.int64) & 0xFFFFFFFF).astype("<u4").view(np.uint8)
            stamps = stamps.reshape(rows.size, TIMESTAMP_BYTES)
            per_odt = []
            for k, offsets in enumerate(d.plan):
                pid = np.full((rows.size, 1), d.first_pid + k, dtype=np.uint8)
                parts = [pid, stamps, selected[:, offsets]] if k == 0 and d.timestamped else \
                    [pid, selected[:, offsets]]
                block = np.hstack(parts)
                per_odt.append([block[i].tobytes() for i in range(rows.size)])
            for i in range(rows.size):
                packets.extend(odt[i] for odt in per_odt)
        return packets


def event_occurrences(rows: np.ndarray, previous: np.ndarray | None, task_s: float, crank_column: int,
                      firing_tdc_deg: tuple[float, ...]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """When each event channel fires within a batch of rows: (row indices, times in s). The 10 ms task at
    every row, the 100 ms task at every tenth task, a combustion at every firing TDC crossed since the row
    before (its instant interpolated in the crank angle; the values are the task's)."""
    index = np.arange(rows.shape[0])
    times = rows[:, 0]
    tasks = np.rint(times / task_s).astype(np.int64)
    every_tenth = tasks % 10 == 0
    occurrences = {0: (index, times), 1: (index[every_tenth], times[every_tenth])}
    comb_rows, comb_times = [], []
    if previous is not None and crank_column >= 0:
        angles = np.concatenate(([previous[crank_column]], rows[:, crank_column]))
        stamps = np.concatenate(([previous[0]], times))
        for i in range(rows.shape[0]):
            start, advance = angles[i], (angles[i + 1] - angles[i]) % 720.0
            if advance <= 0.0:
                continue
            crossed = sorted(((tdc - start) % 720.0 or 720.0) for tdc in firing_tdc_deg)
            for ahead in crossed:
                if ahead <= advance:
                    comb_rows.append(i)
                    comb_times.append(stamps[i] + (stamps[i + 1] - stamps[i]) * ahead / advance)
    occurrences[2] = (np.array(comb_rows, dtype=np.int64), np.array(comb_times, dtype=np.float64))
    return occurrences
