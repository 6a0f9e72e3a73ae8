"""A run's bus written as it goes, in the formats CAN tools read, with frame timestamps in the run's
simulated time from its start (as the recording's `time_s`).

- `.asc`, `.blf`, `.trc`, `.csv`, `.log`: python-can's own writers (`can.Logger` picks one by suffix).
- `.mf4`: ASAM MDF4 bus logging, the raw frames as a `CAN_DataFrame` channel group of a CAN bus source
  (BusChannel, ID, IDE, DLC, DataLength, DataBytes, Dir), the layout python-can's MF4Writer and CANedge
  loggers write and asammdf's `MDF.extract_bus_logging` decodes with the DBCs; written one burst of
  frames per extend, with the simulated time as the master channel (python-can's MF4Writer would measure
  the time from the wall clock's start).

Written to a hidden name beside the target and renamed over it at `close`, as recordings are.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from server.errors import UserInputError
from server.sim.ecu.dm import Dm1Sender
from server.sim.ecu.j1939 import parse_id
from server.sim.ecu.vehicle_network import BusFrames, VehicleNetwork
from server.sim.scenarios.recording import temporary_path

CAN_LOG_SUFFIXES = (".asc", ".blf", ".trc", ".csv", ".log", ".mf4")
BUS_CHANNEL = 1  # the vehicle network is the log's CAN channel 1


def check_can_log_path(path: Path) -> str:
    """The log's suffix, or a UserInputError naming --can-log and the allowed suffixes."""
    suffix = path.suffix.lower()
    if suffix not in CAN_LOG_SUFFIXES:
        raise UserInputError(f"--can-log must end in one of {list(CAN_LOG_SUFFIXES)}, got {str(path)!r}")
    if not path.parent.is_dir():
        raise UserInputError(f"--can-log: folder {path.parent} does not exist")
    return suffix


class CanLog:
    """A bus log: `write` bursts of frames in time order, then `close` (or `abort`)."""

    def __init__(self, path: str | Path) -> None:
        self.target = Path(path)
        self.suffix = check_can_log_path(self.target)
        self._tmp = temporary_path(self.target)
        self.frames = 0
        self._writer = None
        self._mdf = None
        if self.suffix == ".mf4":
            self._mdf = _BusLoggingMdf()
        else:
            import can

            self._writer = can.Logger(str(self._tmp))

    def write(self, frames: BusFrames) -> None:
        if len(frames) == 0:
            return
        if self._mdf is not None:
            self._mdf.extend(frames)
        else:
            import can

            for t, can_id, data in zip(frames.time_s.tolist(), frames.can_id.tolist(), frames.data,
                                       strict=True):
                self._writer.on_message_received(can.Message(
                    timestamp=t, arbitration_id=can_id, is_extended_id=True, data=data.tobytes(),
                    channel=BUS_CHANNEL, is_rx=False))
        self.frames += len(frames)

    def close(self) -> Path:
        """Finish the file and put it in place; returns its path."""
        if self._mdf is not None:
            self._mdf.save(self._tmp)
            self._mdf = None
        else:
            self._writer.stop()
            self._writer = None
        self._tmp.replace(self.target)
        return self.target

    def abort(self) -> None:
        if self._mdf is not None:
            self._mdf.close()
            self._mdf = None
        if self._writer is not None:
            self._writer.stop()
            self._writer = None
        self._tmp.unlink(missing_ok=True)


class _BusLoggingMdf:
    """An MDF4 file with one CAN bus-logging channel group, extended burst by burst."""

    def __init__(self) -> None:
        from asammdf import MDF, Signal
        from asammdf.blocks.v4_blocks import SourceInformation
        from asammdf.blocks.v4_constants import BUS_TYPE_CAN, FLAG_CG_BUS_EVENT, SOURCE_BUS

        self.dtype = np.dtype([("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"),
                               ("CAN_DataFrame.IDE", "<u1"), ("CAN_DataFrame.DLC", "<u1"),
                               ("CAN_DataFrame.DataLength", "<u1"), ("CAN_DataFrame.DataBytes", "(8,)u1"),
                               ("CAN_DataFrame.Dir", "<u1")])
        self.mdf = MDF(version="4.10")
        source = SourceInformation(source_type=SOURCE_BUS, bus_type=BUS_TYPE_CAN)
        self.mdf.append(Signal(name="CAN_DataFrame", samples=np.zeros(0, dtype=self.dtype),
                               timestamps=np.zeros(0), source=source), acq_name="CAN1",
                        comment="hilbench: the truck's J1939 vehicle network")
        self.mdf.groups[0].channel_group.flags |= FLAG_CG_BUS_EVENT
        self.mdf.groups[0].channel_group.acq_source = source

    def extend(self, frames: BusFrames) -> None:
        samples = np.zeros(len(frames), dtype=self.dtype)
        samples["CAN_DataFrame.BusChannel"] = BUS_CHANNEL
        samples["CAN_DataFrame.ID"] = frames.can_id
        samples["CAN_DataFrame.IDE"] = 1
        samples["CAN_DataFrame.DLC"] = 8
        samples["CAN_DataFrame.DataLength"] = 8
        samples["CAN_DataFrame.DataBytes"] = frames.data
        samples["CAN_DataFrame.Dir"] = 1  # transmitted (the bench's own frames)
        self.mdf.extend(0, [(np.ascontiguousarray(frames.time_s, dtype="<f8"), None), (samples, None)])

    def save(self, path: Path) -> None:
        self.mdf.save(path, overwrite=True)
        self.mdf.close()

    def close(self) -> None:
        self.mdf.close()


def read_can_log(path: str | Path) -> BusFrames:
    """A bus log's data frames (any format python-can reads, .mf4 included) as BusFrames, for tests and
    for replaying a log."""
    if Path(path).suffix.lower() == ".mf4":
        return _read_bus_logging_mdf(Path(path))
    import can

    times, ids, data = [], [], []
    for message in can.LogReader(str(path)):
        if message.is_error_frame or message.is_remote_frame:
            continue
        times.append(message.timestamp)
        ids.append(message.arbitration_id)
        data.append(bytes(message.data).ljust(8, b"\xff")[:8])
    if not times:
        return BusFrames.concatenate([])
    return BusFrames(np.array(times), np.array(ids, dtype=np.uint32),
                     np.frombuffer(b"".join(data), dtype=np.uint8).reshape(-1, 8))


def _read_bus_logging_mdf(path: Path) -> BusFrames:
    """The CAN_DataFrame group of an MDF4 bus log, its times as written (from the log's start)."""
    from asammdf import MDF

    with MDF(path) as mdf:
        ids = mdf.get("CAN_DataFrame.ID")
        data = mdf.get("CAN_DataFrame.DataBytes").samples
    return BusFrames(ids.timestamps.astype(np.float64), (ids.samples & 0x1FFFFFFF).astype(np.uint32),
                     np.ascontiguousarray(data[:, :8], dtype=np.uint8))


class RunBusLog:
    """A run's J1939 vehicle network into a bus log, one burst of rows at a time (`write(rows)`): the
    whole network with the builtin FMR, DM1 from the run's DTCs (`dtcs()`: the records so far) included;
    with an FMR elsewhere only the restbus, the engine side being the FMR's to send. With `path` None the
    frames are made for a live bus only and nothing is written."""

    def __init__(self, path: str | Path | None, truck, names: tuple[str, ...], task_s: float,
                 dtcs: Callable[[], Sequence] | None = None, engine_side: bool = True) -> None:
        self.network = VehicleNetwork(truck, names, task_s, engine_side=engine_side)
        self.dm1 = Dm1Sender(dtcs) if dtcs is not None and engine_side else None
        self._time = names.index("time_s")
        self._limp_home = names.index("limp_home")
        self.log = CanLog(path) if path is not None else None

    def write(self, rows: np.ndarray) -> BusFrames:
        """Log the frames of a burst of rows; returns them (a live bus sends the same)."""
        if rows.shape[0] == 0:
            return BusFrames.concatenate([])
        frames = self.network.frames(rows)
        if self.dm1 is not None:
            frames = BusFrames.concatenate([frames, frames_of(self.dm1.frames(rows[:, self._time],
                                                                              rows[:, self._limp_home]))])
        if self.log is not None:
            self.log.write(frames)
        return frames

    def close(self) -> Path | None:
        if self.log is None:
            return None
        if self.dm1 is not None:
            self.log.write(frames_of(self.dm1.flush()))
        return self.log.close()

    def supplied(self) -> dict[int, dict[int, int]]:
        """Each bench node's address -> {PGN: identifier} of the messages it sends (DM1 with its DTCs)."""
        out: dict[int, dict[int, int]] = {}
        layouts = self.network.dbc.layouts
        for name in [*self.network.messages, *(("DM1",) if self.dm1 is not None else ())]:
            j = parse_id(layouts[name].can_id)
            out.setdefault(j.source, {})[j.pgn] = layouts[name].can_id
        return out

    def abort(self) -> None:
        if self.log is not None:
            self.log.abort()


def frames_of(frames: list[tuple[float, int, bytes]]) -> BusFrames:
    """BusFrames of (time, id, 8 data bytes) tuples."""
    if not frames:
        return BusFrames.concatenate([])
    return BusFrames(np.array([f[0] for f in frames]), np.array([f[1] for f in frames], dtype=np.uint32),
                     np.frombuffer(b"".join(f[2] for f in frames), dtype=np.uint8).reshape(-1, 8))
