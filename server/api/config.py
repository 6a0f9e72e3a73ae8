"""How the service is set up: where it listens, its token, its data folder, its viewers."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from pathlib import Path

from server.api.security import split_host
from server.errors import UserInputError
from server.service.can_access import DEFAULT_CAN_INTERFACES, check_can_interfaces
from server.viz.config import DEFAULT_MEMORY_LIMIT, LOOPBACK, VizConfig, check_memory_limit

LOOPBACK_NAMES = {"localhost"}


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and localhost; False for every other address, 0.0.0.0 included."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ServiceConfig:
    """`hilbench serve`'s settings (a token is needed to bind beyond loopback). The viewers (Rerun, viser)
    listen on loopback unless the service is bound wider with a token and `viz_public` says so. A request
    may open only the CAN interfaces of `can_interfaces` (besides `inprocess`)."""

    data_dir: Path
    host: str = "127.0.0.1"
    port: int = 8000
    token: str | None = None
    allowed_hosts: tuple[str, ...] = ()  # names beside loopback and `host` that requests may give as Host
    rerun: str = "off"  # serve, spawn, save:DIR or off (`hilbench serve` defaults to serve)
    viser: bool = False
    viz_public: bool = False
    rerun_memory_limit: str = DEFAULT_MEMORY_LIMIT
    live_reference: bool = True
    can_interfaces: tuple[str, ...] = DEFAULT_CAN_INTERFACES
    xcp_port: int | None = None  # the XCP slave's TCP and UDP port (None: no XCP)
    xcp_public: bool = False

    def __post_init__(self) -> None:
        check_can_interfaces(self.can_interfaces)
        if self.token is not None and len(self.token) < 16:
            raise UserInputError("the token (--token-file or HILBENCH_TOKEN) must be at least 16 characters")
        if not is_loopback(self.host) and self.token is None:
            raise UserInputError(f"--host {self.host} is beyond loopback: give a token (--token-file PATH or "
                                 "HILBENCH_TOKEN), which every request will then need")
        if self.viz_public and is_loopback(self.host):
            raise UserInputError("--viz-public needs the service bound beyond loopback with a token (--host "
                                 "ADDRESS --token-file PATH); on loopback the viewers are on loopback anyway")
        for name in self.allowed_hosts:
            if split_host(name, 0) is None or not split_host(name, 0)[0]:
                raise UserInputError(f"--allow-host must be NAME or NAME:PORT, got {name!r}")
        if self.xcp_public and (is_loopback(self.host) or self.xcp_port is None):
            raise UserInputError("--xcp-public needs --xcp PORT and the service bound beyond loopback with a "
                                 "token (--host ADDRESS --token-file PATH)")

    @property
    def xcp_bind(self) -> str:
        """Where the XCP slave listens: loopback (XCP has no authentication), or with `xcp_public` the
        service's host, as the viewers do with `viz_public`."""
        return self.host if self.xcp_public else LOOPBACK

    def viz(self) -> VizConfig:
        """The viewers' settings (checked: the Rerun mode, a save folder that exists)."""
        return VizConfig(rerun=self.rerun, viser=self.viser, bind=self.host if self.viz_public else LOOPBACK,
                         rerun_memory_limit=check_memory_limit(self.rerun_memory_limit),
                         live_reference=self.live_reference)
