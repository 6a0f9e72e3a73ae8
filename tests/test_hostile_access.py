"""The service's access layer probed as an attacker and an unlucky operator would (issue 25): pages of other
sites, a rebinding DNS name, clients naming another's id, a watcher polling as the holder, deep and huge
WebSocket messages, numbers that are strings or 400 digits long, the token kept out of `ps`; and a script
whose stream keeps its lease, and learns when the lease lapsed all the same."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from conftest import WS_URL, app_in_uvicorn, free_port, issued, serve, service_client
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

from server.client import BenchClient, LeaseLost

FOREIGN = "http://attacker.example"
TOKEN = "a-test-token-of-some-length"
LEASE_S = 1.5


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    with service_client(tmp_path_factory.mktemp("hostile"), lease_s=LEASE_S) as client:
        yield client


@pytest.fixture
def alice(api):
    """A client holding the lease on a paused run by hand; it releases the lease after the test."""
    headers = issued(api, "alice")
    assert api.post("/api/sim/start", json={"mode": "paused"}, headers=headers).status_code == 200
    yield headers
    api.post("/api/sim/release", headers=headers)


def lease(api, headers=None) -> dict:
    return api.get("/api/state", headers=headers or {}).json()["lease"]


# --- item 3: pages of other sites, DNS rebinding ------------------------------------------------------------
def test_a_websocket_of_a_foreign_origin_is_refused_and_its_controls_never_applied(api, alice):
    with pytest.raises(WebSocketDenialResponse) as refused, api.websocket_connect(
            WS_URL, headers={"Origin": FOREIGN}) as socket:
        socket.receive_json()
        socket.send_json({"controls": {"pedal": 0.8}})
        socket.send_json({"command": "stop"})
        socket.receive_json()
    assert refused.value.status_code == 403 and "attacker.example" in refused.value.json()["detail"]
    state = api.get("/api/state").json()
    assert state["status"] == "paused" and state["controls"]["pedal"] == 0.0
    with api.websocket_connect(WS_URL, headers={"Origin": "http://127.0.0.1:8000"}) as socket:
        assert socket.receive_json()["type"] == "hello"  # the cockpit's own origin


@pytest.mark.parametrize("headers", [
    {"Origin": FOREIGN, "Content-Type": "application/x-www-form-urlencoded"},
    {"Content-Type": "application/x-www-form-urlencoded"},  # a form without Origin (an old browser)
    {"Sec-Fetch-Site": "cross-site"},
    {"Origin": "null"},  # a sandboxed page
])
def test_a_cross_site_post_is_refused_and_the_run_goes_on(api, alice, headers):
    api.post("/api/sim/mode", json={"mode": "fast"}, headers=alice)
    response = api.post("/api/sim/pause", content=b"x=1", headers={**alice, **headers})
    assert response.status_code in (403, 415), response.text
    assert "other site" in response.json()["detail"] or "Sec-Fetch-Site" in response.json()["detail"]
    assert api.get("/api/state").json()["status"] == "running"
    assert api.post("/api/sim/pause", headers={**alice, "Origin": "http://localhost:8000",
                                               "Sec-Fetch-Site": "same-origin"}).status_code == 200


@pytest.mark.parametrize("host", ["attacker.example", "attacker.example:8000", "127.0.0.1:9999",
                                  "[::2]:8000"])
def test_a_host_that_is_not_this_server_is_refused_reads_included(api, host):
    for response in (api.get("/api/state", headers={"Host": host}), api.get("/", headers={"Host": host}),
                     api.post("/api/clients", headers={"Host": host})):
        assert response.status_code == 403 and "is not this server's name" in response.json()["detail"]
    for good in ("127.0.0.1:8000", "localhost:8000", "[::1]:8000"):
        assert api.get("/api/health", headers={"Host": good}).status_code == 200


def test_allowed_hosts_are_the_operators_choice(tmp_path):
    from server.api.config import ServiceConfig
    from server.api.main import create_app
    from server.service.session import Session

    config = ServiceConfig(data_dir=tmp_path, allowed_hosts=("bench.lan", "proxy.lan:443"))
    app = create_app(config, session=Session(tmp_path))
    with TestClient(app, base_url="http://bench.lan:8000") as client:
        assert client.get("/api/health").status_code == 200
        assert client.get("/api/health", headers={"Host": "proxy.lan:443"}).status_code == 200
        assert client.get("/api/health", headers={"Host": "proxy.lan:8000"}).status_code == 403


# --- item 7: the lease ------------------------------------------------------------------------------------
def test_the_command_log_names_clients_by_their_public_name_never_their_secret_id(api, alice):
    assert api.put("/api/controls", json={"pedal": 0.2}, headers=alice).status_code == 200
    run_id = api.get("/api/state").json()["run_id"]
    commands = api.get(f"/api/runs/{run_id}/commands").json()
    secret = alice["X-Client-Id"]
    assert commands and secret not in json.dumps(commands)
    assert commands[-1]["client"] == lease(api)["holder"] and commands[-1]["client"].startswith("alice-")


def test_naming_the_holder_takes_nothing_and_its_id_is_never_shown(api, alice):
    shown = lease(api)
    assert shown["holder"].startswith("alice-") and shown["yours"] is False
    assert lease(api, alice)["yours"] is True
    secret = alice["X-Client-Id"]
    for claim in (shown["holder"], "alice", "anonymous"):
        refused = api.put("/api/controls", json={"pedal": 1.0}, headers={"X-Client-Id": claim})
        assert refused.status_code == 403 and refused.json()["reason"] == "unknown_client"
    assert api.put("/api/controls", json={"pedal": 1.0}).status_code == 403  # no id: watch only
    with api.websocket_connect(f"{WS_URL}?client_id={shown['holder']}") as socket:
        with pytest.raises(WebSocketDisconnect) as closed:
            socket.receive_json()
        assert closed.value.code == 4403
    mallory = issued(api, "mallory")
    refused = api.put("/api/controls", json={"pedal": 1.0}, headers=mallory)
    assert refused.status_code == 409 and refused.json()["reason"] == "lease_held"
    assert api.get("/api/state").json()["controls"]["pedal"] == 0.0
    for path in ("/api/state", "/api/runs", "/openapi.json"):
        assert secret not in api.get(path).text
    commands = api.get(f"/api/runs/{api.get('/api/state').json()['run_id']}/commands").json()
    assert commands == [] or secret not in json.dumps(commands)


def test_polling_reads_as_the_holder_do_not_keep_the_lease_only_its_actions_do(api, alice):
    deadline = time.monotonic() + LEASE_S + 1.0
    while time.monotonic() < deadline:  # the holder only watches: its lease lapses
        api.get("/api/state", headers=alice)
        api.get("/api/params", headers=alice)
        time.sleep(0.1)
    assert lease(api)["holder"] is None
    bob = issued(api, "bob")
    assert api.post("/api/sim/step", json={"tasks": 1}, headers=bob).status_code == 200
    refused = api.post("/api/sim/step", json={"tasks": 1}, headers=alice)  # alice learns her lease lapsed
    assert refused.status_code == 409 and refused.json()["reason"] in ("lease_lapsed", "lease_held")
    deadline = time.monotonic() + LEASE_S * 2
    while time.monotonic() < deadline:  # bob acts (renews) now and then: his lease holds
        assert api.post("/api/sim/renew", headers=bob).json() == {"renewed": True}
        time.sleep(LEASE_S / 3)
    assert lease(api, bob)["yours"] is True
    api.post("/api/sim/release", headers=bob)


def test_a_lapsed_lease_refuses_its_holders_next_command_once_then_it_takes_it_again(api, alice):
    api.put("/api/controls", json={"pedal": 0.4}, headers=alice)  # on a paused run, too
    time.sleep(LEASE_S + 0.5)
    assert api.get("/api/state").json()["controls"]["pedal"] == 0.0  # the server released the pedal
    refused = api.put("/api/controls", json={"pedal": 0.4}, headers=alice)
    assert refused.status_code == 409 and refused.json()["reason"] == "lease_lapsed"
    assert "pedal was released" in refused.json()["detail"]
    assert api.put("/api/controls", json={"pedal": 0.4}, headers=alice).status_code == 200
    assert lease(api, alice)["yours"] is True


def test_deleting_a_run_needs_the_lease(api, alice):
    run_id = api.get("/api/state").json()["run_id"]
    api.post("/api/sim/stop", headers=alice)
    bob = issued(api, "bob")
    assert api.delete(f"/api/runs/{run_id}", headers=bob).status_code == 409
    assert api.delete(f"/api/runs/{run_id}").status_code == 403
    assert api.get(f"/api/runs/{run_id}").status_code == 200
    assert api.delete(f"/api/runs/{run_id}", headers=alice).status_code == 200


def test_a_refused_start_takes_no_lease(api):
    bob = issued(api, "bob")
    for body, status in (({"profile": "no_such_profile"}, 404), ({"rate": "fast"}, 422), ({"seed": 0}, 422)):
        assert api.post("/api/sim/start", json=body, headers=bob).status_code == status
        assert lease(api)["holder"] is None
    assert api.post("/api/compare", json={}, headers=bob).status_code in (404, 409)
    assert lease(api)["holder"] is None


def test_compare_needs_the_lease_and_numbers_that_are_numbers(api, alice):
    bob = issued(api, "bob")
    assert api.post("/api/compare", json={}, headers=bob).status_code == 409
    for value in ("0.5", True):
        response = api.post("/api/compare", json={"start_s": value}, headers=alice)
        assert response.status_code == 422 and response.json()["detail"].startswith("start_s:"), response.text


# --- item 13: deep and huge WebSocket messages -------------------------------------------------------------
def test_a_deep_or_huge_websocket_message_is_answered_with_an_error_and_the_socket_goes_on(api):
    with api.websocket_connect(WS_URL) as socket:
        assert socket.receive_json()["type"] == "hello"
        for text, words in (("[" * 5000 + "]" * 5000, "nests at most 16"),
                            ('{"ping": "' + "x" * 70_000 + '"}', "at most 65536 characters"),
                            ('{"ping": "[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[["}', None)):
            socket.send_text(text)
            while (reply := socket.receive_json())["type"] == "frame":
                pass
            if words is None:
                assert reply["type"] == "pong"  # brackets inside a string are not nesting
            else:
                assert reply["type"] == "error" and words in reply["message"], reply
        socket.send_bytes(b"\x00\x01")
        while (reply := socket.receive_json())["type"] == "frame":
            pass
        assert reply["type"] == "error" and "JSON text" in reply["message"]
    assert api.get("/api/health").status_code == 200


# --- items 9, 16 and the snapshot ---------------------------------------------------------------------------
def test_an_integer_of_400_digits_is_refused_naming_the_parameter_and_its_range(api, alice):
    body = b'{"values": {"road_gradient_offset_pct": ' + b"9" * 400 + b"}}"
    response = api.patch("/api/params", content=body, headers={**alice, "Content-Type": "application/json"})
    assert response.status_code == 422
    assert "road_gradient_offset_pct must be a number within [-15, 15] %" in response.json()["detail"]
    huge = api.post("/api/sim/step", content=b'{"tasks": ' + b"9" * 400 + b"}",
                    headers={**alice, "Content-Type": "application/json"})
    assert huge.status_code == 422 and huge.json()["detail"].startswith("tasks:")


def test_a_snapshot_needs_no_body(api, alice):
    response = api.post("/api/snapshots", headers=alice)
    assert response.status_code == 200, response.text
    assert response.json()["result"]["snapshot"]["label"] == ""


# --- item 14: the token -----------------------------------------------------------------------------------
def test_a_token_from_a_file_stays_out_of_ps_and_refusals_are_readable(tmp_path):
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    with serve(tmp_path / "data", "--rerun", "off", "--no-viser", "--token-file", str(token_file),
               env={"HILBENCH_TOKEN": ""}) as (url, process):
        assert httpx.get(url + "/api/health").status_code == 401
        assert TOKEN not in Path(f"/proc/{process.pid}/cmdline").read_text()
        assert httpx.get(url + "/api/health", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
        page = httpx.get(url + "/", headers={"Accept": "text/html,application/xhtml+xml"})
        assert page.status_code == 401 and page.headers["content-type"].startswith("text/html")
        assert "a token is needed" in page.text and "?token=" in page.text and TOKEN not in page.text
        from websockets.exceptions import ConnectionClosedError
        from websockets.sync.client import connect

        socket = connect(url.replace("http", "ws") + "/ws")
        with socket, pytest.raises(ConnectionClosedError) as closed:
            socket.recv()
        assert closed.value.rcvd.code == 4401 and "token required" in closed.value.rcvd.reason


def test_an_unreadable_token_file_is_one_line(tmp_path):
    env = {**os.environ, "HILBENCH_DATA_DIR": str(tmp_path)}
    child = subprocess.run([sys.executable, "-m", "server", "serve", "--token-file", str(tmp_path / "none")],
                           capture_output=True, text=True, timeout=60, env=env)
    assert child.returncode == 2
    assert child.stderr.strip().startswith(f"hilbench serve: error: --token-file {tmp_path / 'none'}: cannot")


# --- a script's stream keeps its lease (README's example, shortened) ---------------------------------------
@contextmanager
def live_bench(folder, lease_s: float):
    """A uvicorn server of the bench in a thread, its session's lease `lease_s` long; yields its URL."""
    from server.api.config import ServiceConfig
    from server.api.main import create_app
    from server.service.session import Session

    port = free_port()
    app = create_app(ServiceConfig(data_dir=folder, port=port), session=Session(folder, lease_s=lease_s))
    with app_in_uvicorn(app, port) as url:
        yield url


def test_a_script_keeps_its_lease_while_it_streams_and_learns_when_it_lapsed(tmp_path):
    with live_bench(tmp_path, lease_s=4.0) as url, BenchClient(url) as bench:
        bench.start(mode="realtime")
        bench.controls(gear="D", pedal=0.5)
        bench.wait_until(lambda s: s.time_s > 5.0, timeout=30)  # waiting longer than the lease keeps it too
        snap = bench.snapshot("before the hill").result["snapshot"]["id"]
        bench.set_params(road_gradient_offset_pct=4.0)
        points = len({t.name: t for t in bench.tables()}["pld_full_load_pt1_s"].values)
        bench.set_params(pld_full_load_pt1_s=[0.2] * points)  # a script sets a curve whole
        assert {t.name: t.values for t in bench.tables()}["pld_full_load_pt1_s"] == [0.2] * points
        kinds = set()
        for frame in bench.stream(["vehicle_speed_kmh", "pedal"]):
            kinds |= {e["kind"] for e in frame["events"]}
            if frame["t"] > 14.0:  # twice the lease since the last command
                break
        assert "lease" not in kinds
        state = bench.state()
        assert state.lease.holder == bench.name and state.lease.yours and state.controls.pedal == 0.5
        stopped_reading = False
        with pytest.raises(LeaseLost, match="lapsed"):
            for _ in bench.stream(["pedal"]):
                if not stopped_reading:
                    stopped_reading = True
                    time.sleep(5.0)  # the script stops reading: a sign it is no longer there
        assert bench.state().controls.pedal == 0.0
        bench.restore(snap)  # the next control takes the lease again
        assert bench.state().lease.yours
        bench.stop()
