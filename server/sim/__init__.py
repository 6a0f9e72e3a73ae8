"""Everything that computes, in one subpackage per block of the sources' diagrams, bottom up: `events` and
`trucks`; `plant` and `ecu`; `driver` and `identify`; `loop`; `scenarios`; `reference`. A module imports
only from its own layer's package or the layers below, and nothing of the service, the API, the viewers
or the command line (import-linter checks both; the contracts are in pyproject.toml).

Numba's `cache=True` keys a cached kernel on its own file only, so after an edit (or a `git pull`) to a
module it calls, a stale kernel would run the old equations. Unless `NUMBA_CACHE_DIR` is set, the cache
therefore lives in a folder named after a hash of every source file here and in the subpackages (their
paths and contents), so any change, move or rename compiles afresh.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def source_keyed_cache_dir(source_dir: Path, cache_home: Path) -> Path:
    """`cache_home/hilbench/numba/<hash of the *.py files under source_dir, with their relative paths>`."""
    digest = hashlib.sha256()
    for source in sorted(source_dir.rglob("*.py")):
        digest.update(source.relative_to(source_dir).as_posix().encode())
        digest.update(source.read_bytes())
    return cache_home / "hilbench" / "numba" / digest.hexdigest()[:16]


def _use_source_keyed_numba_cache() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    import numba

    cache_home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    numba.config.CACHE_DIR = str(source_keyed_cache_dir(Path(__file__).parent, cache_home))


_use_source_keyed_numba_cache()
