"""The cockpit in a real browser, driven by hand: the accelerator moves the tachometer and its trace, an
injection valve switched off lights the DTC lamp and changes its cylinder's torque trace, a refused value
shows the server's message, and the layout holds at 1280x800 and on a 1024x768 tablet."""

from __future__ import annotations

import re
import time

import httpx
import pytest
from cockpit_support import (  # noqa: F401 (the fixtures bench and cockpits)
    TABLET,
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
FIRING_NM = 2000.0  # a cylinder's torque above this only while it fires (V8 preset, half load, gear 4)



def state(bench) -> dict:
    return httpx.get(bench.url + "/api/state").json()


def table(bench, name: str) -> dict:
    """The curve or map `name` as GET /api/params/tables gives it."""
    return next(t for t in httpx.get(bench.url + "/api/params/tables").json() if t["name"] == name)


def chart_series(page, chart: int, name: str) -> tuple[list[float], list[float]]:
    """What chart number `chart` draws for signal `name`: its times and values."""
    return page.evaluate("""([chart, name]) => {
        const plot = window.cockpit.traces.plots[chart];
        const i = plot.signals.indexOf(name) + 1;
        return [Array.from(plot.data[0]), Array.from(plot.data[i])];
    }""", [chart, name])


def test_the_accelerator_raises_the_tachometer_and_its_trace(bench, cockpits, tmp_path):
    page = cockpits.open()
    start_by_hand(page)
    idle = float(page.get_attribute("#tacho", "data-value"))
    assert 500 < idle < 700
    page.click("#gear-buttons [data-gear=N]")
    page.locator("body").focus()
    for _ in range(6):
        page.keyboard.press("ArrowUp")
    assert page.text_content("#pedal-value") == "60 %"
    page.wait_for_function("Number(document.getElementById('tacho').dataset.value) > 1200", timeout=15000)
    times, speeds = chart_series(page, 0, "engine_speed_rpm")
    assert max(speeds) > 1200 and speeds[0] < 700 and times[-1] > times[0]
    assert page.evaluate("window.cockpit.traces.plots[0].scales.x.max") >= times[-1]
    screenshot(page, tmp_path, "accelerator")
    page.keyboard.press("p")
    page.wait_for_function("window.cockpit.link.frame.status === 'paused'", timeout=10000)
    time.sleep(0.3)
    server = state(bench)
    assert server["status"] == "paused" and server["controls"]["pedal"] == pytest.approx(0.6)
    assert page.text_content("#sim-time") == f"{server['time_s']:.2f} s"
    assert float(page.get_attribute("#tacho", "data-value")) == server["values"]["engine_speed_rpm"]
    assert page.text_content("#selector-value") == server["selector"] == "N"
    page.click("#run-pause")
    assert not page.errors


def test_injection_valve_3_off_lights_the_dtc_lamp_and_changes_its_torque(bench, cockpits, tmp_path):
    page = cockpits.open()
    page.select_option("#frame-rate", "200")
    start_by_hand(page)
    slide(page, "#pedal", 50)
    page.click("#gear-buttons [data-gear='4']")
    page.select_option("#charts .chart[data-chart='2'] select", "cyl3_torque_nm")
    wait_sim_time(page, 4)
    page.click("#tabbutton-faults")
    page.click("#valves [data-cylinder='3']")
    page.wait_for_selector("#valves [data-cylinder='3'][aria-pressed=true]", timeout=10000)
    switched = float(page.text_content("#active-faults tbody tr[data-fault] td:nth-child(5)"))
    assert page.text_content("#active-faults tbody tr[data-fault] td:nth-child(2)") == "cyl3"
    page.wait_for_selector("#lamp-dtc[data-on=true]", timeout=15000)
    page.wait_for_selector("#dtcs tbody tr[data-code]", timeout=10000)
    assert page.text_content("#dtcs tbody tr[data-code] td:nth-child(2)") == "cyl3"
    wait_sim_time(page, switched + 3)
    times, torque = chart_series(page, 2, "cyl3_torque_nm")
    before = [v for t, v in zip(times, torque, strict=True) if switched - 3 < t < switched]
    after = [v for t, v in zip(times, torque, strict=True) if switched + 0.5 < t < switched + 3]
    # a firing cylinder's torque peaks near 4000 Nm at half load; without combustion only the gas spring of
    # compression and expansion is left, which stays near 1200 Nm
    assert len(before) > 100 and len(after) > 100
    assert max(before) > FIRING_NM > max(after)
    markers = page.evaluate("window.cockpit.traces.live.markers")
    assert any(m["kind"] == "fault_on" and m["name"] == "cyl3" for m in markers)
    screenshot(page, tmp_path, "valve-3-off")
    page.click("#valves [data-cylinder='3']")
    page.wait_for_selector("#valves [data-cylinder='3'][aria-pressed=false]", timeout=10000)
    page.click("#dtcs-clear")
    page.wait_for_selector("#dtcs tbody tr[data-code] td:nth-child(5):not(:text('active'))", timeout=10000)
    page.click("#tabbutton-can")
    page.wait_for_selector("#can tbody tr[data-message]", timeout=10000)
    assert page.locator("#can tbody tr[data-message]").count() >= 3
    assert not page.errors


# The browser's Gamepad API as a connected standard gamepad presents it (this machine has none).
GAMEPAD = """
const buttons = Array.from({ length: 17 }, () => ({ pressed: false, touched: false, value: 0 }));
const pad = { id: "standard gamepad (test)", index: 0, connected: true, mapping: "standard", timestamp: 0,
  axes: [0, 0, 0, 0], buttons };
navigator.getGamepads = () => [pad];
window.testPad = pad;
addEventListener("load", () => dispatchEvent(Object.assign(new Event("gamepadconnected"), { gamepad: pad })));
"""


def test_a_gamepads_triggers_work_the_accelerator_and_the_brake(bench, cockpits):
    page = cockpits.open(init_script=GAMEPAD)
    assert page.text_content("#gamepad-status").startswith("Gamepad: standard gamepad (test)")
    start_by_hand(page, mode="paused")
    page.evaluate("window.testPad.buttons[7].value = 0.7")
    expect(page.locator("#pedal-value")).to_have_text("70 %")
    page.evaluate("window.testPad.buttons[7].value = 0; window.testPad.buttons[6].value = 0.4")
    expect(page.locator("#brake-value")).to_have_text("40 %")
    time.sleep(1.0)
    controls = state(bench)["controls"]
    assert (controls["pedal"], controls["brake"]) == (0.0, 0.4)


def test_a_value_the_server_refuses_is_shown_in_its_words(bench, cockpits, tmp_path):
    page = cockpits.open()
    start_by_hand(page, mode="paused")
    page.click("#tabbutton-tuning")
    page.wait_for_selector("#param-idle_speed_rpm:not([disabled])")
    page.fill("#param-idle_speed_rpm", "2000")
    page.press("#param-idle_speed_rpm", "Enter")
    message = page.locator("#param-idle_speed_rpm-message")
    expect(message).to_have_text("idle_speed_rpm must be a number within [450, 900] rpm, got 2000")
    assert page.locator(".toast.error").first.text_content().startswith("idle_speed_rpm must be")
    page.fill("#param-idle_speed_rpm", "620")
    page.click("[data-param=idle_speed_rpm] button")
    expect(message).to_have_text(re.compile(r"^set to 620 at "))
    assert state(bench)["time_s"] == sim_time(page)
    page.check("#clutch-manual")
    page.click("#gear-buttons [data-gear=D]")
    refused = re.compile(r"^gear D needs clutch auto")
    expect(page.locator("#drive-message")).to_have_text(refused, timeout=10000)
    page.wait_for_function("window.cockpit.traces.live.markers.some(m => m.kind === 'param')", timeout=10000)
    screenshot(page, tmp_path, "refused")


def test_a_map_is_edited_in_the_tuning_tab_and_a_refused_table_keeps_its_edits(bench, cockpits):
    page = cockpits.open()
    start_by_hand(page, mode="paused")
    page.click("#tabbutton-tuning")
    page.select_option("#table-select", "fmr_pedal_map_nm")
    cells = page.locator("#table-grid table[data-table=fmr_pedal_map_nm] tbody tr")
    page.wait_for_selector("#table-grid input:not([disabled])")
    pedal_map = table(bench, "fmr_pedal_map_nm")
    assert cells.count() == len(pedal_map["axes"][0]["points"])
    last = cells.nth(cells.count() - 1).locator("input").nth(2)  # full pedal at the third speed
    last.fill(str(pedal_map["values"][-1][2] + 50.0))
    page.click("#table-apply")
    expect(page.locator("#table-message")).to_have_text(re.compile(r"^fmr_pedal_map_nm set at "))
    after = table(bench, "fmr_pedal_map_nm")
    assert after["values"][-1][2] == pedal_map["values"][-1][2] + 50.0
    assert after["values"][:-1] == pedal_map["values"][:-1]
    cells.nth(0).locator("input").nth(0).fill("9000")  # above the table's 5000 Nm
    page.press("#table-grid tbody tr >> nth=0 >> input >> nth=0", "Enter")
    expect(page.locator("#table-message")).to_have_text(re.compile(r"fmr_pedal_map_nm.*5000"))
    assert cells.nth(0).locator("input").nth(0).input_value() == "9000"  # the edit is kept to mend
    assert table(bench, "fmr_pedal_map_nm")["values"] == after["values"]
    page.click("#table-revert")  # the server's values back in the grid
    expect(cells.nth(0).locator("input").nth(0)).to_have_value(str(after["values"][0][0]).removesuffix(".0"))
    assert not page.errors


@pytest.mark.parametrize("viewport", [None, TABLET], ids=["1280x800", "1024x768"])
def test_the_layout_fits_every_control_is_labelled_and_hidden_panels_stay_hidden(cockpits, tmp_path,
                                                                                 viewport):
    page = cockpits.open(**({"viewport": viewport} if viewport else {}))
    start_by_hand(page, mode="paused")
    width = page.evaluate("innerWidth")
    assert page.evaluate("document.documentElement.scrollWidth") <= width
    panels = ("#panel-drive", "#panel-instruments", "#panel-traces", "#panel-tabs")
    boxes = {p: page.locator(p).bounding_box() for p in panels}
    for name, b in boxes.items():
        assert b["x"] >= 0 and b["x"] + b["width"] <= width + 1, name
        assert page.eval_on_selector(name, "e => e.scrollWidth <= e.clientWidth"), f"{name} too wide"
    for i, a in enumerate(panels):
        for other in panels[i + 1:]:
            p, q = boxes[a], boxes[other]
            apart = (p["x"] + p["width"] <= q["x"] + 1 or q["x"] + q["width"] <= p["x"] + 1 or
                     p["y"] + p["height"] <= q["y"] + 1 or q["y"] + q["height"] <= p["y"] + 1)
            assert apart, f"{a} overlaps {other}"
    unlabelled = page.evaluate("""() => [...document.querySelectorAll('input, select, button')]
        .filter(e => e.offsetParent !== null)
        .filter(e => !(e.labels && e.labels.length) && !e.getAttribute('aria-label') && !e.textContent.trim())
        .map(e => e.id || e.outerHTML.slice(0, 60))""")
    assert unlabelled == []
    page.evaluate("scrollTo(0, 0)")
    screenshot(page, tmp_path, f"layout-{width}")
    page.click(".panels-menu summary")
    page.uncheck("#show-traces")
    page.uncheck("#show-can")
    assert page.locator("#panel-traces").is_hidden()
    page.reload()
    page.wait_for_selector("#link-status[data-state=open]")
    assert page.locator("#panel-traces").is_hidden() and page.locator("#tabbutton-can").count() == 0
    page.click(".panels-menu summary")
    page.check("#show-traces")
    page.check("#show-can")
    assert page.locator("#panel-traces").is_visible()
    page.locator("#tabbutton-driver").focus()
    page.keyboard.press("ArrowRight")
    assert page.evaluate("document.activeElement.id") == "tabbutton-faults"
    assert page.locator("#tab-faults").is_visible()
