"""`POST /api/compare` on the live session and `GET /api/runs/{id}/recording?format=rrd`, through TestClient
with the Rerun stream saving into a folder: the figures come back, the window streams under /compare,
bad input is refused naming the field."""

from __future__ import annotations

import time

import pytest
from conftest import issued
from fastapi.testclient import TestClient
from rerun.chunk import RrdReader

from server.api.config import ServiceConfig
from server.api.main import create_app
from server.errors import UserInputError
from server.service.session import Session
from server.service.window import MAX_WINDOW_S, window_bounds
from tests.test_rerun_stream import scalar_series

pytestmark = pytest.mark.slow
A: dict[str, str] = {}  # alice's X-Client-Id, issued once the service is up


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    folder = tmp_path_factory.mktemp("compare-api")
    (folder / "rrd").mkdir()
    config = ServiceConfig(data_dir=folder, rerun=f"save:{folder / 'rrd'}")
    with TestClient(create_app(config, session=Session(folder)), base_url="http://127.0.0.1:8000") as client:
        deadline = time.monotonic() + 600
        while client.get("/api/state").json()["status"] == "compiling":
            assert time.monotonic() < deadline
            time.sleep(0.2)
        A.update(issued(client, "alice"))
        client.headers.update(A)  # a compare window needs the lease too
        client.folder = folder
        yield client


def test_compare_needs_a_run(api):
    response = api.post("/api/compare", json={})
    assert response.status_code == 409 and "no run is active" in response.json()["detail"]


def test_a_live_window_comes_back_with_the_figures_and_streams_under_compare(api):
    run_id = api.post("/api/sim/start", json={"profile": "idle_injector_cutoff", "mode": "paused"},
                      headers=A).json()["run_id"]
    api.post("/api/sim/step", json={"tasks": 100}, headers=A)
    api.post("/api/snapshots", json={"label": "at 1 s"}, headers=A)
    api.post("/api/sim/step", json={"tasks": 50}, headers=A)
    figures = api.post("/api/compare", json={"start_s": 0.5, "end_s": 1.5}).json()
    assert figures["run_id"] == run_id and figures["success"] is True
    assert figures["from_s"] == 0.0 and figures["start_s"] == 0.5 and figures["end_s"] == pytest.approx(1.5)
    assert 0.0 < figures["errors"]["engine_speed_rpm"]["max"] < 0.05
    later = api.post("/api/compare", json={"start_s": 1.2}).json()  # to now, from the snapshot at 1 s
    assert later["from_s"] == pytest.approx(1.0) and later["end_s"] == pytest.approx(1.5)
    api.post("/api/sim/stop", headers=A)
    record = api.get(f"/api/runs/{run_id}/recording", params={"format": "rrd"})
    assert record.status_code == 200
    path = api.folder / "download.rrd"
    path.write_bytes(record.content)
    series = scalar_series(path)
    assert {"/sim/engine_speed_rpm", "/sim/pedal"} <= set(series) and len(RrdReader(path).blueprints()) == 1
    assert series["/sim/engine_speed_rpm"][0][-1] == 1_500_000_000
    streamed = {e for rrd in (api.folder / "rrd").glob(f"{run_id}*.rrd") for e in scalar_series(rrd)}
    assert {"/compare/reference/engine_speed_rpm", "/compare/error/engine_speed_rpm", "/sim/engine_speed_rpm",
            "/reference/engine_speed_rpm"} <= streamed


@pytest.mark.parametrize(("body", "status", "expected"), [
    ({"start_s": 0.08, "end_s": 0.05}, 422, "start_s must be within"),
    ({"end_s": 99.0}, 422, "end_s must be within"),
    ({"start_s": -1.0}, 422, "start_s"),
    ({"window": 3}, 422, "window"),
    ({"run_id": "nope"}, 422, "run_id"),
    ({"run_id": "r20990101-000000-abcdef"}, 404, "no run"),
])
def test_bad_compare_requests_are_refused_naming_the_field(api, body, status, expected):
    api.post("/api/sim/start", json={"mode": "paused"}, headers=A)
    api.post("/api/sim/step", json={"tasks": 10}, headers=A)
    response = api.post("/api/compare", json=body)
    assert response.status_code == status and expected in response.json()["detail"], response.text


def test_a_window_is_bounded():
    assert window_bounds(None, None, 0.0, 100.0, "run") == (80.0, 100.0)
    assert window_bounds(None, 10.0, 2.0, 100.0, "run") == (2.0, 10.0)
    with pytest.raises(UserInputError, match=f"at most {MAX_WINDOW_S:g} s long"):
        window_bounds(0.0, 400.0, 0.0, 500.0, "run")
    assert window_bounds(0.0, 400.0, 0.0, 500.0, "run", max_s=None) == (0.0, 400.0)
