"""Two runs compared in the cockpit: the user picks run A and run B in the Runs panel and clicks Compare; the
figures show the engine-speed difference the API gives, and the traces draw run B's series and A minus B
beside run A's on the pair's axis, run B's events as markers where the server placed them; a snapshot
alignment of runs that are no branch shows the server's refusal."""

from __future__ import annotations

import httpx
import pytest
from cockpit_support import bench_fixture, cockpits_fixture, screenshot  # noqa: F401 (the fixtures bench, cockpits)

pytestmark = [pytest.mark.browser, pytest.mark.slow]
NO_RUN_B = "!window.cockpit.traces.plots.some((p) => p.series.some((s) => s.label.endsWith('(B)')))"


def two_runs(url: str) -> tuple[list[str], dict]:
    """Two 2 s runs driven through the API, pedal 0.2 then 0.6 in D and, in the second, cylinder 3's
    injector off at 1 s; the API's figures of the pair; the lease given back for the page."""
    with httpx.Client(base_url=url + "/api", timeout=30) as api:
        me = {"X-Client-Id": api.post("/clients", json={"label": "test"}).json()["client_id"]}
        runs = []
        for pedal in (0.2, 0.6):
            runs.append(api.post("/sim/start", json={"mode": "paused"}, headers=me).json()["run_id"])
            api.put("/controls", json={"gear": "D", "pedal": pedal}, headers=me)
            api.post("/sim/step", json={"tasks": 100}, headers=me)
            if runs[1:]:
                api.post("/faults", json={"target": "cyl3", "kind": "injector_off"}, headers=me)
            api.post("/sim/step", json={"tasks": 100}, headers=me)
            assert api.post("/sim/stop", headers=me).status_code == 200
        figures = api.post("/compare/runs", json={"run_a": runs[0], "run_b": runs[1]}, headers=me).json()
        api.post("/sim/release", headers=me)
        return runs, figures


def test_two_runs_picked_in_the_runs_panel_are_overlaid_with_their_figures(bench, cockpits, tmp_path):
    (a, b), figures = two_runs(bench.url)
    page = cockpits.open()
    page.click("#tabbutton-runs")
    page.click(f"button[aria-label='compare run {a} as run A']")
    page.click(f"button[aria-label='compare run {b} as run B']")
    page.select_option("#pair-align", "snapshot")
    page.click("#pair-compare")
    refusal = page.locator("#pair-message")
    refusal.filter(has_text="to be a branch of run A").wait_for(timeout=10000)
    page.select_option("#pair-align", "start")
    page.click("#pair-compare")
    cell = page.locator("#pair-differences tr[data-signal=engine_speed_rpm] td.rms")
    cell.wait_for(timeout=15000)
    engine_speed = figures["differences"]["engine_speed_rpm"]
    assert engine_speed["rms"] > 10
    assert float(cell.text_content()) == pytest.approx(engine_speed["rms"], rel=1e-3)
    drawn = page.evaluate("""() => {
        const plot = window.cockpit.traces.plots.find((p) => p.signals.includes('engine_speed_rpm'));
        const at = (label) => plot.series.findIndex((s) => s.label === label);
        const values = (i) => Array.from(plot.data[i]).filter((v) => v != null);
        return { a: values(at('engine_speed_rpm')), b: values(at('engine_speed_rpm (B)')),
                 difference: values(at('engine_speed_rpm (A−B)')),
                 dash: plot.series[at('engine_speed_rpm (B)')].dash, t: Array.from(plot.data[0]) };
    }""")
    assert max(map(abs, drawn["difference"])) == pytest.approx(engine_speed["max"])
    assert len(drawn["a"]) == len(drawn["b"]) > 150 and drawn["dash"]  # run B dashed beside run A
    assert max(drawn["b"]) - max(drawn["a"]) > 100  # B's pedal was three times A's
    assert drawn["t"][0] == 0.0 and drawn["t"][-1] == pytest.approx(2.0, abs=0.02)
    assert page.text_content("#banner").startswith(f"Comparison: instruments show run A ({a})")
    fault_b = next(e["b_s"] for e in figures["events"] if e["kind"] == "fault_on")
    markers_b = page.evaluate("window.cockpit.traces.view.markers.filter((m) => m.run === 'b')")
    assert fault_b == pytest.approx(1.0, abs=0.011)
    assert {"kind": "fault_on", "name": "cyl3", "time_s": fault_b, "run": "b"} in markers_b
    screenshot(page, tmp_path, "compare")
    page.click("#replay-close")
    page.wait_for_function(NO_RUN_B, timeout=5000)
    assert page.is_hidden("#pair-figures") and not page.errors
