"""The Rerun viewer the cockpit embeds keeps up with a real-time run, read from the viewer's own state in a
real browser: `hilbench serve` (the Rerun stream with the live reference, the viser scene), the cockpit's
Rerun tab, a profile run at rate 1 for over a minute (its page read once a second). At the end the
viewer's store holds engine speed up to within 3 s of the session's time (its own recording, saved from
the page), its time cursor follows the run, and its page kept drawing frames all along."""

from __future__ import annotations

import base64
import time

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from server.client import BenchClient
from server.viz.viewer_state import READ_IN_PAGE, decode_viewer_state
from tests.cockpit_support import bench_fixture, cockpits_fixture  # noqa: F401 (fixtures)

pytestmark = [pytest.mark.browser, pytest.mark.slow]
RUN_S = 62.0
WITHIN_S = 3.0
FRAMES_IN_1_S = """new Promise((done) => { let frames = 0; const count = () => { frames += 1;
    requestAnimationFrame(count); }; requestAnimationFrame(count); setTimeout(() => done(frames), 1000); })"""
SAVED_RECORDING = """(() => { const bytes = window._handle.save_recording(); let text = "";
    for (let i = 0; i < bytes.length; i += 32768) {
      text += String.fromCharCode.apply(null, bytes.subarray(i, i + 32768));
    }
    return btoa(text); })()"""


def engine_speed_in(path) -> tuple[np.ndarray, np.ndarray]:
    """(time_ns, rpm) of /sim/engine_speed in an .rrd, in time order."""
    times, values = [], []
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/sim/engine_speed" and not chunk.is_static and "time" in batch.schema.names:
            times.append(batch.column("time").cast(pa.int64()).to_numpy())
            values.append(np.array([row[0] for row in batch.column("Scalars:scalars").to_pylist()]))
    order = np.argsort(np.concatenate(times))
    return np.concatenate(times)[order], np.concatenate(values)[order]


def test_the_embedded_viewer_shows_the_newest_engine_speed_and_keeps_drawing(cockpits, bench, tmp_path):
    page = cockpits.open()
    page.click("#tabbutton-rerun")
    page.wait_for_selector("#rerun-frame[src]", timeout=30_000)
    viewer = page.query_selector("#rerun-frame").content_frame()
    viewer.wait_for_function("window._handle !== undefined", timeout=180_000)
    with BenchClient(bench.url) as client:
        run_id = client.start(profile="cruise_control_gradient", mode="realtime").run_id  # 180 s long
        frames, cursors = [], []
        deadline = time.monotonic() + 2 * RUN_S  # a page that answers too rarely to be read fails, not hangs
        while (state := client.state()).time_s < RUN_S:
            assert state.run_id == run_id and state.status == "running", state.status
            assert time.monotonic() < deadline, f"the viewer's page answered {len(frames)} times in " \
                f"{2 * RUN_S:.0f} s (frames a second: {frames}): it does not keep up"
            frames.append(viewer.evaluate(FRAMES_IN_1_S))
            shown = decode_viewer_state(viewer.evaluate(READ_IN_PAGE))
            if shown.active_recording == run_id:
                cursors.append(shown.active.cursor[1])
            time.sleep(1.0)
        session_s = client.state().time_s
        saved = tmp_path / "viewer.rrd"
        saved.write_bytes(base64.b64decode(viewer.evaluate(SAVED_RECORDING)))
        shown = decode_viewer_state(viewer.evaluate(READ_IN_PAGE))
        client.stop()
    page.screenshot(path=str(tmp_path / "rerun-tab.png"))
    print(f"screenshot: {tmp_path / 'rerun-tab.png'}; frames a second {frames}")
    assert shown.active_recording == run_id  # the viewer switched to the live run by itself
    times, rpm = engine_speed_in(saved)
    newest_s = times[-1] / 1e9
    print(f"the viewer's newest engine speed at {newest_s:.2f} s, the session at {session_s:.2f} s")
    assert session_s - newest_s <= WITHIN_S, \
        f"the viewer's engine speed ends at {newest_s:.2f} s, the run is at {session_s:.2f} s"
    last_second = times >= times[-1] - 1_000_000_000
    assert last_second.sum() >= 10 and np.all((rpm[last_second] > 500) & (rpm[last_second] < 2500))
    assert len(cursors) >= 10 and np.all(np.diff(cursors[-10:]) > 0)  # the time cursor followed the run
    assert min(frames[-20:]) >= 1, frames  # never a second without a frame
    assert not page.errors, page.errors
