"""The cockpit's J1939 panel in a real chromium: a live run's vehicle network with each group's name, PGN,
source, destination, rate and signals with units, DM1's DTC as SPN/FMI with its text, a frame another node
put on the live bus, and the filter by source and by PGN."""

from __future__ import annotations

import time

import pytest

from server.api.config import ServiceConfig
from server.api.main import create_app
from tests.conftest import app_in_uvicorn

pytestmark = [pytest.mark.browser, pytest.mark.slow]
OTHER_NODE = 0x42
GROUPS = "#vehicle-network tbody[data-pgn]"  # a group's identity, then what it carries


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    """The bench app in uvicorn, a run going with its network on a python-can virtual bus and an open
    injector; yields the base URL and the bus's channel."""
    app = create_app(ServiceConfig(data_dir=tmp_path_factory.mktemp("j1939-browser")))
    with app_in_uvicorn(app) as url:
        channel = f"hilbench-panel-{time.monotonic_ns()}"
        session = app.state.session
        session.call("start", {"mode": "realtime",
                               "vehicle_bus": {"interface": "virtual", "channel": channel}})
        session.call("fault_add", {"target": "cyl3", "kind": "injector_off"})
        yield url, channel


def test_the_j1939_panel_decodes_the_live_network_and_filters_it(service, page):
    import can

    base, channel = service
    with can.Bus(interface="virtual", channel=channel) as other:
        other.send(can.Message(arbitration_id=0x18FF0000 | OTHER_NODE, data=bytes(range(8))))
    errors = []
    page.on("pageerror", errors.append)
    page.set_viewport_size({"width": 1280, "height": 800})
    page.goto(base + "/")
    page.click("#tabbutton-vehicle")
    eec1 = page.locator(f"{GROUPS}[data-pgn='61444']")
    eec1.wait_for(timeout=20_000)
    cells = eec1.locator("tr.identity td").all_inner_texts()
    assert cells[:4] == ["EEC1", "61444", "0 engine #1", "255 global"]
    assert 90 <= float(cells[4]) <= 101
    assert "EngineSpeed" in eec1.locator("tr.decoded").inner_text() and " rpm" in eec1.inner_text()
    dm1 = page.locator(f"{GROUPS}[data-pgn='65226']")
    page.wait_for_function("document.querySelector(\"#vehicle-network tbody[data-pgn='65226']\")"
                           "?.textContent.includes('SPN 653 FMI 5')", timeout=20_000)
    assert "engine injector cylinder #3: current below normal or open circuit" in dm1.inner_text()
    page.wait_for_selector(f"#vn-source option[value='{OTHER_NODE}']", state="attached", timeout=20_000)
    page.select_option("#vn-source", str(OTHER_NODE))
    assert page.locator(GROUPS).count() == 1  # the other node's proprietary group only
    assert page.locator(f"{GROUPS} tr.identity td").all_inner_texts()[:3] == ["unknown", "65280",
                                                                              str(OTHER_NODE)]
    assert page.locator(f"{GROUPS} tr.decoded").inner_text() == bytes(range(8)).hex()
    page.select_option("#vn-source", "")
    page.fill("#vn-pgn", "61445")
    assert page.locator(f"{GROUPS} tr.identity td:first-child").all_inner_texts() == ["ETC2"]
    assert not errors, errors


def test_the_start_forms_fmr_and_vehicle_bus_reach_the_run_and_a_bad_channel_shows_the_422(service, page):
    """The start form's FMR (a process in lockstep) and vehicle bus (virtual, a channel of its own) are the
    started run's, as /api/state says and the panel shows; a channel python-can's names cannot have shows
    the server's 422."""
    import httpx

    base, _ = service
    channel = f"hilbench-form-{time.monotonic_ns()}"
    page.goto(base + "/")
    page.wait_for_selector("#link-status[data-state=open]", timeout=15_000)
    page.click("#tabbutton-driver")
    page.check("input[name=source][value=manual]")
    page.select_option("#start-mode", "paused")
    page.click("#start-form details.options summary")
    page.select_option("#start-ecu", "process")
    page.check("#start-lockstep")
    page.select_option("#start-vehicle-bus", "virtual")
    page.fill("#start-vehicle-channel", "bad channel")
    with page.expect_response(lambda r: r.url.endswith("/api/sim/start")) as answer:
        page.click("#start-run")
    refused = answer.value
    assert refused.status == 422
    detail = refused.json()["detail"]
    page.wait_for_selector("#run-result.error", timeout=15_000)
    assert "vehicle_bus.channel" in detail and page.inner_text("#run-result") == detail
    page.fill("#start-vehicle-channel", channel)
    page.click("#start-run")
    page.wait_for_function("([ch]) => window.cockpit.link.frame?.state?.vehicle_bus?.channel === ch",
                           arg=[channel], timeout=60_000)
    state = httpx.get(base + "/api/state").json()
    assert state["ecu"]["kind"] == "process" and state["ecu"]["lockstep"] is True
    assert state["vehicle_bus"]["interface"] == "virtual" and state["vehicle_bus"]["channel"] == channel
    assert not page.locator("#run-result.error").count()
    line = page.inner_text("#run-ecu")  # the cockpit says where the run's FMR and vehicle bus are
    assert line.startswith("FMR process (lockstep) on udp_multicast 239.255.") and " 0 missing" in line
    assert f"vehicle bus virtual {channel}" in line
