"""What a Rerun gRPC server hands its viewers, read the way the web viewer reads it (gRPC-web over HTTP/1.1,
`rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages`): for checks that data reached the server
and for the viewer-latency benchmark, with no viewer running.

Each response frame holds a `LogMsg`; its Arrow messages carry a chunk as an Arrow IPC stream (LZ4
block-compressed when `compression` says so) whose schema names the entity. Only the few protobuf fields
needed are decoded (field numbers from rerun's `log_msg.proto`).
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import urlparse

import httpx
import pyarrow as pa

READ_MESSAGES = "/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages"
GRPC_WEB = "application/grpc-web+proto"
LOG_MSG, ARROW_MSG = 1, 2  # ReadMessagesResponse.log_msg, LogMsg.arrow_msg
STORE_ID, COMPRESSION, UNCOMPRESSED_SIZE, PAYLOAD = 1, 2, 3, 5  # ArrowMsg
RECORDING_ID = 2  # StoreId.recording_id
LZ4 = 2


@dataclass(frozen=True)
class ArrowChunk:
    """One chunk as the server sent it: when it arrived, its recording, entity and table."""

    received_s: float  # time.monotonic()
    recording_id: str
    entity_path: str
    table: pa.Table
    size_bytes: int  # the chunk's message as it came over the wire (compressed)

    def times_ns(self, timeline: str = "time") -> list[int]:
        if timeline not in self.table.column_names:
            return []
        return self.table.column(timeline).cast(pa.int64()).to_pylist()


def _varint(data: bytes, at: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        byte = data[at]
        at += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, at
        shift += 7


def field_list(data: bytes) -> list[tuple[int, object]]:
    """The top-level fields of a protobuf message in order, repeated ones each: (number, int (varint) or
    bytes (length-delimited or fixed))."""
    out: list[tuple[int, object]] = []
    at = 0
    while at < len(data):
        key, at = _varint(data, at)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, at = _varint(data, at)
        elif wire == 2:
            size, at = _varint(data, at)
            value, at = data[at:at + size], at + size
        elif wire == 1:
            value, at = data[at:at + 8], at + 8
        elif wire == 5:
            value, at = data[at:at + 4], at + 4
        else:
            raise ValueError(f"protobuf wire type {wire} not handled")
        out.append((number, value))
    return out


def fields(data: bytes) -> dict[int, object]:
    """The top-level fields of a protobuf message: number -> its last value (see field_list)."""
    return dict(field_list(data))


def arrow_chunk(message: bytes, received_s: float) -> ArrowChunk | None:
    """A ReadMessagesResponse as the chunk it carries (None for store info, blueprint commands...)."""
    log_msg = fields(message).get(LOG_MSG)
    arrow = fields(log_msg).get(ARROW_MSG) if isinstance(log_msg, bytes) else None
    if not isinstance(arrow, bytes):
        return None
    msg = fields(arrow)
    payload = msg[PAYLOAD]
    if msg.get(COMPRESSION) == LZ4:
        payload = pa.decompress(payload, decompressed_size=msg[UNCOMPRESSED_SIZE], codec="lz4_raw",
                                asbytes=True)
    table = pa.ipc.open_stream(payload).read_all()
    metadata = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    entity = next((v for k, v in metadata.items() if k.endswith("entity_path")), "")
    store = fields(msg[STORE_ID])
    recording = store.get(RECORDING_ID, b"")
    return ArrowChunk(received_s, recording.decode() if isinstance(recording, bytes) else "", entity, table,
                      len(message))


def read_proxy(grpc_url: str, on_chunk: Callable[[ArrowChunk], None], stop: threading.Event,
               timeout_s: float = 5.0) -> None:
    """Stream every chunk the server has buffered and every new one to on_chunk, until stop is set."""
    address = urlparse(grpc_url.replace("rerun+http", "http", 1))
    url = f"http://{address.hostname}:{address.port}{READ_MESSAGES}"
    headers = {"content-type": GRPC_WEB, "accept": GRPC_WEB, "x-grpc-web": "1"}
    buffer = b""
    with httpx.stream("POST", url, headers=headers, content=b"\x00\x00\x00\x00\x00",
                      timeout=httpx.Timeout(timeout_s, read=None)) as response:
        response.raise_for_status()
        for data in response.iter_raw():
            received = time.monotonic()
            buffer += data
            while len(buffer) >= 5:
                flag, size = buffer[0], struct.unpack(">I", buffer[1:5])[0]
                if len(buffer) < 5 + size:
                    break
                frame, buffer = buffer[5:5 + size], buffer[5 + size:]
                if flag == 0:
                    chunk = arrow_chunk(frame, received)
                    if chunk is not None:
                        on_chunk(chunk)
            if stop.is_set():
                return


class ProxyReader:
    """read_proxy in a thread, keeping every chunk (for checks and the benchmark)."""

    def __init__(self, grpc_url: str) -> None:
        self.chunks: list[ArrowChunk] = []
        self.error: Exception | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(grpc_url,), daemon=True,
                                        name="hilbench-rerun-probe")
        self._thread.start()

    def _read(self, grpc_url: str) -> None:
        try:
            read_proxy(grpc_url, self.chunks.append, self._stop)
        except Exception as exc:  # kept for the caller: a probe reports, it does not crash its thread
            self.error = exc

    def entities(self, recording_id: str | None = None) -> set[str]:
        return {c.entity_path for c in list(self.chunks) if recording_id in (None, c.recording_id)}

    def stop(self) -> None:
        """Stop reading (at the next data from the server, or when the server closes)."""
        self._stop.set()
