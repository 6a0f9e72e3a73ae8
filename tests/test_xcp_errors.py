"""Bad input to the XCP slave, over raw TCP and UDP frames: every malformed or unknown command is answered
with the standard's error packet and the connection carries on; before CONNECT only CONNECT is answered."""

from __future__ import annotations

import socket
import struct

import pytest

from server.xcp.codes import Err
from tests.conftest import free_port
from tests.xcp_master import xcp_service

pytestmark = pytest.mark.slow
CONNECT, GET_STATUS, SYNCH, SHORT_UPLOAD, DOWNLOAD = b"\xff\x00", b"\xfd", b"\xfc", 0xF4, 0xF0


@pytest.fixture(scope="module")
def port(tmp_path_factory):
    port = free_port()
    with xcp_service(tmp_path_factory.mktemp("xcp-errors"), port):
        yield port


def frame(packet: bytes, counter: int = 0) -> bytes:
    return struct.pack("<HH", len(packet), counter) + packet


class TcpMaster:
    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)

    def ask(self, data: bytes) -> bytes:
        self.sock.sendall(data)
        length, _ = struct.unpack("<HH", self._read(4))
        return self._read(length)

    def _read(self, size: int) -> bytes:
        data = b""
        while len(data) < size:
            chunk = self.sock.recv(size - len(data))
            assert chunk, "the slave closed the connection"
            data += chunk
        return data


def error(code: Err) -> bytes:
    return bytes((0xFE, code))


def test_bad_commands_get_error_packets_and_the_connection_goes_on(port):
    master = TcpMaster(port)
    assert master.ask(frame(CONNECT))[0] == 0xFF
    short_upload_cal = struct.pack("<BBBBI", SHORT_UPLOAD, 8, 0, 0, 0x0010_0000)
    cases = [
        (b"\xc0", error(Err.CMD_UNKNOWN)),  # no such command
        (b"\xf4\x08", error(Err.CMD_SYNTAX)),  # SHORT_UPLOAD cut short
        (b"", error(Err.CMD_SYNTAX)),  # an empty packet
        (SYNCH, error(Err.CMD_SYNCH)),
        (struct.pack("<BBBBI", SHORT_UPLOAD, 0, 0, 0, 0x0010_0000), error(Err.OUT_OF_RANGE)),
        (struct.pack("<BBBBI", SHORT_UPLOAD, 8, 0, 0, 0x0500_0000), error(Err.ACCESS_DENIED)),
        (struct.pack("<BBBBI", SHORT_UPLOAD, 8, 0, 7, 0x0010_0000), error(Err.OUT_OF_RANGE)),  # extension
        (bytes((DOWNLOAD, 200, 1, 2)), error(Err.CMD_SYNTAX)),  # promises 200 bytes, brings 2
        (bytes((0xE2, 0, 0, 0, 0, 0)), error(Err.OUT_OF_RANGE)),  # SET_DAQ_PTR into no DAQ list
        (bytes((0xD4, 0, 0, 0, 1)), error(Err.SEQUENCE)),  # ALLOC_ODT before FREE_DAQ, ALLOC_DAQ
        (bytes((0xEB, 0x01, 5, 0)), error(Err.SEGMENT_NOT_VALID)),  # SET_CAL_PAGE segment 5
        (bytes((0xEB, 0x01, 0, 9)), error(Err.PAGE_NOT_VALID)),
        (bytes((0xEB, 0x40, 0, 0)), error(Err.MODE_NOT_VALID)),
        (b"\xfd" + bytes(300), error(Err.CMD_SYNTAX)),  # longer than MAX_CTO
    ]
    for packet, expected in cases:
        assert master.ask(frame(packet)) == expected, packet.hex()
    answer = master.ask(frame(short_upload_cal))  # no run yet: the default truck's reference values
    assert answer[0] == 0xFF and len(answer) == 9
    assert master.ask(frame(GET_STATUS))[0] == 0xFF


def test_before_connect_only_connect_is_answered(port):
    master = TcpMaster(port)
    master.sock.sendall(frame(GET_STATUS))
    master.sock.settimeout(0.5)
    with pytest.raises(TimeoutError):
        master.sock.recv(16)
    master.sock.settimeout(5)
    assert master.ask(frame(CONNECT))[0] == 0xFF


def test_udp_frames_several_per_datagram_and_a_truncated_one(port):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(5)
        sock.sendto(frame(CONNECT, 0) + frame(GET_STATUS, 1) + frame(b"\xc0", 2), ("127.0.0.1", port))
        answers = [sock.recv(2048) for _ in range(3)]
        counters = [struct.unpack_from("<HH", a)[1] for a in answers]
        assert counters == sorted(counters) and len(set(counters)) == 3
        assert [a[4] for a in answers] == [0xFF, 0xFF, 0xFE] and answers[2][5] == Err.CMD_UNKNOWN
        sock.sendto(struct.pack("<HH", 40, 3) + b"\xfd", ("127.0.0.1", port))  # header promises 40 bytes
        assert sock.recv(2048)[4:] == error(Err.CMD_SYNTAX)
        sock.sendto(frame(GET_STATUS, 4), ("127.0.0.1", port))
        assert sock.recv(2048)[4] == 0xFF


def test_serve_refuses_a_taken_xcp_port_and_xcp_public_on_loopback(tmp_path):
    import subprocess
    import sys

    from server.api.config import ServiceConfig
    from server.errors import UserInputError

    assert ServiceConfig(data_dir=tmp_path, xcp_port=5555).xcp_bind == "127.0.0.1"
    wide = ServiceConfig(data_dir=tmp_path, host="0.0.0.0", token="x" * 16, xcp_port=5555)
    assert wide.xcp_bind == "127.0.0.1"
    with pytest.raises(UserInputError, match="--xcp-public"):
        ServiceConfig(data_dir=tmp_path, xcp_port=5555, xcp_public=True)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        done = subprocess.run([sys.executable, "-m", "server", "serve", "--xcp", str(port), "--rerun", "off",
                               "--no-viser", "--port", str(free_port())], capture_output=True, text=True,
                              timeout=60)
    assert done.returncode == 2 and f"--xcp {port}" in done.stderr and done.stderr.count("\n") == 1
