"""Which CAN interfaces a request may open: the operator's choice (`hilbench serve --can-interfaces`, kept in
the service's config), never the request's. `inprocess` opens nothing of the host and is always allowed;
every other interface needs the operator's leave, checked here before anything opens it."""

from __future__ import annotations

from collections.abc import Collection

from server.errors import UserInputError
from server.sim.ecu.boundary import DEFAULT_PROCESS_INTERFACE, python_can_interfaces

IN_PROCESS = "inprocess"
# python-can's in-process bus (nothing of the host) and the ECU process's default transport (multicast on
# the local link, hop limit 1: no CAN hardware of the host)
DEFAULT_CAN_INTERFACES = ("virtual", DEFAULT_PROCESS_INTERFACE)
NO_INTERFACES = "none"
OPTION = "hilbench serve --can-interfaces"


def parse_can_interfaces(text: str) -> tuple[str, ...]:
    """`--can-interfaces`' value: a comma-separated list of python-can interfaces, or `none`."""
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    return () if names == (NO_INTERFACES,) else check_can_interfaces(names)


def check_can_interfaces(names: Collection[str]) -> tuple[str, ...]:
    """The operator's list, each an interface the bench can open."""
    known = python_can_interfaces()
    for name in names:
        if name not in known:
            raise UserInputError(f"--can-interfaces: unknown interface {name!r}; interfaces are "
                                 f"{', '.join(known)} (or {NO_INTERFACES})")
    return tuple(names)


def check_can_interface(field: str, interface: str, allowed: Collection[str]) -> None:
    """Refuse an interface the operator did not allow, naming `field` and what is allowed."""
    if interface != IN_PROCESS and interface not in allowed:
        raise UserInputError(f"{field}: CAN interface {interface} is not allowed here; allowed: "
                             f"{', '.join((IN_PROCESS, *allowed))} (the operator's choice: {OPTION})")


def check_can_bus(field: str, bus: str, allowed: Collection[str]) -> None:
    """A driver profile's `bus` (`inprocess` or `INTERFACE:CHANNEL`) checked as `check_can_interface`."""
    check_can_interface(f"{field}: {bus!r}", bus.partition(":")[0], allowed)


def check_ecu_request(ecu: dict | None, allowed: Collection[str]) -> None:
    """A start request's `ecu` (kind, interface): the interface a non-builtin FMR would open, its default
    included, checked as `check_can_interface`."""
    if ecu and ecu.get("kind", "builtin") != "builtin":
        check_can_interface("ecu.interface", ecu.get("interface") or DEFAULT_PROCESS_INTERFACE, allowed)
