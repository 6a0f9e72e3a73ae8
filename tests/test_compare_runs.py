"""Two recorded runs side by side: `POST /api/compare/runs` and `hilbench rerun RUN_A RUN_B`. Two hand-driven
runs of the same set-up with different pedals differ in engine speed (and a run against itself does not),
their events are matched by kind and name, the pair goes to Rerun as run A under /sim, run B under /other and
A minus B under /difference on one time axis from their starts; a branch equals its parent from the snapshot
on when aligned there; by distance, the faster run is placed where the slower drove as far; bad input is
refused naming the field."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from conftest import issued
from fastapi.testclient import TestClient

from server.api.config import ServiceConfig
from server.api.main import create_app
from server.cli import main
from server.service.session import Session
from server.sim.scenarios.recording import Recording
from server.viz.run_pair import SERIES_POINTS, align
from tests.test_rerun_stream import scalar_series

A: dict[str, str] = {}  # alice's X-Client-Id, issued once the service is up


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    """The service saving its Rerun stream into a folder, with two finished 2 s runs in D: pedal 0.2, 0.6."""
    folder = tmp_path_factory.mktemp("compare-runs")
    (folder / "rrd").mkdir()
    config = ServiceConfig(data_dir=folder, rerun=f"save:{folder / 'rrd'}", live_reference=False)
    with TestClient(create_app(config, session=Session(folder)), base_url="http://127.0.0.1:8000") as client:
        A.update(issued(client, "alice"))
        deadline = time.monotonic() + 600
        while client.get("/api/state").json()["status"] == "compiling":
            assert time.monotonic() < deadline
            time.sleep(0.2)
        client.runs = []
        for pedal in (0.2, 0.6):
            started = client.post("/api/sim/start", json={"mode": "paused"}, headers=A)
            client.runs.append(started.json()["run_id"])
            client.put("/api/controls", json={"gear": "D", "pedal": pedal}, headers=A)
            client.post("/api/sim/step", json={"tasks": 200}, headers=A)
            client.post("/api/sim/stop", headers=A)
        client.post("/api/sim/start", json={"mode": "paused"}, headers=A)  # a parent and its branch
        client.put("/api/controls", json={"gear": "D", "pedal": 0.4}, headers=A)
        client.post("/api/sim/step", json={"tasks": 100}, headers=A)
        snapshot = client.post("/api/snapshots", json={"label": "one second"}, headers=A).json()
        client.post("/api/sim/step", json={"tasks": 100}, headers=A)
        client.parent = api_run_id(client)
        client.post(f"/api/snapshots/{snapshot['result']['snapshot']['id']}/restore", headers=A)
        client.post("/api/sim/step", json={"tasks": 100}, headers=A)
        client.branch = api_run_id(client)
        client.post("/api/sim/stop", headers=A)
        client.folder = folder
        yield client


def api_run_id(client) -> str:
    return client.get("/api/state").json()["run_id"]


def test_two_runs_come_back_with_their_differences_and_events(api):
    a, b = api.runs
    figures = api.post("/api/compare/runs", headers=A, json={"run_a": a, "run_b": b, "series": [
        "engine_speed_rpm", "no_such_signal"]}).json()
    assert figures["run_a"] == a and figures["aligned"] == "start"
    assert figures["common_s"] == pytest.approx(2.0, abs=0.02)
    assert figures["differences"]["pedal"]["max"] == pytest.approx(0.4)
    assert figures["differences"]["engine_speed_rpm"]["rms"] > 10.0
    pedal = [e for e in figures["events"] if e["kind"] == "command" and e["name"] == "controls"]
    assert pedal and pedal[0]["difference_s"] == pytest.approx(0.0)
    same = api.post("/api/compare/runs", headers=A, json={"run_a": a, "run_b": a}).json()
    assert all(d["max"] == 0.0 for d in same["differences"].values() if d["max"] is not None)
    series = scalar_series(api.folder / "rrd" / f"{figures['rerun_recording']}.rrd")
    t, difference = series["/difference/engine_speed_rpm"]
    _, sim = series["/sim/engine_speed_rpm"]
    _, other = series["/other/engine_speed_rpm"]
    np.testing.assert_allclose(difference, sim[:t.size] - other[:t.size])
    assert t[0] == 0 and t[-1] == pytest.approx(2e9, abs=2e7)
    traced = figures["series"]  # what the cockpit overlays: each run's rows as Rerun has them
    assert set(traced["b"]["values"]) == {"engine_speed_rpm"}
    np.testing.assert_array_equal(traced["b"]["values"]["engine_speed_rpm"], other)
    np.testing.assert_array_equal(traced["a"]["values"]["engine_speed_rpm"], sim)
    assert traced["a"]["time_s"][0] == traced["b"]["time_s"][0] == 0.0
    np.testing.assert_array_equal(traced["difference"]["values"]["engine_speed_rpm"], difference)
    np.testing.assert_allclose(traced["difference"]["time_s"], t / 1e9)


def test_a_branch_aligned_at_its_snapshot_equals_its_parent_from_there_on(api):
    body = {"run_a": api.parent, "run_b": api.branch}
    at_start = api.post("/api/compare/runs", headers=A, json=body).json()
    figures = api.post("/api/compare/runs", headers=A, json={**body, "align": "snapshot"}).json()
    assert figures["aligned"] == "snapshot" and figures["origin_a_s"] == pytest.approx(1.0, abs=0.011)
    assert figures["common_s"] == pytest.approx(1.0, abs=0.02)
    assert figures["differences"]["engine_speed_rpm"]["max"] == 0.0  # the same commands: the same trace
    assert at_start["differences"]["engine_speed_rpm"]["max"] > 10.0  # its first second against the parent's
    swapped = api.post("/api/compare/runs", headers=A, json={"run_a": api.branch, "run_b": api.parent,
                                                             "align": "snapshot"})
    assert swapped.status_code == 422 and "to be a branch of run A" in swapped.json()["detail"]


def test_by_distance_the_faster_run_is_placed_where_the_slower_drove_as_far(api):
    slow, fast = api.runs
    body = {"run_a": slow, "run_b": fast, "align": "distance", "series": ["distance_m"]}
    figures = api.post("/api/compare/runs", headers=A, json=body).json()
    assert figures["aligned"] == "distance" and figures["common_samples"] > 50
    assert figures["differences"]["distance_m"]["max"] < 0.05  # the same place, up to one step's travel
    at_start = api.post("/api/compare/runs", headers=A, json={"run_a": slow, "run_b": fast}).json()
    assert at_start["differences"]["distance_m"]["max"] > 10 * figures["differences"]["distance_m"]["max"]
    series = scalar_series(api.folder / "rrd" / f"{figures['rerun_recording']}.rrd")
    t_fast, _ = series["/other/distance_m"]
    t_slow, _ = series["/sim/distance_m"]
    assert t_fast[-1] <= t_slow[-1] and t_fast.size < 0.9 * t_slow.size  # it got as far in fewer steps
    np.testing.assert_allclose(figures["series"]["b"]["time_s"], t_fast / 1e9)


def test_the_series_of_a_long_pair_are_thinned_to_what_a_plot_shows():
    time_s = np.arange(50_001) * 0.01  # 500 s at 100 Hz
    run = Recording(Path("long.mf4"), time_s, {"engine_speed_rpm": time_s * 2.0}, {}, ())
    series = align(run, run).series(run, run, ["engine_speed_rpm"])
    for part in ("a", "b", "difference"):
        times = series[part]["time_s"]
        assert SERIES_POINTS // 2 < len(times) <= SERIES_POINTS and times[0] == 0.0
        assert len(series[part]["values"]["engine_speed_rpm"]) == len(times)
    assert series["a"]["values"]["engine_speed_rpm"][-1] == pytest.approx(2 * series["a"]["time_s"][-1])


@pytest.mark.parametrize(("body", "status", "says"), [
    ({"run_a": "r20990101-000000-abcdef", "run_b": "r20990101-000000-abcdef"}, 404, "no run"),
    ({"run_a": "nope", "run_b": "nope"}, 422, "run_a"),
    ({"run_a": "r20990101-000000-abcdef"}, 422, "run_b"),
    ({"run_a": "r20990101-000000-abcdef", "run_b": "r20990101-000000-abcdef", "align": "end"}, 422, "align"),
])
def test_bad_pairs_are_refused_naming_the_field(api, body, status, says):
    response = api.post("/api/compare/runs", headers=A, json=body)
    assert response.status_code == status and says in str(response.json()["detail"])


def test_hilbench_rerun_of_two_runs_writes_the_pair_and_prints_figures(api, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("HILBENCH_DATA_DIR", str(api.folder))
    a, b = api.runs
    out = tmp_path / "pair.rrd"
    assert main(["rerun", a, b, "--rrd", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"**{a}** against **{b}**" in printed and "| engine_speed_rpm |" in printed
    series = scalar_series(out)
    assert {"/sim/engine_speed_rpm", "/other/engine_speed_rpm", "/difference/engine_speed_rpm"} <= set(series)
    assert main(["rerun", a, b, "--reference"]) == 2
    assert main(["rerun", api.parent, api.branch, "--align", "snapshot", "--rrd", str(out)]) == 0
    assert "aligned at the snapshot" in capsys.readouterr().out
    assert main(["rerun", a, b, "--align", "snapshot", "--rrd", str(out)]) == 2
    assert "to be a branch of run A" in capsys.readouterr().err
