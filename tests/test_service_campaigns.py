"""Campaigns from the service: a small campaign posted as YAML runs on a Dask worker beside the live session,
its progress arrives over the WebSocket as `campaign` events, its runs land in the run registry with their
figures and recordings, its report is served; bad input is refused before anything runs; one campaign at a
time; a stopped campaign keeps the runs it made."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import WS_URL, issued, service_client

from server.campaign.results import read_results
from server.sim.scenarios.recording import read_recording

# three idle runs of 1.5 s: no fault, cylinder 3's injector off, cylinder 5's
SMALL = """
name: service_smoke
base: {truck: v8_420kw_40t, initial: {gear: 0}, duration_s: 1.5}
matrix:
  faults:
    - none
    - {target: [cyl3, cyl5], kind: injector_off, start_s: 0.5}
expectations:
  - {signal: engine_speed_rpm, check: min, window_s: [0.2, 1.5], min: 400, note: keeps running}
report: {plot: [engine_speed_rpm]}
"""
# eight runs of 3 s, to be stopped after the first
LONG = """
name: service_long
base: {truck: v8_420kw_40t, initial: {gear: 0}, duration_s: 120}
matrix:
  seeds: [1, 2, 3, 4, 5, 6, 7, 8]
"""


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    folder = tmp_path_factory.mktemp("campaigns")
    with service_client(folder) as client:
        client.headers.update(issued(client, "campaigner"))  # starting and stopping campaigns needs the lease
        client.data_dir = folder
        yield client


def wait_ended(api, campaign_id: str, timeout_s: float = 300.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        job = api.get(f"/api/campaigns/{campaign_id}").json()
        if job["status"] not in ("starting", "running"):
            return job
        assert time.monotonic() < deadline, f"campaign still {job['status']}: {job['progress']}"
        time.sleep(0.2)


@pytest.mark.parametrize(("body", "status", "words"), [
    ({"name": "no_such_campaign"}, 404, "name: no campaign 'no_such_campaign'; campaigns are fault_matrix, "
                                        "payload_grades"),
    ({"name": "../campaigns/fault_matrix"}, 422, "name: String should match pattern"),
    ({}, 422, "give a campaign's name (a file of campaigns/) or its yaml, not both or neither"),
    ({"name": "fault_matrix", "yaml": SMALL}, 422, "not both or neither"),
    ({"yaml": "base: [1, 2"}, 422, "yaml: not a YAML document at line 1, column 12: expected ',' or ']'"),
    ({"yaml": "bass: {}"}, 422, "yaml: unknown key 'bass'; keys are base, cases, description, expectations"),
    ({"yaml": "matrix: {faults: [{target: cyl3, kind: injector_of, start_s: 1}]}"}, 422,
     "yaml: matrix.faults[0].kind: "),
    ({"yaml": "base: {duration_s: 1}"}, 422, "yaml: matrix: empty: give at least one axis"),
    ({"yaml": SMALL, "workers": 0}, 422, "workers: Input should be greater than or equal to 1"),
    ({"yaml": SMALL, "workers": 999}, 422, "workers must be within [1, "),
])
def test_bad_campaigns_are_refused_naming_the_key_and_nothing_runs(api, body, status, words):
    response = api.post("/api/campaigns", json=body)
    assert response.status_code == status, response.text
    assert words in response.json()["detail"]
    assert api.get("/api/campaigns").json() == []  # nothing started


def test_unknown_campaigns_are_404_and_malformed_ids_422(api):
    assert api.get("/api/campaigns/c20260101-000000-abcdef").status_code == 404
    assert api.post("/api/campaigns/c20260101-000000-abcdef/stop").status_code == 404
    assert api.get("/api/campaigns/c20260101-000000-abcdef/report").status_code == 404
    assert api.get("/api/campaigns/x/report").status_code == 422


@pytest.mark.slow
def test_a_campaign_runs_beside_the_session_into_the_registry_with_its_report(api):
    with api.websocket_connect(WS_URL) as socket:
        assert socket.receive_json()["type"] == "hello"
        posted = api.post("/api/campaigns", json={"yaml": SMALL, "record": True})
        assert posted.status_code == 202, posted.text
        job = posted.json()
        assert job["status"] == "starting" and job["total"] == 3 and job["workers"] == 1
        details = []
        while not any(d.startswith(("finished", "failed", "stopped")) for d in details):
            message = socket.receive_json()
            details += [e["detail"] for e in message.get("events", ())
                        if e["kind"] == "campaign" and e["name"] == job["id"]]
    assert details[0] == "started: 3 runs on 1 workers"
    assert "3/3 done, 0 failed (running)" in details and details[-1] == "finished: 3 passed"
    done = wait_ended(api, job["id"])
    assert done["status"] == "finished" and done["progress"]["done"] == 3 and len(done["runs"]) == 3
    assert done["summary"]["outcomes"] == {"passed": 3} and done["summary"]["passed"] is True
    assert [c["id"] for c in api.get("/api/campaigns").json()] == [job["id"]]

    report = api.get(f"/api/campaigns/{job['id']}/report")
    assert report.status_code == 200 and report.headers["content-type"].startswith("text/html")
    assert "service_smoke" in report.text

    rows = {r["hash"]: r for r in read_results(Path(done["out_dir"]))}
    for run_id in done["runs"]:
        run = api.get(f"/api/runs/{run_id}").json()
        assert run["source"] == f"campaign:{job['id']}" and run["status"] == "finished"
        assert run["duration_s"] == pytest.approx(1.5)
        summary, row = run["summary"], rows[run["spec"]["hash"]]
        assert summary["passed"] is True and summary["expectations"][0]["passed"] is True
        assert summary["trip"]["fuel_g"] == row["fuel_g"] > 0.0  # the results table's trip, as it is
        assert summary["trip"]["energy_kwh"]["engine_positive"] == row["energy_engine_positive_kwh"]
        assert run["spec"]["command"].startswith("hilbench run ") and run["spec"]["step_s"] == 0.0005
        fault = run["spec"]["run"].split("fault=")[1]
        codes = {"cyl3 injector_off @0.5 s": ["P0203"], "cyl5 injector_off @0.5 s": ["P0205"],
                 "none": []}[fault]
        assert [d["code"] for d in summary["dtc_records"]] == codes and summary["dtcs"] == len(codes)
        mf4 = api.get(f"/api/runs/{run_id}/recording")
        csv = api.get(f"/api/runs/{run_id}/recording?format=csv")
        assert mf4.status_code == 200 and mf4.content[:3] == b"MDF"
        assert csv.status_code == 200 and csv.text.startswith("time_s,")
        assert read_recording(run["recording"]).time_s[-1] == pytest.approx(1.5)
    refused = api.post("/api/compare", json={"run_id": done["runs"][0]})
    assert refused.status_code == 422 and "make it again with hilbench run " in refused.json()["detail"]
    env = {**os.environ, "HILBENCH_DATA_DIR": str(api.data_dir)}
    replayed = subprocess.run([sys.executable, "-m", "server", "replay", done["runs"][0]],
                              capture_output=True, text=True, env=env, timeout=120)
    assert replayed.returncode == 2 and replayed.stderr.count("\n") == 1
    assert f"a run of campaign {job['id']} is not a live set-up" in replayed.stderr


@pytest.mark.slow
def test_one_campaign_at_a_time_and_a_stopped_one_keeps_its_runs(api):
    posted = api.post("/api/campaigns", json={"yaml": LONG})
    assert posted.status_code == 202, posted.text
    job = posted.json()
    second = api.post("/api/campaigns", json={"name": "fault_matrix"})
    assert second.status_code == 409 and f"campaign {job['id']} is running" in second.json()["detail"]
    deadline = time.monotonic() + 300
    while not (api.get(f"/api/campaigns/{job['id']}").json()["progress"] or {}).get("done"):
        assert time.monotonic() < deadline, "no run finished within 300 s"
        time.sleep(0.2)
    assert api.post(f"/api/campaigns/{job['id']}/stop").json()["id"] == job["id"]
    done = wait_ended(api, job["id"])
    assert done["status"] == "stopped" and done["summary"]["stopped"] is True
    made = done["progress"]["done"]
    assert 1 <= made < 8 and len(done["runs"]) == made
    assert done["summary"]["outcomes"]["not run"] == 8 - made
    sources = [r["source"] for r in api.get("/api/runs", params={"limit": 500}).json()["runs"]]
    assert sources.count(f"campaign:{job['id']}") == made
    assert api.post(f"/api/campaigns/{job['id']}/stop").status_code == 409  # not running any more
    assert api.get(f"/api/campaigns/{job['id']}/report").status_code == 200
