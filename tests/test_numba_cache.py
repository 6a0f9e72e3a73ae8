"""Compiled kernels never come from a stale cache: the cache folder follows every source file in sim/."""

import os
import shutil
from pathlib import Path

import numba
import pytest

import server.sim
from server.sim import source_keyed_cache_dir

SIM_DIR = Path(server.sim.__file__).parent


def test_editing_any_sim_module_moves_the_cache(tmp_path):
    sources = tmp_path / "sim"
    shutil.copytree(SIM_DIR, sources, ignore=shutil.ignore_patterns("__pycache__", "*.dbc"))
    before = source_keyed_cache_dir(sources, tmp_path)
    assert source_keyed_cache_dir(sources, tmp_path) == before
    engine = sources / "engine.py"
    engine.write_text(engine.read_text() + "\n# an edit in a module other kernels call\n")
    assert source_keyed_cache_dir(sources, tmp_path) != before


def test_numba_uses_the_source_keyed_folder_unless_told_otherwise():
    if os.environ.get("NUMBA_CACHE_DIR"):
        pytest.skip("NUMBA_CACHE_DIR is set, and a user's setting wins")
    assert Path(numba.config.CACHE_DIR).name == source_keyed_cache_dir(SIM_DIR, Path("/")).name
