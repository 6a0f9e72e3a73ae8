"""Replay: a session driven by hand with faults, tuning and a restore, rerun from its command log, equals
its recording bit for bit (the branch and the run it branched from), from the API and `hilbench replay`."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from server.service.registry import RunRegistry
from server.service.replay import replay_run
from server.service.session import Session
from server.sim.scenarios.recording import read_recording


@pytest.fixture(scope="module")
def driven(tmp_path_factory):
    """A hand-driven session: D, pedal, a fault, parameters, a snapshot, a restore, DTCs cleared."""
    folder = tmp_path_factory.mktemp("replay")
    session = Session(folder)
    session.start()
    call = session.call
    call("start", {"mode": "paused", "seed": 7, "record_hz": 50})
    call("step", {"tasks": 50})
    call("controls", {"pedal": 0.5, "gear": "D"})
    call("step", {"tasks": 600})
    call("fault_add", {"target": "cyl3", "kind": "injector_off"})
    call("params", {"values": {"head_wind_m_s": 8.0, "sensor_noise_factor": 3.0}})
    call("step", {"tasks": 300})
    snapshot = call("snapshot", {"label": "x"})["result"]["snapshot"]["id"]
    call("controls", {"pedal": 0.2, "brake": 0.3, "cruise": "set"})
    call("step", {"tasks": 300})
    call("restore", {"id": snapshot})
    call("controls", {"pedal": 0.9})
    call("dtcs_clear", {})
    call("mode", {"mode": "fast"})
    session.call("pause", {})
    call("step", {"tasks": 200})
    call("stop", {})
    session.shutdown()
    return folder


def test_the_branch_and_its_parent_replay_bit_for_bit(driven):
    registry = RunRegistry(driven)
    runs = registry.list()
    branch = next(r for r in runs if r.parent_run is not None)
    parent = registry.get(branch.parent_run)
    assert (branch.status, parent.status) == ("finished", "branched") and branch.parent_snapshot == "s1"
    for row in (branch, parent):
        result = replay_run(registry, row.id)
        assert result.identical, result.first_difference
        assert result.signals == 46 and result.rows == read_recording(row.recording).time_s.size
    assert replay_run(registry, branch.id).commands == 5  # the parent's 3 to the snapshot, the branch's 2


def test_hilbench_replay_says_identical_and_writes_the_replayed_recording(driven, tmp_path):
    registry = RunRegistry(driven)
    branch = next(r for r in registry.list() if r.parent_run is not None)
    out = tmp_path / "again.csv"
    child = subprocess.run([sys.executable, "-m", "server", "replay", branch.id, "--json", "--out", str(out)],
                           capture_output=True, text=True, env={"HILBENCH_DATA_DIR": str(driven),
                                                                "PATH": "/usr/bin:/bin"}, timeout=600)
    assert child.returncode == 0, child.stderr
    summary = json.loads(child.stdout)
    assert summary["identical"] and summary["recording"] == str(out)
    assert read_recording(out).time_s.size == summary["rows"]


def test_replay_of_an_unknown_or_malformed_run_is_one_line_and_exit_2(driven):
    for run_id, words in (("r20260101-000000-abcdef", "no run 'r20260101-000000-abcdef'"),
                          ("../x", "run id must look like")):
        child = subprocess.run([sys.executable, "-m", "server", "replay", run_id], capture_output=True,
                               text=True, env={"HILBENCH_DATA_DIR": str(driven), "PATH": "/usr/bin:/bin"},
                               timeout=120)
        assert child.returncode == 2 and words in child.stderr and child.stderr.count("\n") == 1
