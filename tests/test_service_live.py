"""`hilbench serve` as a user starts it: a live uvicorn on loopback, driven with BenchClient over REST and
the WebSocket; killed with SIGKILL and restarted; stopped with SIGTERM; with a token; and what listens."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import httpx
import pytest
from conftest import serve
from websockets.exceptions import ConnectionClosedError
from websockets.sync.client import connect

from server.client import BenchClient, BenchError
from server.service.registry import RunRegistry
from server.sim.scenarios.recording import read_recording

pytestmark = pytest.mark.slow
TOKEN = "a-test-token-of-some-length"


def ready(bench: BenchClient) -> None:
    bench.wait_until(lambda s: s.status != "compiling", timeout=600, poll_s=0.2)


def listening(port: int) -> list[str]:
    """Local addresses with a listening TCP socket on `port` (from `ss -ltn`)."""
    out = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout
    return [line.split()[3] for line in out.splitlines() if line.split()[3].endswith(f":{port}")]


def test_a_script_drives_the_live_server_and_streams_its_frames(tmp_path):
    with serve(tmp_path) as (url, _), BenchClient(url) as bench:
        ready(bench)
        port = int(url.rsplit(":", 1)[1])
        assert listening(port) == [f"127.0.0.1:{port}"]
        bench.start(mode="realtime")
        bench.controls(pedal=0.4)
        frames = []
        for frame in bench.stream(["engine_speed_rpm", "pedal"], rate_hz=50):
            frames.append(frame)
            if len(frames) == 100:
                break
        assert set(frames[-1]["values"]) == {"engine_speed_rpm", "pedal"}
        assert frames[-1]["values"]["pedal"] == 0.4 and frames[-1]["values"]["engine_speed_rpm"] > 700
        times = [f["t"] for f in frames]
        assert 1.6 < times[-1] - times[0] < 2.4  # 100 frames at 50 Hz of a real-time run: about 2 s
        assert 0.8 < bench.state().timing.real_time_factor < 1.2  # pacing figures: `hilbench bench service`
        viewer = BenchClient(url)
        with pytest.raises(BenchError, match="409: control is held by client"):
            viewer.controls(pedal=1.0)
        assert viewer.state().lease.holder == bench.name and not viewer.state().lease.yours
        bench.stop()
        assert bench.runs()[0].status == "finished"


def test_websocket_controls_events_and_bad_messages(tmp_path):
    with serve(tmp_path) as (url, _), BenchClient(url) as bench:
        ready(bench)
        bench.start(mode="fast")
        with connect(url.replace("http", "ws") + "/ws?client_id=" + bench.client_id) as ws:
            assert json.loads(ws.recv())["type"] == "hello"
            replies = []
            for message in ({"rate_hz": 500}, {"subscribe": ["boost"]}, {"controls": {"pedal": 2}}, "[1]",
                            {"controls": {"pedal": 0.3, "gear": "D"}}, {"command": "pause"}):
                ws.send(message if isinstance(message, str) else json.dumps(message))
                while (reply := json.loads(ws.recv()))["type"] == "frame":
                    pass
                replies.append(reply)
            assert [r["type"] for r in replies] == ["error", "error", "error", "error", "ack", "ack"]
            assert "rate_hz must be a number within [1, 200]" in replies[0]["message"]
            assert "no signal 'boost'" in replies[1]["message"]
            assert replies[2]["message"].startswith("pedal: Input should be less than or equal to 1")
            ws.send(json.dumps({"command": "resume"}))
            events = []
            deadline = time.monotonic() + 30
            while not any(e["kind"] == "shift" for e in events):
                assert time.monotonic() < deadline, "no shift event within 30 s"
                message = json.loads(ws.recv())
                events += message.get("events", [])
            assert {"command", "shift"} <= {e["kind"] for e in events}


def test_sigkill_loses_at_most_two_seconds_and_sigterm_finishes_the_recording(tmp_path):
    with serve(tmp_path) as (url, process), BenchClient(url) as bench:
        ready(bench)
        run_id = bench.start(mode="realtime").run_id
        bench.controls(pedal=0.3)
        bench.wait_until(lambda s: s.time_s >= 3.5, timeout=30)
        simulated = bench.state().time_s
        process.send_signal(signal.SIGKILL)
        process.wait(10)
    with serve(tmp_path) as (url, process), BenchClient(url) as bench:
        row = {r.id: r for r in bench.runs()}[run_id]
        assert row.status == "interrupted"
        recording = read_recording(row.recording)
        assert simulated - 2.0 <= recording.time_s[-1] <= simulated + 0.05
        assert recording.events[0].kind == "command"
        ready(bench)
        second = bench.start(mode="realtime").run_id
        bench.wait_until(lambda s: s.time_s >= 1.0, timeout=30)
        process.send_signal(signal.SIGTERM)
        assert process.wait(30) in (0, -signal.SIGTERM)  # uvicorn shuts down, then re-raises the signal
    row = RunRegistry(tmp_path).get(second)
    assert row.status == "finished" and read_recording(row.recording).time_s[-1] >= 1.0


def test_a_token_guards_every_request_and_the_websocket(tmp_path):
    with serve(tmp_path, env={"HILBENCH_TOKEN": TOKEN}) as (url, _):
        assert httpx.get(url + "/api/state").status_code == 401
        assert httpx.get(url + "/").status_code == 401
        with BenchClient(url, token=TOKEN) as bench:
            assert bench.health().status == "ok"
        assert httpx.get(url + f"/?token={TOKEN}").status_code == 200
        with connect(url.replace("http", "ws") + "/ws") as ws, pytest.raises(ConnectionClosedError) as closed:
            ws.recv()
        assert closed.value.rcvd.code == 4401
        with connect(url.replace("http", "ws") + f"/ws?token={TOKEN}") as ws:
            assert json.loads(ws.recv())["type"] == "hello"


def test_binding_beyond_loopback_without_a_token_is_refused_in_one_line(tmp_path):
    env = {**os.environ, "HILBENCH_DATA_DIR": str(tmp_path), "HILBENCH_TOKEN": ""}
    command = [sys.executable, "-m", "server", "serve", "--host", "0.0.0.0"]
    child = subprocess.run(command, capture_output=True, text=True, timeout=60, env=env)
    assert child.returncode == 2
    assert child.stderr.strip() == ("hilbench serve: error: --host 0.0.0.0 is beyond loopback: give a token "
                                    "(--token-file PATH or HILBENCH_TOKEN), which every request will then "
                                    "need")
