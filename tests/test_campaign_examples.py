"""The two campaigns that ship: the fault matrix (does the ECU set the right DTC in time, go to limp-home
where it should and keep the engine running) and payload x grade on the VECTO truck."""

import pytest

from server.campaign.results import read_results
from server.campaign.runner import run_campaign
from server.campaign.spec import SENSORS, load_campaign
from server.sim.ecu.faults import FAULT_KIND_NAMES, INJECTOR_OFF

KEEPS_RUNNING = "pass: min(engine_speed_rpm, fault+0..end s)"


@pytest.mark.slow
def test_the_fault_matrix_every_fault_sets_its_dtc_in_time_and_none_stalls_the_engine(dask_scheduler,
                                                                                       tmp_path):
    result = run_campaign(load_campaign("fault_matrix"), tmp_path, scheduler=dask_scheduler)
    rows = read_results(tmp_path)
    faults = [r for r in rows if r["fault"] != "none"]
    # every relay kind on every sensor and every valve off, at both operating points, and once without a fault
    every = {*((s, k) for s in SENSORS for k in FAULT_KIND_NAMES),
             *((f"cyl{i}", INJECTOR_OFF) for i in range(1, 9))}
    assert {(r["fault_target"], r["fault_kind"]) for r in faults} == every
    assert {r["operating_point"] for r in rows} == {"idle", "full_power"}
    assert len(rows) == 2 * (len(every) + 1)
    late = [(r["operating_point"], r["fault"], r["message"]) for r in faults if not r["pass: dtc expected"]]
    assert not late, late
    assert max(r["value: dtc expected"] for r in faults if r["fault_kind"] not in ("noise",)) <= 0.31
    stalled = [(r["operating_point"], r["fault"]) for r in faults if not r[KEEPS_RUNNING]]
    assert not stalled, stalled
    assert all(r["min_engine_speed_rpm"] > 500 for r in rows if r["operating_point"] == "idle")
    wrong_limp_home = [(r["operating_point"], r["fault"]) for r in rows if not r["pass: limp_home expected"]]
    assert not wrong_limp_home, wrong_limp_home
    limp = {r["fault_target"] for r in faults if r["limp_home"]}
    assert limp == {"charge_air_pressure_bar", "pedal", "pedal_redundant", "vehicle_speed_kmh"}
    clean = [r for r in rows if r["fault"] == "none"]
    assert all(r["dtc_codes"] == "" and not r["limp_home"] for r in clean)
    assert result.outcomes == {"passed": len(rows)}


@pytest.mark.slow
def test_payload_and_grade_on_the_vecto_truck(vecto, dask_scheduler, tmp_path):
    result = run_campaign(load_campaign("payload_grades"), tmp_path, scheduler=dask_scheduler)
    assert result.outcomes == {"passed": 12}
    rows = {(r["payload_kg"], r["road_gradient_offset_pct"]): r for r in read_results(tmp_path)}
    payloads, grades = sorted({p for p, _ in rows}), sorted({g for _, g in rows})
    for payload in payloads:
        assert rows[(payload, 0.0)]["average_speed_kmh"] == pytest.approx(80.0, abs=1.0)  # held on the level
        fuel = [rows[(payload, g)]["fuel_g_per_km"] for g in grades]
        assert fuel == sorted(fuel) and fuel[-1] > 1.8 * fuel[0]  # uphill costs fuel
    level = [rows[(p, 0.0)]["fuel_g_per_km"] for p in payloads]
    assert level == sorted(level)  # and so does the load
    full, empty = rows[(payloads[-1], 3.0)], rows[(payloads[0], 3.0)]
    assert full["final_vehicle_speed_kmh"] < empty["final_vehicle_speed_kmh"]
    assert full["final_gear"] < 12  # the full truck climbs in a lower gear
