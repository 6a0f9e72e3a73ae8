"""Compiled kernels never come from a stale cache: the cache folder follows every source file in sim/."""

import os
import shutil
from pathlib import Path

import numba
import pytest

import server.sim
from server.sim import source_keyed_cache_dir

SIM_DIR = Path(server.sim.__file__).parent


@pytest.fixture
def sim_copy(tmp_path: Path) -> Path:
    sources = tmp_path / "sim"
    shutil.copytree(SIM_DIR, sources, ignore=shutil.ignore_patterns("__pycache__", "*.dbc"))
    return sources


@pytest.mark.parametrize("module", ["plant/engine.py", "ecu/pld.py", "loop/periods.py", "__init__.py"])
def test_editing_any_sim_module_moves_the_cache(sim_copy, tmp_path, module):
    before = source_keyed_cache_dir(sim_copy, tmp_path)
    assert source_keyed_cache_dir(sim_copy, tmp_path) == before
    source = sim_copy / module
    source.write_text(source.read_text() + "\n# an edit in a module other kernels call\n")
    assert source_keyed_cache_dir(sim_copy, tmp_path) != before


def test_moving_a_module_between_subpackages_moves_the_cache(sim_copy, tmp_path):
    before = source_keyed_cache_dir(sim_copy, tmp_path)
    (sim_copy / "plant" / "tables.py").rename(sim_copy / "driver" / "tables.py")
    assert source_keyed_cache_dir(sim_copy, tmp_path) != before


def test_numba_uses_the_source_keyed_folder_unless_told_otherwise():
    if os.environ.get("NUMBA_CACHE_DIR"):
        pytest.skip("NUMBA_CACHE_DIR is set, and a user's setting wins")
    assert Path(numba.config.CACHE_DIR).name == source_keyed_cache_dir(SIM_DIR, Path("/")).name
