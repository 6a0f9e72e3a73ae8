"""Where the viewers listen, checked against the machine's listening sockets: Rerun's gRPC server, its web
viewer and viser on 127.0.0.1 by default, unreachable on the machine's other address; on that address
only with --viz-public (and a service bound there with a token). Bad viewer options are one line."""

from __future__ import annotations

import logging
import socket
from pathlib import Path
from urllib.parse import urlparse

import pytest

from server.api.config import ServiceConfig
from server.cli import main
from server.errors import UserInputError
from server.service.session import Session
from server.viz.config import VizConfig
from server.viz.viewers import start_viewers

pytestmark = pytest.mark.slow


def listening(port: int) -> set[str]:
    """The local addresses of the TCP sockets listening on a port (from /proc/net/tcp and tcp6)."""
    found = set()
    for table, family in (("/proc/net/tcp", socket.AF_INET), ("/proc/net/tcp6", socket.AF_INET6)):
        lines = Path(table).read_text().splitlines()[1:] if Path(table).exists() else []
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                raw = bytes.fromhex(address)
                raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))  # 32-bit words, host order
                found.add(socket.inet_ntop(family, raw))
    return found


def other_address() -> str | None:
    """This machine's address on its default route (no packet is sent), None when it has only loopback."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("192.0.2.254", 9))
        except OSError:
            return None
        address = probe.getsockname()[0]
    return None if address.startswith("127.") else address


def viewer_ports(viewers) -> dict[str, int]:
    grpc = urlparse(viewers.urls["rerun_grpc"].replace("rerun+http", "http")).port
    return {"rerun gRPC": grpc, "rerun web viewer": urlparse(viewers.urls["rerun"]).port,
            "viser": urlparse(viewers.urls["viser"]).port}


def refused(address: str, port: int) -> bool:
    try:
        with socket.create_connection((address, port), timeout=1.0):
            return False
    except OSError:
        return True


@pytest.fixture
def running(tmp_path):
    started = []

    def start(bind: str):
        viewers = start_viewers(VizConfig(rerun="serve", viser=True, bind=bind), tmp_path / "logs")
        started.append(viewers)
        viewers.attach(Session(tmp_path / "data"))
        return viewers

    yield start
    for viewers in started:
        viewers.close()


def test_the_viewers_listen_on_loopback_only_by_default(running):
    viewers = running("127.0.0.1")
    elsewhere = other_address()
    for name, port in viewer_ports(viewers).items():
        assert listening(port) == {"127.0.0.1"}, name
        if elsewhere is not None:
            assert refused(elsewhere, port), f"{name} answers on {elsewhere}:{port}"


def test_viz_public_binds_the_viewers_to_the_services_host_with_a_warning(running, caplog):
    elsewhere = other_address()
    if elsewhere is None:
        pytest.skip("this machine has no address beyond loopback")
    config = ServiceConfig(data_dir=Path("."), host=elsewhere, token="x" * 16, viz_public=True, rerun="serve")
    with caplog.at_level(logging.WARNING, logger="hilbench.viewers"):
        viewers = running(config.viz().bind)
    assert "no authentication of their own" in caplog.text
    for name, port in viewer_ports(viewers).items():
        assert listening(port) == {elsewhere}, name
        assert refused("127.0.0.1", port)


def test_viz_public_on_loopback_is_refused():
    with pytest.raises(UserInputError, match="--viz-public needs the service bound beyond loopback"):
        ServiceConfig(data_dir=Path("."), viz_public=True)
    assert ServiceConfig(data_dir=Path("."), host="192.0.2.9", token="x" * 16).viz().bind == "127.0.0.1"


@pytest.mark.parametrize(("args", "expected"), [
    (["--rerun", "sometimes"], "--rerun must be one of serve, spawn, save:DIR, off"),
    (["--rerun", "save:/dev/null/dir"], "--rerun save:DIR: cannot make /dev/null/dir (Not a directory)"),
    (["--rerun-memory-limit", "lots"], "--rerun-memory-limit must be a size"),
    (["--viz-public"], "--viz-public needs the service bound beyond loopback"),
])
def test_bad_serve_options_are_one_line(capsys, args, expected):
    assert main(["serve", "--port", "1", *args]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], lines
