"""`--engine v6` on hilbench run, reference, compare and bench: the V-6's scenarios behind the truck's verbs,
bad input one line with exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from server.commands.v6 import V6_SCENARIOS
from server.sim.si_engine.scenarios import SCENARIOS


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "server", *args], capture_output=True, text=True,
                          timeout=300)


def test_the_cli_lists_every_v6_scenario():
    assert sorted(V6_SCENARIOS) == sorted(SCENARIOS)


def test_run_v6_prints_its_summary_with_the_dtcs():
    result = run_cli("run", "--engine", "v6", "maf_open", "--duration", "12", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["engine"] == "v6" and summary["scenario"] == "maf_open"
    assert summary["dtcs"] == ["P0102"]
    assert summary["simulated_time_s"] == pytest.approx(12.0)


@pytest.mark.parametrize("args, words", [
    (("run", "--engine", "v6", "nope"), "V-6 scenario must be one of"),
    (("run", "--engine", "v6", "idle_load_step", "--truck", "v8_420kw"), "--truck applies to the truck"),
    (("compare", "--engine", "v6", "idle_load_step", "--step", "3e-4"), "dividing the 10000 us ECU task"),
    (("bench", "--engine", "v6", "service"), "name applies to the truck"),
    (("bench", "--engine", "v6", "--only", "fast"), "--only applies to the truck"),
    (("run", "--engine", "v6", "idle_load_step", "--vehicle-bus", "virtual:x"),
     "--vehicle-bus applies to the truck"),
    (("reference", "--engine", "v6", "idle_load_step", "--out", "{missing}/x.csv"), "does not exist"),
])
def test_bad_v6_input_is_one_line_and_exit_2(args, words, tmp_path):
    result = run_cli(*(a.replace("{missing}", str(tmp_path / "missing")) for a in args))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], result.stderr


def test_bench_v6_prints_the_source_table_beside_its_own():
    from server.sim.reference import bench

    if bench.source_table_1() is None:
        pytest.skip(f"the first source's text is not in {bench.seeds_dir()}")
    result = run_cli("bench", "--engine", "v6", "--duration", "2")
    assert result.returncode == 0, result.stderr
    out = result.stdout
    for row in ("reference_variable_step", "fixed_step_uncompensated", "fixed_step_compensated",
                "Fixed-Step RT-Events: RT-LAB 1 CPU (Pentium III)", "crank phase at the end (reset walk)",
                "the same with the fuelling open loop", "its step sweep"):
        assert row in out


def test_compare_v6_writes_the_three_runs_to_rerun_a_view_per_signal(tmp_path):
    from rerun.chunk import RrdReader

    path = tmp_path / "v6.rrd"
    result = run_cli("compare", "--engine", "v6", "idle_load_step", "--duration", "1", "--rrd", str(path))
    assert result.returncode == 0, result.stderr
    assert "crank phase at the end (reset walk)" in result.stdout
    entities = {chunk.entity_path for chunk in RrdReader(path).stream()}
    for run in ("reference", "compensated", "uncompensated"):
        assert f"/v6/engine_speed_rpm/{run}" in entities
    assert len(RrdReader(path).blueprints()) == 1
