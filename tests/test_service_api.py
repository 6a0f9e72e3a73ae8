"""The service's REST contract through TestClient: run control, controls, faults, DTCs, tuning, snapshots,
the lease, bad input (refused, naming the field, disturbing nothing), recordings and the registry."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import issued, service_client

from server.sim.scenarios.recording import read_recording

A: dict[str, str] = {}  # alice's X-Client-Id, issued once the service is up
B: dict[str, str] = {}  # bob's


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    folder = tmp_path_factory.mktemp("service")
    with service_client(folder, lease_s=1.5) as client:
        A.update(issued(client, "alice"))
        B.update(issued(client, "bob"))
        yield client


def wait_for(api, condition, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while True:
        state = api.get("/api/state").json()
        if condition(state):
            return state
        assert time.monotonic() < deadline, f"condition not met: {state['status']} {state['time_s']}"
        time.sleep(0.02)


def start(api, headers=A, **fields):
    response = api.post("/api/sim/start", json={"mode": "paused", **fields}, headers=headers)
    assert response.status_code == 200, response.text
    return response.json()


def test_the_state_lists_every_signal_with_lamps_and_timing(api):
    start(api)
    state = api.get("/api/state").json()
    assert state["status"] == "paused" and state["time_s"] == 0.0 and state["mode"] == "paused"
    assert {"engine_speed_rpm", "vehicle_speed_kmh", "charge_air_pressure_bar", "pulse_width_ms"} <= set(
        state["values"])
    assert 500 < state["values"]["engine_speed_rpm"] < 700
    assert set(state["lamps"]) == {"dtc", "limp_home", "smoke_limit", "speed_limit", "cruise", "ecu_silent"}
    assert state["selector"] == "N" and state["lease"]["holder"].startswith("alice-")
    assert set(state["timing"]["lateness_ms"]) == {"p50", "p95", "p99", "max"}


def test_step_advances_whole_ecu_tasks_and_commands_are_stamped(api):
    start(api)
    stamped = api.post("/api/sim/step", json={"tasks": 25}, headers=A).json()
    assert stamped["time_s"] == pytest.approx(0.25) and stamped["step"] == 500
    stamped = api.put("/api/controls", json={"pedal": 0.3}, headers=A).json()
    assert stamped["step"] == 500 and stamped["result"]["controls"]["pedal"] == 0.3
    api.post("/api/sim/step", json={"tasks": 100}, headers=A)
    state = api.get("/api/state").json()
    assert state["values"]["pedal"] == 0.3 and state["values"]["engine_speed_rpm"] > 800


def test_fast_and_realtime_modes_pace_and_pause_stops_time(api):
    start(api)
    api.post("/api/sim/mode", json={"mode": "realtime", "rate": 2.0}, headers=A)
    t0 = time.monotonic()
    state = wait_for(api, lambda s: s["time_s"] >= 2.0)
    assert time.monotonic() - t0 > 0.8  # two simulated seconds at x2 take about a second
    assert state["rate"] == 2.0 and state["timing"]["target_rate"] == 2.0
    api.post("/api/sim/mode", json={"mode": "fast"}, headers=A)
    wait_for(api, lambda s: s["time_s"] >= 30.0)
    paused = api.post("/api/sim/pause", headers=A).json()["time_s"]
    time.sleep(0.2)
    assert api.get("/api/state").json()["time_s"] == paused
    api.post("/api/sim/resume", headers=A)
    wait_for(api, lambda s: s["time_s"] > paused + 1.0)


def test_hand_driving_in_d_with_faults_dtcs_and_clearing_them(api):
    start(api)
    api.put("/api/controls", json={"pedal": 0.6, "gear": "D"}, headers=A)
    api.post("/api/sim/step", json={"tasks": 1500}, headers=A)
    state = api.get("/api/state").json()
    assert state["values"]["vehicle_speed_kmh"] > 20 and state["selector"] == "D"
    gears = {api.post("/api/sim/step", json={"tasks": 20}, headers=A) and api.get("/api/state").json()["gear"]
             for _ in range(10)}
    assert max(gears) > 3
    fault = api.post("/api/faults", json={"target": "coolant_temperature_degc", "kind": "open_circuit"},
                     headers=A).json()["result"]["fault"]
    api.post("/api/sim/step", json={"tasks": 100}, headers=A)
    dtcs = api.get("/api/dtcs").json()
    assert [d["source"] for d in dtcs["active"]] == ["coolant_temperature_degc"]
    assert api.get("/api/state").json()["lamps"]["dtc"]
    assert api.get("/api/faults").json()["active"][0]["id"] == fault["id"]
    api.delete(f"/api/faults/{fault['id']}", headers=A)
    api.post("/api/dtcs/clear", headers=A)
    api.post("/api/sim/step", json={"tasks": 100}, headers=A)
    dtcs = api.get("/api/dtcs").json()
    assert dtcs["active"] == [] and dtcs["history"][0]["clear_time_s"] is not None


def test_a_fault_still_present_sets_its_dtc_again_after_clearing(api):
    start(api)
    api.post("/api/faults", json={"target": "cyl3", "kind": "injector_off"}, headers=A)
    api.post("/api/sim/step", json={"tasks": 200}, headers=A)
    assert [d["code"] for d in api.get("/api/dtcs").json()["active"]]
    api.post("/api/dtcs/clear", headers=A)
    assert api.get("/api/dtcs").json()["active"] == []
    api.post("/api/sim/step", json={"tasks": 200}, headers=A)
    assert len(api.get("/api/dtcs").json()["active"]) == 1


def test_parameters_are_listed_with_ranges_and_changed_all_or_none(api):
    start(api)
    params = {p["name"]: p for p in api.get("/api/params").json()}
    assert params["idle_speed_rpm"]["value"] == 560.0 and params["idle_speed_rpm"]["max"] == 900.0
    bad = api.patch("/api/params", json={"values": {"idle_speed_rpm": 700, "payload_kg": -5}}, headers=A)
    assert bad.status_code == 422
    assert "payload_kg must be a number within [0, 40000] kg" in bad.json()["detail"]
    assert {p["name"]: p["value"] for p in api.get("/api/params").json()}["idle_speed_rpm"] == 560.0
    tables = {t["name"]: t for t in api.get("/api/params/tables").json()}
    curve = tables["pld_smoke_air_fuel_ratio"]
    assert [a["name"] for a in curve["axes"]] == ["pld_full_load_speed_axis_rpm"]
    assert len(curve["values"]) == len(curve["axes"][0]["points"])
    smoky = [5.0, *curve["values"][1:]]
    bad_curve = api.patch("/api/params", json={"values": {"pld_smoke_air_fuel_ratio": smoky}}, headers=A)
    assert bad_curve.status_code == 422
    assert "every value must be within [10, 120], got 5.0 at [0]" in bad_curve.json()["detail"]
    ok = api.patch("/api/params", json={"values": {"idle_speed_rpm": 700}}, headers=A)
    assert ok.status_code == 200
    stepped = api.post("/api/sim/step", json={"tasks": 400}, headers=A)
    assert stepped.status_code == 200, stepped.text
    state = api.get("/api/state").json()
    assert 680 < state["values"]["engine_speed_rpm"] < 720, (state["time_s"], state["status"], stepped.json())


@pytest.mark.parametrize(("method", "path", "body", "status", "words"), [
    ("put", "/api/controls", {"pedal": 1.7}, 422, "pedal: Input should be less than or equal to 1"),
    ("put", "/api/controls", {"gear": 99}, 422, "gear"),
    ("put", "/api/controls", {"gear": 20}, 422, "gear must be N, D or within [0, 16] for truck v8_420kw_40t"),
    ("put", "/api/controls", {"pedal": "0.5"}, 422, "pedal"),
    ("put", "/api/controls", {"pedle": 0.5}, 422, "pedle: Extra inputs are not permitted"),
    ("put", "/api/controls", {"gear": "D", "clutch": "pedal"}, 422, "gear D needs clutch auto"),
    ("put", "/api/controls", {"engine_brake_stage": 5}, 422, "engine_brake_stage must be within [0, 3]"),
    ("post", "/api/sim/mode", {"mode": "realtime", "rate": 0}, 422, "rate: Input should be greater than"),
    ("post", "/api/sim/start", {"profile": "no_such_profile"}, 404, "profile 'no_such_profile' not found"),
    ("post", "/api/sim/start", {"profile": "open_loop_full_load"}, 404, "profiles are cruise_control_"),
    ("post", "/api/sim/start", {"truck": "../../etc/passwd.vecto"}, 422, "truck: String should match"),
    ("post", "/api/sim/start", {"truck": "cycles/../../../x.vecto"}, 404, "is not a .vecto file under the"),
    ("post", "/api/sim/start", {"cycle": "nothing.vdri"}, 404, "cycle 'nothing.vdri'"),
    ("post", "/api/sim/start", {"record_hz": 30}, 422, "record_hz must be one of 100, 50"),
    ("post", "/api/faults", {"target": "cyl3", "kind": "melted"}, 422, "kind must be one of"),
    ("post", "/api/faults", {"target": "cyl9", "kind": "injector_off"}, 422, "cylinder must be within"),
    ("post", "/api/faults", {"target": "boost", "kind": "stuck"}, 422, "unknown sensor 'boost'"),
    ("delete", "/api/faults/f999", None, 404, "no active fault 'f999'"),
    ("post", "/api/snapshots/s999/restore", None, 404, "no snapshot 's999'"),
    ("post", "/api/sim/step", {"tasks": 0}, 422, "tasks"),
    ("get", "/api/runs/r20260101-000000-abcdef", None, 404, "no run"),
    ("get", "/api/runs/r2026-not-an-id", None, 422, "run_id: String should match pattern"),
])
def test_bad_input_is_refused_naming_the_field_and_disturbs_nothing(api, method, path, body, status, words):
    start(api)
    api.put("/api/controls", json={"pedal": 0.2}, headers=A)
    api.post("/api/sim/step", json={"tasks": 10}, headers=A)
    before = api.get("/api/state").json()
    response = getattr(api, method)(path, headers=A, **({"json": body} if body is not None else {}))
    assert response.status_code == status, response.text
    assert words in response.json()["detail"]
    after = api.get("/api/state").json()
    assert after["run_id"] == before["run_id"] and after["time_s"] == before["time_s"]
    assert after["values"] == before["values"]


def test_malformed_json_and_oversized_bodies_are_refused(api):
    start(api)
    bad = api.put("/api/controls", content=b"{pedal: 0.5", headers={**A, "Content-Type": "application/json"})
    assert bad.status_code == 422 and "JSON" in bad.json()["detail"]
    huge = api.put("/api/controls", content=b" " * 1_100_000,
                   headers={**A, "Content-Type": "application/json"})
    assert huge.status_code == 413


def test_step_while_running_is_a_conflict_and_the_run_goes_on(api):
    start(api)
    api.post("/api/sim/mode", json={"mode": "fast"}, headers=A)
    response = api.post("/api/sim/step", json={"tasks": 5}, headers=A)
    assert response.status_code == 409 and "step needs a paused run" in response.json()["detail"]
    t = api.get("/api/state").json()["time_s"]
    wait_for(api, lambda s: s["time_s"] > t + 1.0)
    api.post("/api/sim/pause", headers=A)


def test_one_client_holds_the_lease_others_watch_until_it_is_released_or_lapses(api):
    start(api)
    refused = api.put("/api/controls", json={"pedal": 0.5}, headers=B)
    assert refused.status_code == 409 and "held by client 'alice-" in refused.json()["detail"]
    assert api.get("/api/state", headers=B).status_code == 200
    assert api.post("/api/sim/release", headers=A).json() == {"released": True}
    assert api.put("/api/controls", json={"pedal": 0.5}, headers=B).status_code == 200
    api.post("/api/sim/step", json={"tasks": 5}, headers=B)
    time.sleep(2.0)  # bob is silent longer than the lease (1.5 s here): the pedal is released for him
    wait_for(api, lambda s: s["lease"]["holder"] is None)
    commands = api.get(f"/api/runs/{api.get('/api/state').json()['run_id']}/commands").json()
    assert commands[-1]["client"] == "server" and commands[-1]["body"]["pedal"] == 0.0
    assert api.put("/api/controls", json={"pedal": 0.1}, headers=A).status_code == 200


def test_snapshot_continue_restore_continue_gives_the_same_continuation(api):
    run_id = start(api)["run_id"]
    api.put("/api/controls", json={"pedal": 0.5, "gear": "D"}, headers=A)
    api.post("/api/sim/step", json={"tasks": 300}, headers=A)
    taken = api.post("/api/snapshots", json={"label": "before the hill"}, headers=A)
    snap = taken.json()["result"]["snapshot"]
    api.patch("/api/params", json={"values": {"road_gradient_offset_pct": 4.0}}, headers=A)
    api.post("/api/sim/step", json={"tasks": 400}, headers=A)
    restored = api.post(f"/api/snapshots/{snap['id']}/restore", headers=A).json()
    assert restored["time_s"] == snap["time_s"] and restored["result"]["branch_of"] == run_id
    branch = restored["run_id"]
    assert api.get("/api/state").json()["branch_of"] == run_id
    api.patch("/api/params", json={"values": {"road_gradient_offset_pct": 4.0}}, headers=A)
    api.post("/api/sim/step", json={"tasks": 400}, headers=A)
    api.post("/api/sim/stop", headers=A)
    runs = {r["id"]: r for r in api.get("/api/runs").json()["runs"]}
    assert runs[run_id]["status"] == "branched" and runs[branch]["parent_snapshot"] == snap["id"]
    first = read_recording(runs[run_id]["recording"])
    second = read_recording(runs[branch]["recording"])
    keep = first.time_s >= snap["time_s"] - 1e-9
    assert np.array_equal(first.time_s[keep], second.time_s)
    for name, values in first.signals.items():
        assert values[keep].tobytes() == second.signals[name].tobytes(), name


def test_a_profile_runs_to_its_end_and_its_expectations_land_in_the_registry(api):
    started = start(api, profile="idle_injector_cutoff", mode="fast")
    state = wait_for(api, lambda s: s["run_id"] != started["run_id"] or s["status"] == "idle", 120)
    assert state["status"] == "idle"
    run = api.get(f"/api/runs/{started['run_id']}").json()
    assert run["status"] == "finished" and run["source"] == "profile:idle_injector_cutoff"
    assert run["summary"]["passed"] is True and run["summary"]["expectations"]
    events = read_recording(run["recording"]).events
    assert {"fault_on", "dtc_set", "expectation"} <= {e.kind for e in events}


def test_recordings_download_as_mf4_and_csv_and_runs_can_be_deleted(api, tmp_path):
    run_id = start(api)["run_id"]
    api.post("/api/sim/step", json={"tasks": 50}, headers=A)
    assert api.get(f"/api/runs/{run_id}/recording").status_code == 409  # still running
    api.post("/api/sim/stop", headers=A)
    mf4 = api.get(f"/api/runs/{run_id}/recording?format=mf4")
    csv = api.get(f"/api/runs/{run_id}/recording?format=csv")
    assert mf4.status_code == 200 and mf4.content[:3] == b"MDF"
    assert csv.status_code == 200 and csv.text.startswith("time_s,engine_speed_rpm")
    (tmp_path / "run.mf4").write_bytes(mf4.content)
    assert read_recording(tmp_path / "run.mf4").time_s.size == 51
    assert api.get("/api/runs/x/recording?format=rrd").status_code == 422
    assert api.delete(f"/api/runs/{run_id}", headers=A).status_code == 200
    assert api.get(f"/api/runs/{run_id}").status_code == 404


def test_catalogues_list_signals_profiles_trucks_and_the_can_bus(api):
    signals = {s["name"]: s for s in api.get("/api/signals").json()}
    assert signals["engine_speed_rpm"]["unit"] == "rpm" and signals["cyl3_pulse_width_ms"]["description"]
    profiles = {p["name"] for p in api.get("/api/profiles").json()}
    assert profiles == {"cruise_control_gradient", "full_power_acceleration_40t", "idle_injector_cutoff"}
    assert "v8_420kw_40t" in {t["name"] for t in api.get("/api/trucks").json()}
    start(api)
    api.post("/api/sim/step", json={"tasks": 20}, headers=A)
    can = {m["name"]: m for m in api.get("/api/can").json()}
    request = can["FMR_EngineRequest"]
    assert request["period_ms"] == 10 and "torque_demand_nm" in request["signals"]
    assert can["PLD_EngineState"]["signals"]["engine_speed_rpm"] > 400
