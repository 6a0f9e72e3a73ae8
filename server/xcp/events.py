"""The slave's DAQ event channels and its transfer limits, shared by the A2L and the protocol."""

from __future__ import annotations

from dataclasses import dataclass

from server.xcp.codes import TIME_UNIT_1MS

MAX_CTO = 0xFF
MAX_DTO = 1024
MAX_DAQ = 16
MAX_ODT_ENTRY_BYTES = 0xF8
MAX_PIDS = 0xFC  # absolute ODT numbers 0x00..0xFB; 0xFC..0xFF are the response packets' identifiers


@dataclass(frozen=True)
class EventChannel:
    """A DAQ event: when the slave samples the DAQ lists on it (cycle in ms, 0: not periodic)."""

    number: int
    name: str
    short_name: str
    cycle_ms: int
    description: str


TASK_10MS, TASK_100MS, COMBUSTION = 0, 1, 2
EVENTS = (
    EventChannel(TASK_10MS, "task_10ms", "10ms", 10, "every 10 ms ECU task (every recorded row)"),
    EventChannel(TASK_100MS, "task_100ms", "100ms", 100, "every tenth ECU task"),
    EventChannel(COMBUSTION, "combustion", "comb", 0,
                 "every firing TDC, stamped at its instant, with the values of the task it fell in"),
)
EVENT_TIME_UNIT = TIME_UNIT_1MS
