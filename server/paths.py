"""Where the bench finds its own files (web/, driver_profiles/, campaigns/) and the user's data, from any
cwd."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from server.errors import NotFound, UserInputError

PROJECT_ROOT = Path(__file__).resolve().parent.parent
WEB_DIR = PROJECT_ROOT / "web"
PROFILES_DIR = PROJECT_ROOT / "driver_profiles"
CAMPAIGNS_DIR = PROJECT_ROOT / "campaigns"
FILE_MAX_BYTES = 16 * 2**20  # a file a request names (a VECTO job, a cycle, a turbo model)


def data_dir() -> Path:
    """Recordings and the run registry: `HILBENCH_DATA_DIR`, default `~/.local/share/hilbench` (made if
    missing); a UserInputError naming the folder when it cannot be made."""
    configured = os.environ.get("HILBENCH_DATA_DIR")
    path = Path(configured) if configured else Path.home() / ".local" / "share" / "hilbench"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise UserInputError(f"data folder {path} (HILBENCH_DATA_DIR): is a file, not a folder") from None
    except OSError as exc:
        raise UserInputError(f"data folder {path} (HILBENCH_DATA_DIR): cannot be made "
                             f"({exc.strerror or exc})") from None
    return path


def writable_data_dir() -> Path:
    """The data folder (`data_dir`) once a file could be written and removed in it: what a service needs
    before it records anything."""
    path = data_dir()
    try:
        with tempfile.TemporaryFile(dir=path, prefix=".hilbench-probe-"):
            pass
    except OSError as exc:
        raise UserInputError(f"data folder {path} (HILBENCH_DATA_DIR): cannot be written "
                             f"({exc.strerror or exc})") from None
    return path


def vecto_dir() -> Path:
    """VECTO reference data: `HILBENCH_VECTO_DIR`, default `../shared/data/vecto` beside the checkout."""
    configured = os.environ.get("HILBENCH_VECTO_DIR")
    if configured:
        return Path(configured)
    return PROJECT_ROOT.parent / "shared" / "data" / "vecto"


def find_yaml(name_or_path: str, folder: Path, kind: str) -> Path:
    """A path as given, or a name in `folder` (with or without .yaml); else a UserInputError listing what
    `folder` has (`kind` names the thing: profile, campaign)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    for candidate in (folder / name_or_path, folder / f"{name_or_path}.yaml"):
        if candidate.is_file():
            return candidate
    available = ", ".join(sorted(p.stem for p in folder.glob("*.yaml"))) or "none"
    raise UserInputError(f"{kind} {name_or_path!r} not found (as a path or in {folder.name}/: {available})")


def confined_file(field: str, name: str, folder: Path, suffixes: tuple[str, ...], what: str,
                  hint: str = "") -> Path:
    """`name` as a file inside `folder` (links followed) ending in one of `suffixes` (the first added to a
    name without one of them), of at most FILE_MAX_BYTES, checked before anything reads it: where a request
    names a file. Else NotFound naming `field` and the folder (`what`, then `hint`), worded alike whether or
    not a file is at that path, so a request learns nothing of what lies outside."""
    base = folder.resolve()
    try:
        path = (base / name).resolve()
        if path.suffix.lower() not in suffixes:
            path = path.with_name(path.name + suffixes[0])
        inside = path.is_relative_to(base) and path.is_file()
    except (OSError, ValueError):  # a name too long, a NUL byte
        inside = False
    if not inside:
        raise NotFound(f"{field} {name!r} is not a {' or '.join(suffixes)} file under {what} {base}{hint}")
    size = path.stat().st_size
    if size > FILE_MAX_BYTES:
        raise UserInputError(f"{field} {name!r}: {size} bytes; a file a request names may have at most "
                             f"{FILE_MAX_BYTES}")
    return path
