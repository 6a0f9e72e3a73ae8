"""Everything that computes; imports nothing from server.api or server.viz.

Numba's `cache=True` keys a cached kernel on its own file only, so after an edit (or a `git pull`) to a
module it calls, a stale kernel would run the old equations. Unless `NUMBA_CACHE_DIR` is set, the cache
therefore lives in a folder named after a hash of every source file here, so any change compiles afresh.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def source_keyed_cache_dir(source_dir: Path, cache_home: Path) -> Path:
    """`cache_home/hilbench/numba/<hash of the *.py files in source_dir>`."""
    digest = hashlib.sha256()
    for source in sorted(source_dir.glob("*.py")):
        digest.update(source.name.encode())
        digest.update(source.read_bytes())
    return cache_home / "hilbench" / "numba" / digest.hexdigest()[:16]


def _use_source_keyed_numba_cache() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    import numba

    cache_home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    numba.config.CACHE_DIR = str(source_keyed_cache_dir(Path(__file__).parent, cache_home))


_use_source_keyed_numba_cache()
