"""The virtual ECU memory image XCP addresses: a calibration segment (every tunable parameter, then the
curves' and maps' axes and values) and a measurement segment (every recorded signal, in row order), each
value an IEEE float64, little-endian (Intel), at a fixed address the A2L names."""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from server import __version__
from server.xcp.codes import Err, XcpError
from server.xcp.description import EcuDescription

EPK_ADDRESS = 0x0000_8000  # the EPK string (ASAP2 MOD_PAR EPK): which A2L this image is
CAL_BASE = 0x0010_0000
MEAS_BASE = 0x0020_0000
SEGMENT_BYTES = 0x0001_0000
VALUE_BYTES = 8
FLOAT64 = np.dtype("<f8")


@dataclass(frozen=True)
class Placed:
    """One named object of the image: its address and how many float64 values it holds."""

    name: str
    address: int
    count: int

    @property
    def end(self) -> int:
        return self.address + self.count * VALUE_BYTES


class MemoryMap:
    """Where each parameter, axis, table and signal of a description lies (see the module docstring)."""

    def __init__(self, description: EcuDescription) -> None:
        self.description = description
        self.epk = f"{description.name} {len(description.signals)} signals {__version__}"
        self.epk_bytes = self.epk.encode("ascii")
        address = CAL_BASE
        self.params: dict[str, Placed] = {}
        for name in description.params:
            self.params[name] = Placed(name, address, 1)
            address += VALUE_BYTES
        self.params_end = address
        self.axes: dict[str, Placed] = {}
        for axis in description.axes:
            self.axes[axis.name] = Placed(axis.name, address, axis.points.size)
            address += axis.points.size * VALUE_BYTES
        self.tables: dict[str, Placed] = {}
        for table in description.tables:
            self.tables[table.name] = Placed(table.name, address, table.values.size)
            address += table.values.size * VALUE_BYTES
        self.cal_end = address
        self.signals = {name: Placed(name, MEAS_BASE + i * VALUE_BYTES, 1)
                        for i, name in enumerate(description.signals)}
        self.meas_end = MEAS_BASE + len(description.signals) * VALUE_BYTES
        if self.cal_end > CAL_BASE + SEGMENT_BYTES or self.meas_end > MEAS_BASE + SEGMENT_BYTES:
            raise ValueError("the description does not fit the 64 KiB segments")

    def calibration_bytes(self, values: dict[str, float | list]) -> bytes:
        """The calibration segment's defined bytes for these values (`tuning.current_values`' form: the
        parameters, and the tables as nested lists; the axes are the description's)."""
        parts = [np.array([values[name] for name in self.params], dtype=FLOAT64).tobytes()]
        parts += [a.points.astype(FLOAT64).tobytes() for a in self.description.axes]
        parts += [np.asarray(values[t.name], dtype=FLOAT64).tobytes() for t in self.description.tables]
        return b"".join(parts)

    def segment_of(self, address: int, size: int) -> str:
        """'epk', 'cal' or 'meas' for a range lying wholly in one of them; ERR_ACCESS_DENIED else."""
        end = address + size
        if address >= EPK_ADDRESS and end <= EPK_ADDRESS + len(self.epk_bytes):
            return "epk"
        if address >= CAL_BASE and end <= self.cal_end:
            return "cal"
        if address >= MEAS_BASE and end <= self.meas_end:
            return "meas"
        raise XcpError(Err.ACCESS_DENIED, f"0x{address:08X}+{size} is outside the calibration "
                                          f"(0x{CAL_BASE:08X}..0x{self.cal_end:08X}) and measurement "
                                          f"(0x{MEAS_BASE:08X}..0x{self.meas_end:08X}) segments")

    def written_values(self, address: int, data: bytes, image: bytes) -> dict[str, float | list]:
        """What a write of `data` at `address` into the calibration image `image` makes of every parameter
        and table it touches (a partial write merges with the image's bytes; a table comes whole, as nested
        lists of its shape); ERR_WRITE_PROTECTED where it touches an axis or lies outside the segment."""
        end = address + len(data)
        if self.segment_of(address, len(data)) != "cal":
            raise XcpError(Err.WRITE_PROTECTED, f"0x{address:08X}+{len(data)}: only the calibration segment "
                                                f"(0x{CAL_BASE:08X}..0x{self.cal_end:08X}) is writable")
        for axis in self.axes.values():
            if address < axis.end and end > axis.address:
                raise XcpError(Err.WRITE_PROTECTED, f"0x{address:08X}+{len(data)} touches the axis "
                                                    f"{axis.name} (0x{axis.address:08X}..0x{axis.end:08X}): "
                                                    "axes are read-only, the truck's")
        merged = bytearray(image)
        merged[address - CAL_BASE:end - CAL_BASE] = data
        values: dict[str, float | list] = {}
        for placed in self.params.values():
            if address < placed.end and end > placed.address:
                values[placed.name] = struct.unpack_from("<d", merged, placed.address - CAL_BASE)[0]
        shapes = {t.name: t.values.shape for t in self.description.tables}
        for placed in self.tables.values():
            if address < placed.end and end > placed.address:
                table = np.frombuffer(merged, FLOAT64, placed.count, placed.address - CAL_BASE)
                values[placed.name] = table.reshape(shapes[placed.name]).tolist()
        return values
