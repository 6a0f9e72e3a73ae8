"""The ECU boundary: which FMR the bench talks to (`EcuSpec`: builtin, process or external) and the
python-can bus it talks over.

`builtin` is the compiled in-process FMR. `process` is the bench's own FMR in a process of its own
(`hilbench ecu fmr`), on python-can's `udp_multicast` by default (no kernel module; each run gets a group
and port of its own, so parallel runs never see each other's frames). `external` is any FMR on any
interface python-can opens; the bench only opens the bus. A udp_multicast channel is `GROUP:PORT` (IPv4)
or a bare group on python-can's default port 43113.
"""

from __future__ import annotations

import errno
import random
import socket
from dataclasses import dataclass

from server.errors import UserInputError

ECU_KINDS = ("builtin", "process", "external")
DEFAULT_PROCESS_INTERFACE = "udp_multicast"
UDP_DEFAULT_PORT = 43113


@dataclass(frozen=True)
class EcuSpec:
    """Which FMR a run has: its kind, the python-can interface and channel, and lockstep or free-running."""

    kind: str = "builtin"
    interface: str | None = None
    channel: str | None = None
    lockstep: bool = False

    def __post_init__(self) -> None:
        if self.kind not in ECU_KINDS:
            raise UserInputError(f"--ecu must be one of {list(ECU_KINDS)}, got {self.kind!r}")
        if self.kind == "builtin" and (self.interface or self.channel or self.lockstep):
            raise UserInputError("--can-interface, --can-channel and --lockstep apply to --ecu process or "
                                 "external, not builtin")
        if self.kind == "external" and not self.interface:
            raise UserInputError("--ecu external needs --can-interface (the python-can interface of the FMR)")
        if self.interface is not None:
            check_interface(self.interface)

    def resolved(self) -> EcuSpec:
        """This spec with the defaults filled in: `process` on udp_multicast, a fresh channel per run."""
        if self.kind == "builtin":
            return self
        interface = self.interface or DEFAULT_PROCESS_INTERFACE
        channel = self.channel or fresh_channel(interface)
        return EcuSpec(self.kind, interface, channel, self.lockstep)

    def as_dict(self) -> dict:
        return {"kind": self.kind, "interface": self.interface, "channel": self.channel,
                "lockstep": self.lockstep}


def python_can_interfaces() -> tuple[str, ...]:
    """The interface names python-can knows."""
    import can

    return tuple(sorted(can.VALID_INTERFACES))


def check_interface(interface: str) -> None:
    """UserInputError naming --can-interface unless python-can knows the interface."""
    known = python_can_interfaces()
    if interface not in known:
        raise UserInputError(f"--can-interface must be one of python-can's interfaces {list(known)}, "
                             f"got {interface!r}")


def fresh_channel(interface: str) -> str:
    """A channel no other run uses: a random administratively scoped group and port on udp_multicast, a
    random name on virtual; other interfaces name their hardware channel, so one must be given."""
    rng = random.SystemRandom()
    if interface == "udp_multicast":
        return f"239.255.{rng.randrange(256)}.{rng.randrange(1, 255)}:{rng.randrange(20000, 60000)}"
    if interface == "virtual":
        return f"hilbench-{rng.getrandbits(48):012x}"
    raise UserInputError(f"--can-channel is needed with --can-interface {interface} (e.g. can0)")


def udp_group_port(channel: str) -> tuple[str, int]:
    """(group, port) of a udp_multicast channel `GROUP[:PORT]` (IPv4), checked."""
    group, _, port_text = channel.partition(":")
    try:
        packed = socket.inet_aton(group)
        port = int(port_text) if port_text else UDP_DEFAULT_PORT
    except (OSError, ValueError):
        raise UserInputError(f"--can-channel on udp_multicast must be GROUP[:PORT] with an IPv4 multicast "
                             f"group in 224.0.0.0/4 and a port 1..65535, got {channel!r}") from None
    if not (224 <= packed[0] <= 239 and 1 <= port <= 65535):
        raise UserInputError(f"--can-channel on udp_multicast must be GROUP[:PORT] with an IPv4 multicast "
                             f"group in 224.0.0.0/4 and a port 1..65535, got {channel!r}")
    return group, port


def check_multicast_route(group: str, port: int) -> None:
    """UserInputError when this machine has no route for the multicast group (udp_multicast goes out on
    an interface with the MULTICAST flag, never on lo alone)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect((group, port))
    except OSError as exc:
        if exc.errno in (errno.ENETUNREACH, errno.EHOSTUNREACH, errno.EADDRNOTAVAIL):
            raise UserInputError(f"--can-interface udp_multicast: this machine has no route for multicast "
                                 f"group {group} (it needs an interface with the MULTICAST flag and a route, "
                                 f"e.g. a default route; or use SocketCAN vcan)") from None
        raise
    finally:
        probe.close()


def open_can_bus(interface: str, channel: str):
    """A python-can bus on `interface` and `channel`, or a UserInputError naming the option that failed."""
    check_interface(interface)
    import can

    options: dict = {}
    if interface == "udp_multicast":
        channel, port = udp_group_port(channel)
        check_multicast_route(channel, port)
        options["port"] = port
    elif interface == "virtual":
        options["preserve_timestamps"] = True
    try:
        return can.Bus(interface=interface, channel=channel, **options)
    except (OSError, can.CanError, ValueError, ImportError) as exc:
        raise UserInputError(f"--can-channel {channel!r} does not open on --can-interface {interface}: "
                             f"{exc}") from None
