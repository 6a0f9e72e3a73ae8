"""The trip summary in the service's run registry: a profile run through the service has the trip summary
`hilbench run --json` prints for the same profile (its run is the CLI's bit for bit, so distance and fuel
are equal to the last bit), and a run driven by hand has one over its own span."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from conftest import issued, service_client

A: dict[str, str] = {}  # the X-Client-Id of the test's client, issued once the service is up


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    folder = tmp_path_factory.mktemp("trip")
    with service_client(folder) as client:
        A.update(issued(client, "alice"))
        yield client


def finished_run(api, run_id: str, timeout_s: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while (run := api.get(f"/api/runs/{run_id}").json())["status"] == "running":
        assert time.monotonic() < deadline, "the run did not end"
        time.sleep(0.05)
    return run


@pytest.mark.slow
def test_a_profile_run_has_hilbench_runs_trip_summary(api):
    run_id = api.post("/api/sim/start", json={"profile": "idle_injector_cutoff", "mode": "fast"},
                      headers=A).json()["run_id"]
    trip = finished_run(api, run_id)["summary"]["trip"]
    child = subprocess.run([sys.executable, "-m", "server", "run", "idle_injector_cutoff", "--json"],
                           capture_output=True, text=True, timeout=600)
    assert child.returncode == 0, child.stderr
    expected = json.loads(child.stdout)["trip"]
    assert trip["time_s"] == expected["time_s"] == pytest.approx(10.0)
    assert trip["distance_km"] == expected["distance_km"] and trip["fuel_g"] == expected["fuel_g"] > 0.0
    assert trip["energy_kwh"] == pytest.approx(expected["energy_kwh"], rel=1e-9, abs=1e-12)
    assert set(trip) == set(expected)
    for key, value in expected.items():  # the rest to rounding (the trapezoidal sums over other chunks)
        if key != "energy_kwh":
            close = pytest.approx(value, rel=1e-9, abs=1e-12) if value is not None else None
            assert trip[key] == close, key


@pytest.mark.slow
def test_a_run_driven_by_hand_sums_up_its_own_trip(api):
    api.post("/api/sim/start", json={"mode": "paused"}, headers=A)
    api.put("/api/controls", json={"gear": "D", "pedal": 0.6}, headers=A)
    run_id = api.post("/api/sim/step", json={"tasks": 1500}, headers=A).json()["run_id"]
    api.post("/api/sim/stop", headers=A)
    run = finished_run(api, run_id)
    trip, final = run["summary"]["trip"], run["summary"]["final"]
    assert trip["time_s"] == pytest.approx(15.0)
    assert trip["distance_km"] == final["distance_m"] / 1000.0 > 0.02
    assert trip["fuel_g_per_km"] == pytest.approx(trip["fuel_g"] / trip["distance_km"])
    assert trip["accelerating_share"] > 0.5 and abs(trip["energy_residual_share"]) < 0.005
