"""XCP on Ethernet (ASAM XCP part 5): every packet framed by a 4-byte header, LEN (the packet's length)
and CTR (the sender's packet counter), both little-endian words; on TCP a stream of such frames, on UDP
one or more frames per datagram. A link sends the slave's packets with its own counter."""

from __future__ import annotations

import asyncio
import struct
from collections.abc import Callable

from server.xcp.codes import PID_ERR, Err

HEADER = struct.Struct("<HH")
TCP_BUFFER_LIMIT = 4 * 1024 * 1024  # DTOs beyond this much unsent data to a slow master are dropped
BAD_FRAME = bytes((PID_ERR, Err.CMD_SYNTAX))


class Link:
    """The slave's sending side of one connection: frames packets and counts them; DTOs that cannot go
    out at once (a master that does not read) are dropped and counted, never queued without bound."""

    def __init__(self, write: Callable[[bytes], None], backlog: Callable[[], int] = lambda: 0) -> None:
        self._write = write
        self._backlog = backlog
        self.counter = 0
        self.dropped_dtos = 0
        self.sent_dtos = 0

    def send(self, packet: bytes) -> None:
        self._write(HEADER.pack(len(packet), self.counter) + packet)
        self.counter = (self.counter + 1) & 0xFFFF

    def send_dtos(self, packets: list[bytes]) -> None:
        if self._backlog() > TCP_BUFFER_LIMIT:
            self.dropped_dtos += len(packets)
            return
        for packet in packets:
            self.send(packet)
        self.sent_dtos += len(packets)


def split_datagram(data: bytes) -> list[bytes | None]:
    """The XCP packets of one UDP datagram in order (None for a frame whose header promises more bytes
    than the datagram holds, or a lone partial header: the slave answers those ERR_CMD_SYNTAX)."""
    packets: list[bytes | None] = []
    offset = 0
    while offset < len(data):
        if offset + HEADER.size > len(data):
            packets.append(None)
            break
        length, _ = HEADER.unpack_from(data, offset)
        start, end = offset + HEADER.size, offset + HEADER.size + length
        if end > len(data):
            packets.append(None)
            break
        packets.append(data[start:end])
        offset = end
    return packets


async def read_frame(reader: asyncio.StreamReader) -> bytes:
    """The next packet of a TCP stream (asyncio.IncompleteReadError when the master closes it)."""
    length, _ = HEADER.unpack(await reader.readexactly(HEADER.size))
    return await reader.readexactly(length)
