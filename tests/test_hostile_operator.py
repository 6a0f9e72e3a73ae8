"""The service as an unlucky operator meets it (issue 25): a disk that fills up mid-run, a second server on
the same data folder, two downloads of one CSV at once, a server killed mid-run, a data folder that cannot
be used, and the limits on what a session may grow to. Each case and what the operator must see."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from conftest import free_port, issued, serve, service_client

from server.api import runs as runs_api
from server.client import BenchClient, issued_headers
from server.service import session as session_module
from server.service.registry import RunRegistry
from server.sim.scenarios.recording import read_recording


def wait_for(api, condition, timeout_s: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        state = api.get("/api/state").json()
        if condition(state):
            return state
        assert time.monotonic() < deadline, f"not met: {state['status']} at {state['time_s']} s"
        time.sleep(0.05)


def hilbench(data_dir: Path, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "HILBENCH_DATA_DIR": str(data_dir)}
    return subprocess.run([sys.executable, "-m", "server", *args], capture_output=True, text=True, env=env,
                          timeout=timeout_s)


@contextmanager
def tmpfs(folder: Path, size: str, *options: str):
    """A tmpfs of `size` mounted at `folder` (a real filesystem that fills up), or a skip saying why."""
    folder.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join((f"size={size}", *options)), "tmpfs",
                              str(folder)], capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({mounted.stderr.strip() or 'mount failed'}): needs root")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


# --- item 4: a full disk --------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_full_disk_stops_the_run_keeps_what_it_recorded_and_a_new_run_works_once_space_is_back(tmp_path):
    with tmpfs(tmp_path / "disk", "12m") as disk:
        ballast = disk / "ballast"
        ballast.write_bytes(b"\0" * 7_000_000)  # the operator's other files; the run fills what is left
        with service_client(disk / "data") as api:
            A = issued(api, "alice")
            run_id = api.post("/api/sim/start", json={"mode": "fast"}, headers=A).json()["run_id"]
            api.put("/api/controls", json={"gear": "D", "pedal": 0.6}, headers=A)
            state = wait_for(api, lambda s: s["error"] is not None and s["status"] == "idle")
            assert "No space left on device" in state["error"] and str(disk / "data") in state["error"]
            assert state["run_id"] is None  # the run stopped, not frozen mid-run
            health = api.get("/api/health")
            assert health.status_code == 503 and health.json()["status"] == "error"
            assert "No space left on device" in health.json()["reason"]
            assert api.get("/api/runs").status_code == 200
            spool = disk / "data" / "runs" / run_id / "spool"
            assert (spool / "rows.f64").stat().st_size > 100_000  # what it recorded stays on disk
            refused = api.post("/api/sim/start", json={"mode": "paused"}, headers=A)
            assert refused.status_code == 409 and "cannot be written" in refused.json()["detail"]

            ballast.unlink()  # space is back
            second = api.post("/api/sim/start", json={"mode": "paused"}, headers=A)
            assert second.status_code == 200, second.text
            state = api.get("/api/state").json()
            assert state["error"] is None and state["status"] == "paused"
            assert api.get("/api/health").json()["status"] == "ok"
            row = api.get(f"/api/runs/{run_id}").json()
            assert row["status"] == "error" and "No space left" in row["summary"]["error"]
            assert row["duration_s"] > 1.0 and row["recording"] is not None
            recorded = read_recording(row["recording"])
            assert recorded.time_s[-1] >= 1.0
            api.post("/api/sim/stop", headers=A)


@pytest.mark.slow
@pytest.mark.browser
def test_the_cockpit_says_the_bench_cannot_record_when_the_disk_is_full(tmp_path, page):
    with tmpfs(tmp_path / "disk", "12m") as disk:
        (disk / "ballast").write_bytes(b"\0" * 7_000_000)
        with serve(disk / "data", "--rerun", "off", "--no-viser") as (url, _):
            page.goto(url)
            page.wait_for_selector("#link-status[data-state=open]", timeout=30000)
            A = issued_headers(url, "alice")
            assert httpx.post(f"{url}/api/sim/start", json={"mode": "fast"}, headers=A).status_code == 200
            httpx.put(f"{url}/api/controls", json={"gear": "D", "pedal": 0.6}, headers=A)
            banner = page.locator("#banner[data-kind=error]")
            banner.wait_for(timeout=60000)
            assert banner.text_content().startswith("The bench cannot record: ")
            assert "No space left on device" in banner.text_content()


# --- item 5: a second server on the data folder -----------------------------------------------------------
def test_a_second_server_on_the_data_folder_is_refused_naming_the_first_ones_pid(tmp_path):
    with service_client(tmp_path) as api:
        A = issued(api, "alice")
        run_id = api.post("/api/sim/start", json={"mode": "realtime"}, headers=A).json()["run_id"]
        child = hilbench(tmp_path, "serve", "--port", str(free_port()), "--rerun", "off", "--no-viser",
                         timeout_s=30)
        assert child.returncode == 2
        assert child.stderr.strip() == (f"hilbench serve: error: data folder {tmp_path} is in use by another "
                                        f"hilbench server (pid {os.getpid()}); stop it or set "
                                        "HILBENCH_DATA_DIR to another folder")
        assert api.get("/api/state").json()["run_id"] == run_id  # the first server's run goes on
        assert api.get(f"/api/runs/{run_id}").json()["status"] == "running"
        stopped = api.post("/api/sim/stop", headers=A)
        if stopped.status_code == 409 and stopped.json().get("reason") == "lease_lapsed":
            stopped = api.post("/api/sim/stop", headers=A)  # told once that its lease lapsed meanwhile
        assert stopped.status_code == 200, stopped.text
        assert api.get(f"/api/runs/{run_id}").json()["recording"] is not None


# --- item 8: conversions ----------------------------------------------------------------------------------
def test_two_csv_downloads_at_once_both_succeed_from_one_conversion(tmp_path):
    with service_client(tmp_path) as api:
        A = issued(api, "alice")
        run_id = api.post("/api/sim/start", json={"mode": "fast"}, headers=A).json()["run_id"]
        api.put("/api/controls", json={"gear": "D", "pedal": 0.4}, headers=A)
        wait_for(api, lambda s: s["time_s"] >= 120.0)
        api.post("/api/sim/stop", headers=A)
        answers: list[httpx.Response] = []

        def download() -> None:
            answers.append(api.get(f"/api/runs/{run_id}/recording", params={"format": "csv"}))

        downloads = [threading.Thread(target=download) for _ in range(2)]
        for thread in downloads:
            thread.start()
        for thread in downloads:
            thread.join(120)
        assert [a.status_code for a in answers] == [200, 200], [a.text[:200] for a in answers]
        assert answers[0].content == answers[1].content and answers[0].text.startswith("time_s,")
        assert api.app.state.conversions.made == 1  # the second waited for the first's file
        again = api.get(f"/api/runs/{run_id}/recording", params={"format": "csv"})
        assert again.content == answers[0].content and api.app.state.conversions.made == 1


# --- item 10: an interrupted run ----------------------------------------------------------------------------
@pytest.mark.slow
def test_an_interrupted_runs_row_has_its_duration_and_it_replays_and_compares(tmp_path):
    with serve(tmp_path, "--rerun", "off", "--no-viser") as (url, process), BenchClient(url) as bench:
        bench.wait_until(lambda s: s.status != "compiling", timeout=600)
        run_id = bench.start(mode="realtime").run_id
        bench.controls(gear="D", pedal=0.4)
        bench.wait_until(lambda s: s.time_s >= 3.5, timeout=30)
        process.send_signal(signal.SIGKILL)
        process.wait(10)
    with service_client(tmp_path) as api:
        A = issued(api, "alice")
        row = api.get(f"/api/runs/{run_id}").json()
        assert row["status"] == "interrupted"
        recorded = read_recording(row["recording"])
        assert row["duration_s"] == pytest.approx(recorded.time_s[-1] - recorded.time_s[0])
        assert row["summary"]["time_s"] == recorded.time_s[-1] and row["duration_s"] > 2.0
        final = row["summary"]["final"]
        assert set(final) == {"vehicle_speed_kmh", "engine_speed_rpm", "distance_m", "gear"}
        assert final["engine_speed_rpm"] == recorded.signals["engine_speed_rpm"][-1]
        end_s = row["summary"]["time_s"]
        compared = api.post("/api/compare", json={"run_id": run_id, "start_s": end_s - 0.3, "end_s": end_s},
                            headers=A)
        assert compared.status_code == 200, compared.text
        assert compared.json()["success"] is True
    replay = hilbench(tmp_path, "replay", run_id, timeout_s=300)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert "identical to the recording, bit for bit" in replay.stdout


# --- item 12: a data folder that cannot be used -----------------------------------------------------------
def test_a_data_folder_under_a_regular_file_is_one_line_and_exit_2(tmp_path):
    regular = tmp_path / "a-file"
    regular.write_text("not a folder\n")
    child = hilbench(regular / "data", "serve", "--port", str(free_port()), "--rerun", "off", "--no-viser")
    assert child.returncode == 2
    assert child.stderr.strip() == (f"hilbench serve: error: data folder {regular / 'data'} "
                                    "(HILBENCH_DATA_DIR): cannot be made (Not a directory)")
    child = hilbench(regular, "replay", "r20261216-143000-0a1b2c")
    assert child.returncode == 2
    assert child.stderr.strip() == (f"hilbench replay: error: data folder {regular} (HILBENCH_DATA_DIR): "
                                    "is a file, not a folder")


def test_a_read_only_data_folder_is_one_line_and_exit_2(tmp_path):
    with tmpfs(tmp_path / "ro", "1m", "ro") as folder:
        child = hilbench(folder, "serve", "--port", str(free_port()), "--rerun", "off", "--no-viser")
    assert child.returncode == 2
    assert child.stderr.strip() == (f"hilbench serve: error: data folder {folder} (HILBENCH_DATA_DIR): "
                                    "cannot be written (Read-only file system)")


# --- item 15: limits ----------------------------------------------------------------------------------------
def test_runs_are_listed_a_page_at_a_time_with_the_total(tmp_path):
    with service_client(tmp_path) as api:
        A = issued(api, "alice")
        made = [api.post("/api/sim/start", json={"mode": "paused"}, headers=A).json()["run_id"]
                for _ in range(5)]
        api.post("/api/sim/stop", headers=A)
        first = api.get("/api/runs", params={"limit": 2}).json()
        assert first["total"] == 5 and first["limit"] == 2 and first["offset"] == 0
        assert [r["id"] for r in first["runs"]] == made[::-1][:2]  # newest first
        rest = api.get("/api/runs", params={"limit": 2, "offset": 4}).json()
        assert [r["id"] for r in rest["runs"]] == made[:1]
        assert api.get("/api/runs").json()["limit"] == runs_api.RUNS_PAGE
        for bad in ({"limit": 0}, {"limit": runs_api.RUNS_PAGE_MAX + 1}, {"offset": -1}):
            answer = api.get("/api/runs", params=bad)
            assert answer.status_code == 422 and next(iter(bad)) in answer.json()["detail"]


def test_a_run_stops_at_the_run_length_limit(tmp_path):
    with service_client(tmp_path, max_run_s=3.0) as api:
        A = issued(api, "alice")
        run_id = api.post("/api/sim/start", json={"mode": "fast"}, headers=A).json()["run_id"]
        wait_for(api, lambda s: s["status"] == "idle")
        row = api.get(f"/api/runs/{run_id}").json()
        assert row["status"] == "finished" and row["duration_s"] == pytest.approx(3.0)
        assert row["summary"]["stopped"] == "stopped at the run length limit of 3 s simulated"
        assert read_recording(row["recording"]).time_s[-1] == pytest.approx(3.0)
        stepped = api.post("/api/sim/start", json={"mode": "paused"}, headers=A).json()["run_id"]
        assert api.post("/api/sim/step", json={"tasks": 1000}, headers=A).json()["result"]["tasks"] == 300
        row = api.get(f"/api/runs/{stepped}").json()
        assert row["status"] == "finished" and row["summary"]["stopped"].startswith("stopped at the run")


def test_the_disk_limit_stops_the_run_and_refuses_a_start_until_runs_are_deleted(tmp_path):
    with service_client(tmp_path, max_disk_bytes=2_000_000) as api:
        A = issued(api, "alice")
        run_id = api.post("/api/sim/start", json={"mode": "fast"}, headers=A).json()["run_id"]
        wait_for(api, lambda s: s["status"] == "idle")
        row = api.get(f"/api/runs/{run_id}").json()
        assert row["status"] == "finished" and row["recording"] is not None
        assert row["summary"]["stopped"].startswith("stopped at the disk limit")
        refused = api.post("/api/sim/start", json={"mode": "paused"}, headers=A)
        assert refused.status_code == 409 and "at the disk limit of 0.002 GB" in refused.json()["detail"]
        assert api.delete(f"/api/runs/{run_id}", headers=A).status_code == 200
        assert api.post("/api/sim/start", json={"mode": "paused"}, headers=A).status_code == 200


def test_restores_after_one_start_are_limited(tmp_path, monkeypatch):
    monkeypatch.setattr(session_module, "MAX_BRANCHES", 2)
    with service_client(tmp_path) as api:
        A = issued(api, "alice")
        api.post("/api/sim/start", json={"mode": "paused"}, headers=A)
        taken = api.post("/api/snapshots", json={"label": "x"}, headers=A).json()
        snapshot = taken["result"]["snapshot"]["id"]
        for _ in range(2):
            assert api.post(f"/api/snapshots/{snapshot}/restore", headers=A).status_code == 200
        refused = api.post(f"/api/snapshots/{snapshot}/restore", headers=A)
        assert refused.status_code == 409 and "at most 2 branches" in refused.json()["detail"]
        assert api.get("/api/runs").json()["total"] == 3


# --- serve --rerun save:DIR ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_serve_makes_the_rerun_save_folder(tmp_path):
    folder = tmp_path / "not" / "there"
    with serve(tmp_path / "data", "--no-viser", "--rerun", f"save:{folder}"):
        assert folder.is_dir()
    assert RunRegistry(tmp_path / "data").list() == []
