"""Where the bench finds its own files (web/, driver_profiles/, campaigns/) and the user's data, from any
cwd."""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
WEB_DIR = PROJECT_ROOT / "web"
PROFILES_DIR = PROJECT_ROOT / "driver_profiles"
CAMPAIGNS_DIR = PROJECT_ROOT / "campaigns"


def data_dir() -> Path:
    """Recordings and the run registry: `HILBENCH_DATA_DIR`, default `~/.local/share/hilbench`."""
    configured = os.environ.get("HILBENCH_DATA_DIR")
    path = Path(configured) if configured else Path.home() / ".local" / "share" / "hilbench"
    path.mkdir(parents=True, exist_ok=True)
    return path


def vecto_dir() -> Path:
    """VECTO reference data: `HILBENCH_VECTO_DIR`, default `../shared/data/vecto` beside the checkout."""
    configured = os.environ.get("HILBENCH_VECTO_DIR")
    if configured:
        return Path(configured)
    return PROJECT_ROOT.parent / "shared" / "data" / "vecto"
