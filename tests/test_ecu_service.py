"""The service's start request picks the FMR: a lockstep process FMR stepped from the service records what
the builtin one records, bit for bit, and refuses tuning the FMR it does not run; an interface the service
does not allow is refused (422)."""

from __future__ import annotations

import pytest
from conftest import issued, ready, service_client

from server.sim.scenarios.recording import read_recording


@pytest.mark.slow
def test_a_lockstep_process_fmr_in_the_service_records_the_builtin_run(tmp_path):
    with service_client(tmp_path) as api:
        A = issued(api)
        recordings = {}
        for kind, ecu in (("builtin", {}), ("process", {"kind": "process", "lockstep": True})):
            response = api.post("/api/sim/start", json={"profile": "idle_injector_cutoff", "mode": "paused",
                                                        "ecu": ecu}, headers=A)
            assert response.status_code == 200, response.text
            run_id = response.json()["run_id"]
            assert api.post("/api/sim/step", json={"tasks": 300}, headers=A).status_code == 200
            state = api.get("/api/state").json()
            assert state["ecu"]["kind"] == kind and state["lamps"]["ecu_silent"] is False
            link = state["ecu_link"]
            if kind == "builtin":
                assert link is None
            else:
                assert link["tasks"] >= 300 and link["frames_missing"] == link["frames_unexpected"] == 0
            if kind == "process":  # the bench's own FMR copy is not the one running: its tuning is refused
                refused = api.patch("/api/params", json={"values": {"cruise_kp_nm_per_kmh": 100}}, headers=A)
                assert refused.status_code == 422
                assert "cruise_kp_nm_per_kmh is the FMR's" in refused.json()["detail"]
            api.post("/api/sim/stop", headers=A)
            recordings[kind] = read_recording(api.get(f"/api/runs/{run_id}").json()["recording"])
        builtin, process = recordings["builtin"], recordings["process"]
        assert builtin.time_s.tobytes() == process.time_s.tobytes() and builtin.time_s[-1] >= 2.99
        for name, values in builtin.signals.items():
            assert values.tobytes() == process.signals[name].tobytes(), name
        assert [(e.time_s, e.kind) for e in builtin.events] == [(e.time_s, e.kind) for e in process.events]


def test_an_interface_the_service_does_not_allow_is_refused(tmp_path):
    with service_client(tmp_path) as api:
        A = issued(api)
        response = api.post("/api/sim/start", json={"ecu": {"kind": "external", "interface": "socketcan",
                                                            "channel": "can0"}}, headers=A)
        assert response.status_code == 422 and "interface" in response.text
        assert api.get("/api/state").json()["status"] == "idle"


def test_an_ecu_process_needs_the_operators_leave_for_its_default_transport(tmp_path):
    from fastapi.testclient import TestClient

    from server.api.config import ServiceConfig
    from server.api.main import create_app
    from server.service.session import Session

    config = ServiceConfig(data_dir=tmp_path, can_interfaces=("virtual",))
    session = Session(tmp_path)
    with TestClient(create_app(config, session=session), base_url="http://127.0.0.1:8000") as api:
        ready(session)
        A = issued(api)
        response = api.post("/api/sim/start", json={"ecu": {"kind": "process", "lockstep": True}}, headers=A)
        assert response.status_code == 422, response.text
        assert "ecu.interface: CAN interface udp_multicast is not allowed here" in response.json()["detail"]
        assert api.get("/api/state").json()["status"] == "idle"


@pytest.mark.slow
def test_the_operators_default_fmr_applies_to_a_start_request_that_names_none(tmp_path):
    ecu = {"kind": "process", "interface": None, "channel": None, "lockstep": True}
    with service_client(tmp_path, ecu=ecu) as api:
        A = issued(api)
        response = api.post("/api/sim/start", json={"profile": "idle_injector_cutoff", "mode": "paused"},
                            headers=A)
        assert response.status_code == 200, response.text
        api.post("/api/sim/step", json={"tasks": 20}, headers=A)
        state = api.get("/api/state").json()
        assert state["ecu"]["kind"] == "process" and state["ecu"]["lockstep"] is True
        assert state["ecu"]["channel"].startswith("239.255.")
        api.post("/api/sim/stop", headers=A)
        response = api.post("/api/sim/start", json={"mode": "paused", "ecu": {"kind": "builtin"}}, headers=A)
        assert api.get("/api/state").json()["ecu"]["kind"] == "builtin"
