"""The service logs the bus of every run beside its recording: `GET /api/runs/{id}/can` as MDF4 bus
logging (asammdf's extract_bus_logging decodes it), BLF or ASC, whose engine speed is the recording's."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import issued, service_client

from server.sim.ecu.j1939 import VEHICLE_DBC_PATH, vehicle_dbc
from server.sim.scenarios.can_log import read_can_log
from server.sim.scenarios.recording import read_recording

A: dict[str, str] = {}  # alice's X-Client-Id, issued once the service is up


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    with service_client(tmp_path_factory.mktemp("service")) as client:
        A.update(issued(client, "alice"))
        yield client


def test_a_runs_bus_downloads_as_mf4_blf_and_asc_and_decodes_to_its_recording(api, tmp_path):
    from asammdf import MDF

    run_id = api.post("/api/sim/start", json={"mode": "paused"}, headers=A).json()["run_id"]
    api.put("/api/controls", json={"pedal": 0.4}, headers=A)
    api.post("/api/sim/step", json={"tasks": 150}, headers=A)
    assert api.get(f"/api/runs/{run_id}/can").status_code == 409  # still running
    api.post("/api/sim/stop", headers=A)
    recording = read_recording(api.get(f"/api/runs/{run_id}").json()["recording"])
    speed = recording.signals["engine_speed_measured_rpm"]
    for fmt in ("mf4", "blf", "asc"):
        response = api.get(f"/api/runs/{run_id}/can", params={"format": fmt})
        assert response.status_code == 200, response.text
        path = tmp_path / f"bus.{fmt}"
        path.write_bytes(response.content)
        frames = read_can_log(path)
        eec1 = vehicle_dbc().database.get_message_by_name("EEC1")
        mine = frames.can_id == eec1.frame_id
        assert mine.sum() == 151  # every 10 ms task, the first at the run's start
        decoded = np.array([eec1.decode(bytes(d))["EngineSpeed"] for d in frames.data[mine]])
        index = np.searchsorted(recording.time_s, frames.time_s[mine] - 1e-9)
        assert np.all(np.abs(decoded - speed[index]) <= 0.125)
    with MDF(tmp_path / "bus.mf4") as mdf:
        extracted = mdf.extract_bus_logging({"CAN": [(str(VEHICLE_DBC_PATH), 0)]})
        assert len(extracted.get("EEC1.EngineSpeed").samples) == 151
    assert api.get(f"/api/runs/{run_id}/can", params={"format": "trc"}).status_code == 422
    assert api.get("/api/runs/r-nope/can").status_code in (404, 422)
