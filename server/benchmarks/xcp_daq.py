"""A DAQ client for `hilbench bench service`: a plain XCP-on-UDP master of its own (the bench needs no
test dependency) with one DAQ list on the 10 ms task: time, engine speed, vehicle speed and charge-air
pressure, read from the slave's measurement segment, counted and checked for missed tasks."""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np

from server.sim.loop.closed_loop import loop_signal_names
from server.xcp.codes import DAQ_MODE_TIMESTAMP, PID_ERR, Cmd
from server.xcp.events import TASK_10MS
from server.xcp.memory import MEAS_BASE

SIGNALS = ("time_s", "engine_speed_rpm", "vehicle_speed_kmh", "charge_air_pressure_bar")
HEADER = struct.Struct("<HH")


class DaqClient(threading.Thread):
    """Connects, sets up and starts the list, receives DTOs for `seconds`, stops; `result` says what came."""

    def __init__(self, port: int, seconds: float, cylinders: int = 8) -> None:
        super().__init__(name="bench-xcp-daq", daemon=True)
        self.address = ("127.0.0.1", port)
        self.seconds = seconds
        names = loop_signal_names(cylinders)
        self.offsets = [MEAS_BASE + 8 * names.index(s) for s in SIGNALS]
        self.result: dict = {}
        self._counter = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.settimeout(2.0)

    def _send(self, packet: bytes) -> None:
        self._sock.sendto(HEADER.pack(len(packet), self._counter) + packet, self.address)
        self._counter = (self._counter + 1) & 0xFFFF

    def _ask(self, packet: bytes) -> bytes:
        """Send a command, return its answer (DTOs arriving meanwhile are passed over)."""
        self._send(packet)
        while True:
            data = self._sock.recv(65536)
            answer = data[HEADER.size:]
            if answer[0] >= PID_ERR:
                if answer[0] == PID_ERR:
                    raise RuntimeError(f"XCP command 0x{packet[0]:02X} refused: error 0x{answer[1]:02X}")
                return answer

    def run(self) -> None:
        try:
            self.result = self._measure()
        except (OSError, RuntimeError) as exc:
            self.result = {"error": str(exc)}
        finally:
            self._sock.close()

    def _measure(self) -> dict:
        self._ask(bytes((Cmd.CONNECT, 0)))
        self._ask(bytes((Cmd.FREE_DAQ,)))
        self._ask(struct.pack("<BBH", Cmd.ALLOC_DAQ, 0, 1))
        self._ask(struct.pack("<BBHB", Cmd.ALLOC_ODT, 0, 0, 1))
        self._ask(struct.pack("<BBHBB", Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, len(SIGNALS)))
        self._ask(struct.pack("<BBHBB", Cmd.SET_DAQ_PTR, 0, 0, 0, 0))
        for address in self.offsets:
            self._ask(struct.pack("<BBBBI", Cmd.WRITE_DAQ, 0xFF, 8, 0, address))
        self._ask(struct.pack("<BBHHBB", Cmd.SET_DAQ_LIST_MODE, DAQ_MODE_TIMESTAMP, 0, TASK_10MS, 1, 0))
        self._ask(struct.pack("<BBH", Cmd.START_STOP_DAQ_LIST, 2, 0))
        self._ask(bytes((Cmd.START_STOP_SYNCH, 1)))
        times: list[float] = []
        end = time.monotonic() + self.seconds
        while time.monotonic() < end:
            data = self._sock.recv(65536)
            offset = 0
            while offset + HEADER.size <= len(data):
                length, _ = HEADER.unpack_from(data, offset)
                packet = data[offset + HEADER.size:offset + HEADER.size + length]
                offset += HEADER.size + length
                if packet and packet[0] == 0:
                    times.append(struct.unpack_from("<d", packet, 5)[0])
        self._ask(bytes((Cmd.START_STOP_SYNCH, 0)))
        self._ask(bytes((Cmd.DISCONNECT,)))
        steps = np.diff(np.array(times))
        return {"signals": list(SIGNALS), "dtos": len(times), "rate_hz": len(times) / self.seconds,
                "tasks_missed": int(np.rint(steps / 0.01).sum() - steps.size) if steps.size else None,
                "monotonic": bool(np.all(steps > 0)) if steps.size else None}
