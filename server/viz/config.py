"""How the viewers beside the service run: `hilbench serve --rerun serve|spawn|save:DIR|off`, the viser
scene on or off, where they listen, the Rerun server's memory limit. Checked when it is made, so a bad
option is one line before anything starts."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from server.errors import UserInputError

log = logging.getLogger("hilbench.viewers")

DEFAULT_MEMORY_LIMIT = "512MiB"
RERUN_MODES = ("serve", "spawn", "save:DIR", "off")
LOOPBACK = "127.0.0.1"
PUBLIC_WARNING = ("--viz-public: Rerun's gRPC server and web viewer and the viser scene listen on {host} "
                  "with no authentication of their own; anyone who reaches {host} sees the live bench")


@dataclass(frozen=True)
class VizConfig:
    """How the viewers run: the Rerun mode, the viser scene on or off, where they listen."""

    rerun: str = "off"
    viser: bool = False
    bind: str = LOOPBACK
    rerun_memory_limit: str = DEFAULT_MEMORY_LIMIT
    live_reference: bool = True

    def __post_init__(self) -> None:
        if self.bind != LOOPBACK:
            log.warning(PUBLIC_WARNING.format(host=self.bind))
        if self.rerun not in ("serve", "spawn", "off") and not self.rerun.startswith("save:"):
            raise UserInputError(f"--rerun must be one of {', '.join(RERUN_MODES)}, got {self.rerun!r}")
        folder = self.save_dir
        if folder is not None and not folder.is_dir():
            raise UserInputError(f"--rerun save:DIR: directory {folder} does not exist")

    @property
    def save_dir(self) -> Path | None:
        return Path(self.rerun[len("save:"):]).expanduser() if self.rerun.startswith("save:") else None


def check_memory_limit(text: str) -> str:
    """A size as the rerun program takes it: a number with B, KB, MB, GB, KiB, MiB or GiB, or a percent."""
    number = text.rstrip("%BKMGTibk")
    unit = text[len(number):]
    try:
        ok = float(number) > 0 and unit in ("%", "B", "KB", "MB", "GB", "KiB", "MiB", "GiB")
    except ValueError:
        ok = False
    if not ok:
        raise UserInputError(f"--rerun-memory-limit must be a size such as 512MiB, 2GB or 25%, got {text!r}")
    return text
