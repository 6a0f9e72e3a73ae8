"""Campaigns on Dask: results equal to `hilbench run` one by one, resumed and exactly once (a worker killed
mid-campaign, the client killed), stopped from another thread, the results table and the report, the local
cluster on loopback only, and the same table from an external cluster."""

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest
import yaml
from conftest import free_port
from distributed import Client

from server.campaign.cluster import open_cluster
from server.campaign.execute import dtc_verdict
from server.campaign.results import comparable, read_results
from server.campaign.runner import run_campaign
from server.campaign.spec import parse_campaign
from server.campaign.store import RECORDING_FILE, RESULT_FILE, load_results, run_dir
from server.sim.ecu.faults import DtcRecord
from server.sim.scenarios.profiles import RECORDED_SIGNALS
from server.sim.scenarios.recording import read_recording

SMALL = {
    "name": "small",
    "base": {"truck": "v8_420kw_40t", "initial": {"gear": 0}, "duration_s": 2.5},
    "matrix": {"faults": ["none", {"target": "cyl2", "kind": "injector_off", "start_s": 1.0}],
               "params": {"idle_speed_rpm": [560, 620]}},
    "cases": [{"name": "coarse", "step_s": 0.001, "compensation": False, "seed": 7,
               "faults": [{"target": "coolant_temperature_degc", "kind": "short_to_ground",
                           "start_s": 1.0}]}],
    "expectations": [{"dtc": "expected"}, {"limp_home": "expected"},
                     {"signal": "engine_speed_rpm", "check": "min", "after_fault_s": [0, "end"], "min": 400}],
}
FULL_POWER = {"profile": "full_power_acceleration_40t", "initial": {"vehicle_speed_kmh": 50, "gear": 12},
              "expectations": []}


def write_campaign(folder: Path, doc: dict) -> Path:
    path = folder / f"{doc.get('name', 'campaign')}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def small(dask_scheduler, tmp_path_factory):
    """The small campaign, made once on the module's cluster: (spec, out folder, result)."""
    folder = tmp_path_factory.mktemp("small")
    spec = parse_campaign(SMALL, write_campaign(folder, SMALL))
    out = folder / "out"
    return spec, out, run_campaign(spec, out, scheduler=dask_scheduler)


@pytest.mark.slow
def test_every_run_equals_the_same_run_made_alone_with_hilbench_run(small):
    spec, out, result = small
    assert result.ran == result.runs == 5 and result.outcomes == {"passed": 5}
    stored = load_results(out)
    for row in read_results(out):
        alone = subprocess.run(row["command"].replace("hilbench", f"{sys.executable} -m server", 1).split(),
                               capture_output=True, text=True, timeout=300)
        assert alone.returncode == 0, alone.stderr
        summary = json.loads(alone.stdout)
        mine = stored[row["hash"]]
        assert summary["final"] == mine["final"]  # every signal's last value, bit for bit
        assert summary["dtcs"] == mine["dtcs"]
        assert [e["value"] for e in summary["expectations"]] == [e["value"] for e in mine["expectations"][
            :len(summary["expectations"])]]
        assert summary["simulated_time_s"] == mine["simulated_time_s"]


def test_a_rerun_skips_what_is_there_and_makes_only_what_is_missing(small, dask_scheduler):
    spec, out, first = small
    before = comparable(read_results(out))
    again = run_campaign(spec, out, scheduler=dask_scheduler)
    assert (again.ran, again.skipped, again.cluster) == (0, 5, None)
    gone = read_results(out)[2]["hash"]
    (run_dir(out, gone) / RESULT_FILE).unlink()
    third = run_campaign(spec, out, scheduler=dask_scheduler)
    assert (third.ran, third.skipped) == (1, 4)
    assert comparable(read_results(out)) == before


def test_the_results_table_has_a_row_per_run_with_its_verdicts_dtcs_and_trip(small):
    _, out, _ = small
    rows = read_results(out)
    assert len({r["hash"] for r in rows}) == len(rows) == 5
    valve = next(r for r in rows if r["fault_target"] == "cyl2" and r["idle_speed_rpm"] == 620)
    assert valve["dtc_codes"] == "P0202" and valve["outcome"] == "passed"
    assert valve["pass: dtc expected"] and 0 < valve["value: dtc expected"] <= 0.3
    assert valve["pass: min(engine_speed_rpm, fault+0..end s)"]
    assert valve["limp_home"] is False and valve["time_s"] == pytest.approx(2.5)
    assert valve["fuel_g"] > 0 and valve["wall_time_s"] > 0
    coarse = next(r for r in rows if r["case"] == "coarse")
    assert (coarse["step_s"], coarse["compensation"], coarse["seed"]) == (0.001, False, 7)
    assert coarse["dtcs"][0]["code"] == "P0117"
    assert json.loads(coarse["spec"])["profile"]["seed"] == 7


def test_the_report_opens_without_a_server_failures_first_then_the_coverage_map(small):
    _, out, _ = small
    page = (out / "report.html").read_text()
    assert "Failures" in page and page.index("Failures") < page.index("Coverage") < page.index("Every run")
    assert "cyl2 injector_off" in page and "P0202" in page and "idle_speed_rpm" in page
    assert page.count("data:image/png;base64,") == 2  # engine_speed_rpm and vehicle_speed_kmh
    assert "http://" not in page and "https://" not in page and "<script" not in page


def test_record_keeps_each_run_s_recording_and_a_rerun_adds_those_missing(small, dask_scheduler, tmp_path):
    spec, out, _ = small
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    result = run_campaign(spec, copy, scheduler=dask_scheduler, record=True)
    assert (result.ran, result.skipped) == (5, 0)  # made before without recordings
    recordings = sorted(copy.glob(f"runs/*/{RECORDING_FILE}"))
    assert len(recordings) == 5
    coarse = next(r for r in read_results(copy) if r["case"] == "coarse")
    recording = read_recording(run_dir(copy, coarse["hash"]) / RECORDING_FILE)
    assert set(RECORDED_SIGNALS) - {"time_s"} <= set(recording.signals)
    assert recording.time_s[-1] == pytest.approx(2.5)
    assert any("P0117" in event.name for event in recording.events)
    again = run_campaign(spec, copy, scheduler=dask_scheduler, record=True)
    assert (again.ran, again.skipped) == (0, 5)


@pytest.mark.slow
def test_a_worker_killed_mid_campaign_has_its_runs_made_again_and_each_run_is_there_once(dask_scheduler,
                                                                                        tmp_path):
    doc = {"name": "kill", "base": {**FULL_POWER, "duration_s": 10}, "matrix": {"seeds": list(range(1, 13))}}
    spec = parse_campaign(doc, tmp_path / "kill.yaml")
    with Client(dask_scheduler) as client:
        pids = sorted(client.run(os.getpid).values())
    killed = []

    def kill_one(progress):
        if progress.last is not None and not killed:
            killed.append(pids[0])
            os.kill(pids[0], signal.SIGKILL)

    result = run_campaign(spec, tmp_path / "out", scheduler=dask_scheduler, progress=kill_one)
    assert killed and not psutil.pid_exists(killed[0])
    rows = read_results(tmp_path / "out")
    assert len(rows) == len({r["hash"] for r in rows}) == 12 and result.outcomes == {"passed": 12}
    clean = run_campaign(spec, tmp_path / "clean", scheduler=dask_scheduler)
    assert clean.outcomes == {"passed": 12}
    assert comparable(rows) == comparable(read_results(tmp_path / "clean"))


@pytest.mark.slow
def test_a_killed_client_resumed_with_the_same_out_makes_only_what_is_missing(tmp_path):
    doc = {"name": "interrupted", "base": {**FULL_POWER, "duration_s": 10},
           "matrix": {"seeds": list(range(1, 41))}}
    path = write_campaign(tmp_path, doc)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "server", "campaign", str(path), "--out", str(out), "--workers", "2",
               "--json"]
    client = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    while len(list(out.glob(f"runs/*/{RESULT_FILE}"))) < 4:
        assert client.poll() is None and time.monotonic() < deadline, "it ended before it was killed"
        time.sleep(0.02)
    children = psutil.Process(client.pid).children(recursive=True)
    client.send_signal(signal.SIGKILL)
    client.wait(timeout=30)
    gone, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, f"worker processes outlived their client: {alive}"
    done = {p.parent.name: p.stat().st_mtime_ns for p in out.glob(f"runs/*/{RESULT_FILE}")}
    assert 4 <= len(done) < 40
    resumed = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads(resumed.stdout)
    assert (summary["skipped"], summary["ran"]) == (len(done), 40 - len(done))
    assert {p.parent.name: p.stat().st_mtime_ns for p in out.glob(f"runs/*/{RESULT_FILE}")
            if p.parent.name in done} == done  # what was there was not made again
    rows = read_results(out)
    assert len(rows) == len({r["hash"] for r in rows}) == 40 and {r["outcome"] for r in rows} == {"passed"}


def test_a_campaign_stopped_from_another_thread_keeps_what_it_made(dask_scheduler, tmp_path):
    doc = {"name": "stopped", "base": {**FULL_POWER, "duration_s": 10},
           "matrix": {"seeds": list(range(1, 31))}}
    spec = parse_campaign(doc, tmp_path / "stopped.yaml")
    stop = threading.Event()
    seen = []

    def watch(progress):
        seen.append(progress)
        if progress.done >= 3:
            stop.set()

    outcome = {}
    thread = threading.Thread(target=lambda: outcome.update(result=run_campaign(
        spec, tmp_path / "out", scheduler=dask_scheduler, progress=watch, stop=stop)))
    thread.start()
    thread.join(timeout=300)
    result = outcome["result"]
    assert result.stopped and 3 <= result.ran < 30 and seen[-1].phase == "stopped"
    assert result.outcomes["not run"] == 30 - result.outcomes["passed"]
    done = [p.done for p in seen if p.phase == "running"]
    assert done == sorted(done)
    assert any(p.eta_s is not None and p.eta_s > 0 for p in seen)


def test_the_local_cluster_listens_on_loopback_only_and_stops_with_the_campaign():
    others = set(psutil.Process().children(recursive=True))  # the module's cluster
    with open_cluster(None, 1) as (client, info):
        workers = [p for p in psutil.Process().children(recursive=True)
                   if p not in others and "resource_tracker" not in " ".join(p.cmdline())]
        listening = [c.laddr for p in (psutil.Process(), *workers) for c in p.net_connections(kind="tcp")
                     if c.status == psutil.CONN_LISTEN]
        assert info.workers == 1 and info.scheduler.startswith("tcp://127.0.0.1:")
        assert math.isfinite(info.warm_up_s[0]) and info.warm_up_s[0] > 0
    assert listening and {address.ip for address in listening} == {"127.0.0.1"}
    gone, alive = psutil.wait_procs(workers, timeout=30)
    assert not alive


@pytest.mark.slow
def test_the_same_campaign_on_an_external_cluster_gives_the_same_results_table(small, tmp_path):
    spec, out, _ = small
    port = free_port()
    dask = Path(sys.executable).parent / "dask"
    address = f"tcp://127.0.0.1:{port}"
    processes = [subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                   "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        worker = [str(dask), "worker", address, "--nthreads", "1", "--nworkers", "1", "--host", "127.0.0.1",
                  "--no-dashboard"]
        processes += [subprocess.Popen(worker, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                      for _ in range(2)]
        with Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=120)
        external = subprocess.run([sys.executable, "-m", "server", "campaign", str(spec.path), "--scheduler",
                                   address, "--out", str(tmp_path / "external"), "--json"],
                                  capture_output=True, text=True, timeout=600)
    finally:
        for process in processes:
            process.terminate()
        for process in processes:
            process.wait(timeout=30)
    assert external.returncode == 0, external.stderr
    summary = json.loads(external.stdout)
    assert summary["cluster"]["workers"] == 2 and summary["ran"] == 5
    assert comparable(read_results(tmp_path / "external")) == comparable(read_results(out))


@pytest.mark.parametrize(("args", "needle"), [
    (["--scheduler", "tcp://127.0.0.1:1", "--workers", "2"], "--workers: only for the local cluster"),
    (["--scheduler", "my laptop"], "--scheduler must be local or a Dask scheduler address"),
    (["--workers", "0"], "--workers: must be an integer within [1, 256]"),
])
def test_bad_options_are_one_line_and_exit_2(small, args, needle):
    spec, _, _ = small
    result = subprocess.run([sys.executable, "-m", "server", "campaign", str(spec.path), *args],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert needle in result.stderr


def test_the_dtc_verdict_wants_the_fault_s_dtc_in_time_and_nothing_else():
    fault = {"target": "pedal_redundant", "kind": "short_to_ground", "start_s": 4.0,
             "rows": ["pedal_redundant", "pedal"], "checks": ["range_low"], "codes": ["P2127"],
             "within_s": 0.06}
    expected = {"faults": [fault], "ignore_sources": []}
    own = DtcRecord("P2127", "pedal_redundant", "range_low", 4.05)
    partner = DtcRecord("P2138", "pedal", "cross_check", 4.05)  # the pair's cross-check, on the pedal's row
    assert dtc_verdict(expected, (own, partner))["passed"]
    late = dtc_verdict(expected, (DtcRecord("P2127", "pedal_redundant", "range_low", 4.2),))
    assert not late["passed"] and "0.200 s after the fault" in late["message"]
    stray = dtc_verdict(expected, (own, DtcRecord("P0117", "coolant_temperature_degc", "range_low", 4.1)))
    assert not stray["passed"] and "on an input without a fault" in stray["message"]
    early = dtc_verdict(expected, (DtcRecord("P2127", "pedal_redundant", "range_low", 3.0), own))
    assert not early["passed"] and "before the fault" in early["message"]
    assert not dtc_verdict({"faults": [], "ignore_sources": []}, (own,))["passed"]
