"""What the cockpit reads from the API beside the service's own contract: the person's controls in the
state (the levers it shows) and a finished run's events (the markers of a replay)."""

from __future__ import annotations

import pytest
from conftest import issued, service_client

A: dict[str, str] = {}  # the X-Client-Id of the test's client, issued once the service is up


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cockpit-api")
    with service_client(folder) as client:
        A.update(issued(client, "cockpit"))
        yield client


def test_the_state_carries_the_persons_controls_as_last_set(api):
    assert api.post("/api/sim/start", json={"mode": "paused"}, headers=A).status_code == 200
    assert api.get("/api/state").json()["controls"] == {
        "pedal": 0.0, "brake": 0.0, "gear": "N", "clutch": "auto", "clutch_pedal": 0.0,
        "engine_brake_stage": 0, "retarder": 0.0}
    api.put("/api/controls", json={"gear": "D", "engine_brake_stage": 2, "retarder": 0.4}, headers=A)
    controls = api.get("/api/state").json()["controls"]
    assert (controls["gear"], controls["engine_brake_stage"], controls["retarder"]) == ("D", 2, 0.4)
    api.post("/api/sim/stop", headers=A)
    assert api.get("/api/state").json()["controls"] is None


def test_a_finished_runs_events_are_read_from_its_recording(api):
    run_id = api.post("/api/sim/start", json={"mode": "paused"}, headers=A).json()["run_id"]
    running = api.get(f"/api/runs/{run_id}/events")
    assert running.status_code == 409 and "has no recording yet" in running.json()["detail"]
    api.put("/api/controls", json={"pedal": 0.5, "gear": "D"}, headers=A)
    api.post("/api/sim/step", json={"tasks": 300}, headers=A)
    api.post("/api/faults", json={"target": "cyl3", "kind": "injector_off"}, headers=A)
    api.patch("/api/params", json={"values": {"idle_speed_rpm": 600}}, headers=A)
    api.post("/api/sim/step", json={"tasks": 100}, headers=A)
    api.post("/api/sim/stop", headers=A)
    events = api.get(f"/api/runs/{run_id}/events").json()
    kinds = {e["kind"] for e in events}
    assert {"command", "shift", "fault_on", "param"} <= kinds
    fault = next(e for e in events if e["kind"] == "fault_on")
    assert fault["name"] == "cyl3" and fault["time_s"] == pytest.approx(3.0)
    assert [e["time_s"] for e in events] == sorted(e["time_s"] for e in events)
    assert api.get("/api/runs/r20000101-000000-000000/events").status_code == 404
