"""The cockpit's driver simulation, snapshots and runs in a real browser: the source's cruise-control
experiment run from the driver panel to its end with every expectation passed, a snapshot restored into a
branch, and a finished run replayed through the instruments and traces."""

from __future__ import annotations

import httpx
import pytest
from cockpit_support import (  # noqa: F401 (the fixtures bench and cockpits)
    bench_fixture,
    cockpits_fixture,
    screenshot,
    sim_time,
    slide,
    start_by_hand,
    wait_sim_time,
)
from playwright.sync_api import expect

pytestmark = [pytest.mark.browser, pytest.mark.slow]



def test_cruise_control_gradient_runs_from_the_driver_panel_with_every_expectation_passed(bench, cockpits,
                                                                                         tmp_path):
    page = cockpits.open()
    page.click("#tabbutton-driver")
    page.check("input[name=source][value=profile]")
    page.select_option("#start-profile", "cruise_control_gradient")
    assert "cruise control set at 60 km/h" in page.text_content("#profile-description")
    page.select_option("#start-mode", "realtime")
    page.click("#start-run")
    page.wait_for_function("window.cockpit.link.frame?.state?.cycle && window.cockpit.link.frame.t > 1")
    assert page.text_content("#target-speed") == "60.0"
    assert 55 < float(page.text_content("#actual-speed")) < 65
    assert page.get_attribute("#lamp-cruise", "data-on") == "true"
    assert page.locator("#take-over").is_visible()
    assert page.locator("#expectations tbody tr[data-verdict=pending]").count() == 7
    screenshot(page, tmp_path, "cruise-running")
    page.select_option("#run-mode", "fast")
    expect(page.locator("#run-result")).to_contain_text("every expectation passed", timeout=120000)
    assert page.locator("#expectations tbody tr[data-verdict=pass]").count() == 7
    assert page.text_content("#run-result").endswith("every expectation passed (7 of 7)")
    page.click("#tabbutton-runs")
    row = page.locator("#runs tbody tr[data-status=finished]").first
    row.wait_for()
    assert "profile:cruise_control_gradient" in row.text_content() and "✓ all 7 passed" in row.text_content()
    assert " g/km, " in row.locator(".trip").text_content()  # the trip summary's fuel over its 3 km
    blf = page.request.get(row.locator("a", has_text="CAN BLF").evaluate("a => a.href"))
    assert blf.status == 200 and blf.body()[:4] == b"LOGG"  # the run's J1939 bus as a BLF log
    screenshot(page, tmp_path, "cruise-finished")
    assert not page.errors


def test_a_restored_snapshot_goes_back_in_time_and_starts_a_listed_branch(bench, cockpits, tmp_path):
    page = cockpits.open()
    first = start_by_hand(page)
    page.click("#gear-buttons [data-gear=D]")
    slide(page, "#pedal", 40)
    wait_sim_time(page, 2)
    page.click("#tabbutton-snapshots")
    page.fill("#snapshot-label", "before the hill")
    page.click("#snapshot-take")
    page.wait_for_selector("#snapshots tbody tr[data-snapshot]")
    taken = float(page.text_content("#snapshots tbody tr[data-snapshot] td:nth-child(4)"))
    assert page.text_content("#snapshots tbody tr[data-snapshot] td:nth-child(2)") == "before the hill"
    wait_sim_time(page, taken + 3)
    assert "(not a branch)" in page.text_content("#branch-info")
    page.click("#snapshots tbody tr[data-snapshot] button")
    page.wait_for_function(f"window.cockpit.link.frame.state.branch_of === '{first}'", timeout=15000)
    assert sim_time(page) < taken + 1.5
    assert page.text_content("#branch-info").endswith(f"branched from {first}")
    branch = page.evaluate("window.cockpit.link.frame.run_id")
    assert httpx.get(bench.url + "/api/state").json()["branch_of"] == first
    assert page.evaluate("window.cockpit.history.lastTime") < taken + 1.5  # the trace went back too
    page.click("#tabbutton-runs")
    page.wait_for_selector(f"#runs tbody tr[data-run='{branch}']")
    assert f"branch of {first}" in page.text_content(f"#runs tbody tr[data-run='{branch}']")
    assert page.get_attribute(f"#runs tbody tr[data-run='{first}']", "data-status") == "branched"
    screenshot(page, tmp_path, "branch")


def test_a_finished_run_replays_through_the_instruments_and_traces(bench, cockpits, tmp_path):
    page = cockpits.open()
    page.click("#tabbutton-runs")
    row = page.locator("#runs tbody tr", has_text="profile:cruise_control_gradient").first
    row.wait_for()
    row.locator("button", has_text="Replay").click()
    page.wait_for_selector("#replay-bar:not([hidden])", timeout=30000)
    page.click("#replay-play")  # pause, then look at the recording 100 s in (downhill on cruise control)
    slide(page, "#replay-position", 100)
    page.wait_for_function("Math.abs(Number(document.getElementById('speedo').dataset.value) - 60) < 5")
    assert "Replay of run" in page.text_content("#banner")
    assert page.evaluate("window.cockpit.traces.view.markers.length") > 0
    assert page.locator("#pedal").is_disabled()
    screenshot(page, tmp_path, "replay")
    page.click("#replay-close")
    assert page.locator("#replay-bar").is_hidden()
