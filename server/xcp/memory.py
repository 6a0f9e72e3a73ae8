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

    def calibration_bytes(self, params: dict[str, float], smoke_curve: np.ndarray | None = None) -> bytes:
        """The calibration segment's defined bytes for these parameter values (tables as described, the
        smoke-limit curve as given: the loop scales it with smoke_min_air_fuel_ratio)."""
        parts = [np.array([params[name] for name in self.params], dtype=FLOAT64).tobytes()]
        parts += [a.points.astype(FLOAT64).tobytes() for a in self.description.axes]
        for table in self.description.tables:
            values = smoke_curve if table.name == "pld_smoke_air_fuel_ratio" and smoke_curve is not None \
                else table.values
            parts.append(np.asarray(values, dtype=FLOAT64).tobytes())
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

    def written_params(self, address: int, data: bytes, image: bytes) -> dict[str, float]:
        """The parameter values a write of `data` at `address` into the calibration image `image` makes
        (a partial write merges with the image's bytes); ERR_WRITE_PROTECTED past the parameters."""
        end = address + len(data)
        if self.segment_of(address, len(data)) != "cal" or end > self.params_end:
            raise XcpError(Err.WRITE_PROTECTED, f"0x{address:08X}+{len(data)}: only the tunable parameters "
                                                f"(0x{CAL_BASE:08X}..0x{self.params_end:08X}) are writable")
        first = (address - CAL_BASE) // VALUE_BYTES
        last = (end - 1 - CAL_BASE) // VALUE_BYTES
        merged = bytearray(image[first * VALUE_BYTES:(last + 1) * VALUE_BYTES])
        start = address - CAL_BASE - first * VALUE_BYTES
        merged[start:start + len(data)] = data
        names = list(self.params)[first:last + 1]
        return {name: struct.unpack_from("<d", merged, i * VALUE_BYTES)[0] for i, name in enumerate(names)}
