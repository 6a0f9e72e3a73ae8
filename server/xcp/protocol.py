"""The XCP protocol layer of one master's connection: a command packet (CTO) in, its answer out (a
positive response 0xFF..., or an error packet 0xFE code), never an exception. Before CONNECT only
CONNECT is answered, as the standard's state machine says; every malformed or refused command after it
gets the standard's error code."""

from __future__ import annotations

import logging
import struct
import zlib
from collections.abc import Awaitable, Callable

from server.xcp.codes import (
    CHECKSUM_CRC_32,
    COMM_MODE_OPTIONAL,
    DAQ_KEY_BYTE,
    DAQ_PROPERTIES,
    EVENT_DAQ,
    ID_A2L_FILE,
    ID_A2L_NAME,
    ID_A2L_PATH,
    ID_A2L_URL,
    ID_ASCII,
    PID_ERR,
    PID_RES,
    PROTOCOL_LAYER_VERSION,
    RESOURCE_CAL_PAG,
    RESOURCE_DAQ,
    STATUS_DAQ_RUNNING,
    TIMESTAMP_FIXED,
    TIMESTAMP_SIZE_DWORD,
    TIMESTAMP_UNIT_1US,
    TRANSPORT_LAYER_VERSION,
    Cmd,
    Err,
    XcpError,
)
from server.xcp.daq import Daq
from server.xcp.ecu import XcpEcu
from server.xcp.events import EVENT_TIME_UNIT, EVENTS, MAX_CTO, MAX_DAQ, MAX_DTO, MAX_ODT_ENTRY_BYTES

log = logging.getLogger("hilbench.xcp")

ID_EXTENSION = 0xFF  # MTA's extension while it points at an identification (GET_ID, an event's name)
MAX_CHECKSUM_BLOCK = 0xFFFF
# the length each command's packet needs at least (command code included)
MIN_LENGTH = {Cmd.CONNECT: 2, Cmd.GET_ID: 2, Cmd.SET_MTA: 8, Cmd.UPLOAD: 2, Cmd.SHORT_UPLOAD: 8,
              Cmd.BUILD_CHECKSUM: 8, Cmd.DOWNLOAD: 2, Cmd.DOWNLOAD_MAX: 1, Cmd.SHORT_DOWNLOAD: 8,
              Cmd.SET_CAL_PAGE: 4, Cmd.GET_CAL_PAGE: 3, Cmd.COPY_CAL_PAGE: 5, Cmd.CLEAR_DAQ_LIST: 4,
              Cmd.SET_DAQ_PTR: 6, Cmd.WRITE_DAQ: 8, Cmd.SET_DAQ_LIST_MODE: 8, Cmd.GET_DAQ_LIST_MODE: 4,
              Cmd.START_STOP_DAQ_LIST: 4, Cmd.START_STOP_SYNCH: 2, Cmd.GET_DAQ_EVENT_INFO: 4,
              Cmd.ALLOC_DAQ: 4, Cmd.ALLOC_ODT: 5, Cmd.ALLOC_ODT_ENTRY: 6}


class Connection:
    """One master's session with the slave (see the module docstring). `on_change` is told when its DAQ
    lists start or stop running and when it connects or goes."""

    def __init__(self, ecu: XcpEcu, client: str, a2l: Callable[[], Awaitable[tuple[str, bytes]]],
                 on_change: Callable[[], None] = lambda: None) -> None:
        self.ecu = ecu
        self.client = client
        self._a2l = a2l  # (name, file contents) of the A2L for the present run
        self.on_change = on_change
        self.connected = False
        self.daq = Daq()
        self.mta = (0, 0)
        self._identification = b""
        self._handlers = {code: getattr(self, f"_{code.name.lower()}") for code in Cmd}

    async def handle(self, packet: bytes) -> bytes | None:
        """The answer to one command packet (None: not connected and not CONNECT, so no answer)."""
        if not packet:
            return bytes((PID_ERR, Err.CMD_SYNTAX))
        code = packet[0]
        if not self.connected and code != Cmd.CONNECT:
            return None
        try:
            command = Cmd(code)
        except ValueError:
            return bytes((PID_ERR, Err.CMD_UNKNOWN))
        if len(packet) < MIN_LENGTH.get(command, 1) or len(packet) > MAX_CTO:
            return bytes((PID_ERR, Err.CMD_SYNTAX))
        try:
            return bytes((PID_RES,)) + await self._handlers[command](packet)
        except XcpError as exc:
            log.debug("XCP %s from %s refused: %s", command.name, self.client, exc)
            return bytes((PID_ERR, exc.code))
        except Exception:  # a bug answers ERR_GENERIC; the connection and the session go on
            log.exception("XCP %s from %s failed", command.name, self.client)
            return bytes((PID_ERR, Err.GENERIC))

    # --- standard commands -----------------------------------------------------------------------------
    async def _connect(self, p: bytes) -> bytes:
        if p[1] not in (0, 1):
            raise XcpError(Err.OUT_OF_RANGE, "CONNECT mode is 0 (normal) or 1 (user defined)")
        self.connected = True
        self.on_change()
        return struct.pack("<BBBHBB", RESOURCE_CAL_PAG | RESOURCE_DAQ, COMM_MODE_OPTIONAL, MAX_CTO, MAX_DTO,
                           PROTOCOL_LAYER_VERSION, TRANSPORT_LAYER_VERSION)

    async def _disconnect(self, p: bytes) -> bytes:
        self.close()
        return b""

    def close(self) -> None:
        """The master is gone (DISCONNECT, or its TCP connection closed): its DAQ lists stop and the control
        lease its calibration took is given back."""
        self.connected = False
        self.daq.free()
        self.on_change()
        self.ecu.session.lease.release(self.client)

    async def _get_status(self, p: bytes) -> bytes:
        status = STATUS_DAQ_RUNNING if self.daq.running else 0
        return struct.pack("<BBBH", status, 0, 0, 0)

    async def _synch(self, p: bytes) -> bytes:
        raise XcpError(Err.CMD_SYNCH)

    async def _get_comm_mode_info(self, p: bytes) -> bytes:
        return struct.pack("<BBBBBBB", 0, 0, 0, 0, 0, 0, 0x10)

    async def _get_id(self, p: bytes) -> bytes:
        kind = p[1]
        name, text = await self._a2l()
        known = {ID_ASCII: name.encode(), ID_A2L_NAME: name.encode(), ID_A2L_PATH: f"{name}.a2l".encode(),
                 ID_A2L_URL: b"", ID_A2L_FILE: text}
        value = known.get(kind, b"")
        self._identification = value
        self.mta = (ID_EXTENSION, 0)
        return struct.pack("<BBBI", 0, 0, 0, len(value))

    async def _set_mta(self, p: bytes) -> bytes:
        ext, address = p[3], struct.unpack_from("<I", p, 4)[0]
        self.mta = (ext, address)
        return b""

    async def _read(self, ext: int, address: int, size: int) -> bytes:
        if ext == ID_EXTENSION:
            if address + size > len(self._identification):
                raise XcpError(Err.ACCESS_DENIED, "past the end of the identification")
            return self._identification[address:address + size]
        return await self.ecu.read(ext, address, size)

    async def _upload(self, p: bytes) -> bytes:
        size = p[1]
        if not 0 < size <= MAX_CTO - 1:
            raise XcpError(Err.OUT_OF_RANGE, f"UPLOAD of 1..{MAX_CTO - 1} bytes (no block mode)")
        ext, address = self.mta
        data = await self._read(ext, address, size)
        self.mta = (ext, address + size)
        return data

    async def _short_upload(self, p: bytes) -> bytes:
        size, ext, address = p[1], p[3], struct.unpack_from("<I", p, 4)[0]
        if not 0 < size <= MAX_CTO - 1:
            raise XcpError(Err.OUT_OF_RANGE, f"SHORT_UPLOAD of 1..{MAX_CTO - 1} bytes")
        data = await self._read(ext, address, size)
        self.mta = (ext, address + size)
        return data

    async def _build_checksum(self, p: bytes) -> bytes:
        size = struct.unpack_from("<I", p, 4)[0]
        if not 0 < size <= MAX_CHECKSUM_BLOCK:
            raise XcpError(Err.OUT_OF_RANGE, f"BUILD_CHECKSUM over 1..{MAX_CHECKSUM_BLOCK} bytes")
        ext, address = self.mta
        data = await self._read(ext, address, size)
        self.mta = (ext, address + size)
        return struct.pack("<BBBI", CHECKSUM_CRC_32, 0, 0, zlib.crc32(data))

    async def _download(self, p: bytes) -> bytes:
        size = p[1]
        if not 0 < size <= MAX_CTO - 2 or len(p) < 2 + size:
            raise XcpError(Err.CMD_SYNTAX, f"DOWNLOAD of 1..{MAX_CTO - 2} bytes, all in this packet")
        return await self._write(self.mta, p[2:2 + size])

    async def _download_max(self, p: bytes) -> bytes:
        return await self._write(self.mta, p[1:MAX_CTO])

    async def _short_download(self, p: bytes) -> bytes:
        size, ext, address = p[1], p[3], struct.unpack_from("<I", p, 4)[0]
        if not 0 < size <= MAX_CTO - 8 or len(p) < 8 + size:
            raise XcpError(Err.CMD_SYNTAX, f"SHORT_DOWNLOAD of 1..{MAX_CTO - 8} bytes, all in this packet")
        return await self._write((ext, address), p[8:8 + size])

    async def _write(self, mta: tuple[int, int], data: bytes) -> bytes:
        ext, address = mta
        if ext == ID_EXTENSION:
            raise XcpError(Err.WRITE_PROTECTED, "the identification is read-only")
        await self.ecu.write(ext, address, bytes(data), self.client)
        self.mta = (ext, address + len(data))
        return b""

    # --- calibration pages -----------------------------------------------------------------------------
    async def _set_cal_page(self, p: bytes) -> bytes:
        await self.ecu.set_page(p[1], p[2], p[3], self.client)
        return b""

    async def _get_cal_page(self, p: bytes) -> bytes:
        await self.ecu.view()
        return bytes((0, 0, self.ecu.get_page(p[1], p[2])))

    async def _get_pag_processor_info(self, p: bytes) -> bytes:
        return bytes((1, 0))  # one segment, no freeze mode

    async def _copy_cal_page(self, p: bytes) -> bytes:
        await self.ecu.copy_page((p[1], p[2]), (p[3], p[4]), self.client)
        return b""

    # --- DAQ -------------------------------------------------------------------------------------------
    async def _get_daq_processor_info(self, p: bytes) -> bytes:
        return struct.pack("<BHHBB", DAQ_PROPERTIES, MAX_DAQ, len(EVENTS), 0, DAQ_KEY_BYTE)

    async def _get_daq_resolution_info(self, p: bytes) -> bytes:
        mode = TIMESTAMP_SIZE_DWORD | TIMESTAMP_FIXED | (TIMESTAMP_UNIT_1US << 4)
        return struct.pack("<BBBBBH", 1, MAX_ODT_ENTRY_BYTES, 1, 0, mode, 1)

    async def _get_daq_event_info(self, p: bytes) -> bytes:
        number = struct.unpack_from("<H", p, 2)[0]
        if number >= len(EVENTS):
            raise XcpError(Err.OUT_OF_RANGE, f"event channels are 0..{len(EVENTS) - 1}")
        event = EVENTS[number]
        self._identification = event.name.encode()
        self.mta = (ID_EXTENSION, 0)
        return struct.pack("<BBBBBB", EVENT_DAQ, 0xFF, len(self._identification), event.cycle_ms,
                           EVENT_TIME_UNIT, 0)

    async def _free_daq(self, p: bytes) -> bytes:
        self.daq.free()
        self.on_change()
        return b""

    async def _alloc_daq(self, p: bytes) -> bytes:
        self.daq.alloc_daq(struct.unpack_from("<H", p, 2)[0])
        return b""

    async def _alloc_odt(self, p: bytes) -> bytes:
        self.daq.alloc_odt(struct.unpack_from("<H", p, 2)[0], p[4])
        return b""

    async def _alloc_odt_entry(self, p: bytes) -> bytes:
        self.daq.alloc_odt_entry(struct.unpack_from("<H", p, 2)[0], p[4], p[5])
        return b""

    async def _clear_daq_list(self, p: bytes) -> bytes:
        daq = struct.unpack_from("<H", p, 2)[0]
        self.daq.start_stop(0, daq)
        self.on_change()
        return b""

    async def _set_daq_ptr(self, p: bytes) -> bytes:
        self.daq.set_ptr(struct.unpack_from("<H", p, 2)[0], p[4], p[5])
        return b""

    async def _write_daq(self, p: bytes) -> bytes:
        view = await self.ecu.view()
        self.daq.write(p[1], p[2], p[3], struct.unpack_from("<I", p, 4)[0], view.memory)
        return b""

    async def _set_daq_list_mode(self, p: bytes) -> bytes:
        daq, event = struct.unpack_from("<HH", p, 2)
        self.daq.set_mode(p[1], daq, event, p[6], p[7])
        return b""

    async def _get_daq_list_mode(self, p: bytes) -> bytes:
        flags, event, prescaler, priority = self.daq.mode_of(struct.unpack_from("<H", p, 2)[0])
        return struct.pack("<BBBHBB", flags, 0, 0, event, prescaler, priority)

    async def _start_stop_daq_list(self, p: bytes) -> bytes:
        first_pid = self.daq.start_stop(p[1], struct.unpack_from("<H", p, 2)[0])
        self.on_change()
        return bytes((first_pid,))

    async def _start_stop_synch(self, p: bytes) -> bytes:
        self.daq.synch(p[1])
        self.on_change()
        return b""

    async def _get_daq_clock(self, p: bytes) -> bytes:
        row = self.ecu.feed.latest_row
        micros = int(round(float(row[0]) * 1e6)) & 0xFFFFFFFF if row is not None else 0
        return struct.pack("<BBBI", 0, 0, 0, micros)
