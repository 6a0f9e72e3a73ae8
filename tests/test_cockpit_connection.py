"""The cockpit's connection in a real browser: a second browser is a read-only viewer while the first holds
the lease; the page stays responsive with the simulation in fast mode and 200 Hz frames (frame time and
input latency measured and printed); a killed server shows as disconnected, the controls go to a safe
state and the page reconnects by itself when the server is back."""

from __future__ import annotations

import json
import time

import httpx
import pytest
from cockpit_support import (  # noqa: F401 (the fixtures bench and cockpits)
    bench_fixture,
    cockpits_fixture,
    screenshot,
    start_by_hand,
    wait_sim_time,
)
from playwright.sync_api import expect

pytestmark = [pytest.mark.browser, pytest.mark.slow]



def test_a_second_browser_is_a_read_only_viewer_while_the_first_holds_the_lease(bench, cockpits, tmp_path):
    driver = cockpits.open()
    start_by_hand(driver)
    driver.click("#gear-buttons [data-gear=D]")
    viewer = cockpits.open()
    viewer.wait_for_selector("#role[data-role=viewer]", timeout=10000)
    assert driver.text_content("#role") == "in control"
    assert viewer.text_content("#role") == "viewer (read-only)"
    holder = driver.evaluate("window.cockpit.clientName()")
    assert viewer.text_content("#banner").startswith(f"Viewer: client {holder} holds control.")
    for control in ("#pedal", "#brake", "#gear-buttons [data-gear=N]", "[data-cruise=set]", "#run-stop",
                    "#start-run", "#snapshot-take", "#dtcs-clear", "#fault-add"):
        assert viewer.locator(control).is_disabled(), control
    viewer.locator("body").focus()
    viewer.keyboard.press("ArrowUp")  # a viewer's keys do nothing
    driver.locator("body").focus()
    driver.keyboard.press("ArrowUp")
    driver.keyboard.press("ArrowUp")
    expect(viewer.locator("#pedal-value")).to_have_text("20 %", timeout=10000)
    assert httpx.get(bench.url + "/api/state").json()["controls"]["pedal"] == pytest.approx(0.2)
    screenshot(viewer, tmp_path, "viewer")
    driver.click("#release")
    viewer.wait_for_selector("#role[data-role=free]", timeout=10000)
    assert viewer.locator("#pedal").is_enabled() and viewer.locator("#banner").is_hidden()


def test_the_page_stays_responsive_in_fast_mode_with_200_hz_frames(bench, cockpits, tmp_path):
    page = cockpits.open()
    page.select_option("#frame-rate", "200")
    start_by_hand(page, mode="fast")
    page.click("#gear-buttons [data-gear=D]")
    page.locator("body").focus()
    page.evaluate("window.cockpit.perf.reset(); window.cockpit.link.received = 0")
    for _ in range(10):
        for key in ("ArrowUp", "ArrowUp", "ArrowDown"):
            page.keyboard.press(key)
            time.sleep(0.15)
    report = page.evaluate("window.cockpit.report()")
    print("cockpit figures, fast mode, 200 Hz frames:", json.dumps(report))
    assert report["frames_received"] > report["frames_drawn"] > 0  # frames it could not draw were dropped
    assert report["frames_drawn"] <= report["animation_frames"]  # at most one frame drawn per screen refresh
    interval, latency = report["frame_interval_ms"], report["input_latency_ms"]
    assert interval["p95"] < 100 and interval["max"] < 1000  # never froze
    assert latency["n"] >= 30 and latency["p95"] < 250
    assert page.text_content("#pedal-value") == "90 %"  # ten rounds of +20 -10 %, capped at 100 %
    screenshot(page, tmp_path, "fast-200hz")
    page.click("#run-stop")
    page.wait_for_selector("#run-stop[disabled]")


def test_a_page_that_goes_away_has_its_pedal_released_when_the_lease_lapses(bench, cockpits, tmp_path):
    driver = cockpits.open()
    start_by_hand(driver)
    driver.click("#gear-buttons [data-gear=D]")
    driver.locator("body").focus()
    for _ in range(5):
        driver.keyboard.press("ArrowUp")
    watcher = cockpits.open()
    expect(watcher.locator("#pedal-value")).to_have_text("50 %", timeout=10000)
    holder = driver.evaluate("window.cockpit.clientName()")
    driver.context.close()  # the browser went away without a word
    deadline = time.monotonic() + 25
    while (lease := httpx.get(bench.url + "/api/state").json()["lease"])["holder"] is not None:
        assert time.monotonic() < deadline, f"{holder} holds {lease}; {bench.log.read_text()[-2000:]}"
        time.sleep(0.2)
    watcher.wait_for_selector("#role[data-role=free]", timeout=5000)
    expect(watcher.locator("#pedal-value")).to_have_text("0 %", timeout=10000)
    server = httpx.get(bench.url + "/api/state").json()
    assert server["lease"]["holder"] is None and server["controls"]["pedal"] == 0.0
    assert "lease lapsed" in watcher.locator(".toast").last.text_content()
    screenshot(watcher, tmp_path, "lease-lapsed")


def test_a_killed_server_shows_as_disconnected_and_the_page_reconnects_when_it_is_back(bench, cockpits,
                                                                                       tmp_path):
    page = cockpits.open()
    start_by_hand(page)
    page.locator("body").focus()
    for _ in range(3):
        page.keyboard.press("ArrowUp")
    assert page.text_content("#pedal-value") == "30 %"
    bench.kill()
    page.wait_for_selector("#link-status[data-state=closed]", timeout=10000)
    assert page.text_content("#link-status") == "disconnected"
    assert page.text_content("#banner").startswith("Disconnected from the bench: reconnecting by itself.")
    assert page.text_content("#pedal-value") == "0 %" and page.locator("#pedal").is_disabled()
    screenshot(page, tmp_path, "disconnected")
    bench.start()
    page.wait_for_selector("#link-status[data-state=open]", timeout=30000)
    page.wait_for_selector("#banner", state="hidden", timeout=10000)
    assert page.text_content("#role") == "control free"
    start_by_hand(page)
    wait_sim_time(page, 0.5)
    screenshot(page, tmp_path, "reconnected")
    assert not page.errors
