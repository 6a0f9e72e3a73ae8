"""The live Rerun stream, saved with `--rerun save:DIR` and read back with the rerun package: the run under
/sim and its live reference under /reference on the same timeline, the same instants, the errors between
them, the events as text and the blueprint; a fault switched by a command reaches the reference too."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from server.service.session import Session
from server.viz import blueprint as bp
from server.viz.run_recording import RerunTarget
from server.viz.stream import RerunStream
from tests.conftest import ready

pytestmark = pytest.mark.slow


def scalar_series(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """`/<run>/<signal>` -> (time_ns, values) of every temporal scalar series of an .rrd, in time order: each
    series of a view's entity `/<run>/<view>` by the name its static style gives it (`<run> <signal>`), as
    the viewer's legend shows it."""
    chunks = list(RrdReader(path).stream())
    names: dict[str, list[str]] = {}
    for chunk in chunks:
        batch = chunk.to_record_batch()
        for column in ("SeriesLines:names", "SeriesPoints:names"):
            if chunk.is_static and column in batch.schema.names:
                names[chunk.entity_path] = batch.column(column).to_pylist()[-1]
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for chunk in chunks:
        batch = chunk.to_record_batch()
        temporal = not chunk.is_static and "time" in chunk.timeline_names
        if not temporal or "Scalars:scalars" not in batch.schema.names:
            continue
        times = batch.column("time").cast(pa.int64()).to_numpy()
        values = np.array(batch.column("Scalars:scalars").to_pylist(), dtype=np.float64)
        values = values.reshape(times.size, -1)
        labels = names.get(chunk.entity_path, [])
        run = chunk.entity_path.rsplit("/", 1)[0]
        for k in range(values.shape[1]):
            key = f"{run}/{labels[k].split(' ', 1)[-1]}" if k < len(labels) else chunk.entity_path
            parts.setdefault(key, []).append((times, values[:, k]))
    series = {}
    for key, pieces in parts.items():
        times = np.concatenate([t for t, _ in pieces])
        values = np.concatenate([v for _, v in pieces])
        order = np.argsort(times, kind="stable")
        series[key] = (times[order], values[order])
    return series


def text_logs(path, entity: str) -> list[str]:
    texts = []
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == entity and "TextLog:text" in batch.schema.names:
            texts += [row[0] for row in batch.column("TextLog:text").to_pylist()]
    return texts


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    """A profile run stepped to 1.2 s with an injector switched off by a command at 0.6 s, stopped, and
    its recording closed once the live reference has caught up."""
    folder = tmp_path_factory.mktemp("rerun-save")
    stream = RerunStream(RerunTarget(save_dir=folder))
    session = Session(folder / "data", sinks=(stream,))
    session.start()
    try:
        ready(session)
        run_id = session.call("start", {"profile": "idle_injector_cutoff", "mode": "paused"})["run_id"]
        session.call("step", {"tasks": 60})
        session.call("fault_add", {"target": "cyl3", "kind": "injector_off"})
        session.call("step", {"tasks": 60})
        session.call("stop", {})
        assert stream.wait_idle(180), "the live reference did not finish within 3 min"
    finally:
        session.shutdown()
        stream.close()
    return folder / f"{run_id}.rrd"


def test_the_saved_run_holds_sim_and_reference_of_the_same_signals_on_the_same_instants(saved_run):
    series = scalar_series(saved_run)
    sim = {e.removeprefix("/sim/") for e in series if e.startswith("/sim/")} - {bp.CYCLE_MEAN_TORQUE}
    reference = {e.removeprefix("/reference/") for e in series if e.startswith("/reference/")}
    assert {"engine_speed_rpm", "vehicle_speed_kmh", "torque_demand_nm", "charge_air_pressure_bar",
            "injection_quantity_mg", "pulse_width_ms", "gear", "pedal"} <= sim
    assert reference - {bp.CYCLE_MEAN_TORQUE} == sim
    for name in ("engine_speed_rpm", "cyl3_pulse_width_ms", "crank_angle_deg"):
        sim_t, _ = series[f"/sim/{name}"]
        ref_t, _ = series[f"/reference/{name}"]
        assert sim_t.dtype == np.int64 and sim_t[-1] == 1_200_000_000  # integer ns, 10 ms rows to 1.2 s
        np.testing.assert_array_equal(np.intersect1d(sim_t, ref_t), ref_t)  # each reference instant a sim one
        assert ref_t.size == sim_t.size  # the reference caught up with the whole run
    cycle_t, cycle_mean = series[f"/reference/{bp.CYCLE_MEAN_TORQUE}"]
    assert cycle_t.size >= 3 and np.all(np.abs(cycle_mean) < 300.0)  # idle: small mean torques


def test_the_errors_are_sim_minus_reference_and_the_reference_switched_the_fault_too(saved_run):
    series = scalar_series(saved_run)
    t, error = series["/error/engine_speed_rpm"]
    _, sim = series["/sim/engine_speed_rpm"]
    _, reference = series["/reference/engine_speed_rpm"]
    np.testing.assert_allclose(error, sim - reference, rtol=0, atol=1e-9)
    assert np.max(np.abs(error)) < 0.05  # the compensated 500 us step: milli-rpm, not the ~10 rpm dip
    _, widths = series["/reference/cyl3_pulse_width_ms"]
    before = (t > 300_000_000) & (t < 600_000_000)  # injecting (the first PLD events come after the start)
    assert np.all(widths[before] > 0.0) and np.all(widths[t > 650_000_000] == 0.0)


def test_events_are_text_and_the_blueprint_goes_with_the_recording(saved_run):
    assert any(text.startswith("fault_on cyl3") for text in text_logs(saved_run, bp.EVENTS))
    assert any(text.startswith("command fault_add") for text in text_logs(saved_run, bp.EVENTS))
    reader = RrdReader(saved_run)
    (recording,) = reader.recordings()
    assert recording.application_id == "hilbench" and recording.recording_id == saved_run.stem
    names = []
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            names += [row[0] for row in batch.column("ViewBlueprint:display_name").to_pylist()]
    for _, title, _ in bp.view_groups(8):
        assert title in names and f"{title}: error against the reference" in names


def blueprint_time_ranges(path) -> dict[str, list]:
    """View name -> its visible time ranges ({timeline, range: {start, end}}) in an .rrd's blueprint."""
    reader = RrdReader(path)
    names, ranges = {}, {}
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            names[chunk.entity_path] = batch.column("ViewBlueprint:display_name").to_pylist()[-1][0]
        if "VisibleTimeRanges:ranges" in batch.schema.names:
            ranges[chunk.entity_path.removesuffix("/VisibleTimeRanges")] = \
                batch.column("VisibleTimeRanges:ranges").to_pylist()[-1]
    return {name: ranges.get(view, []) for view, name in names.items()}


def series_styles(path) -> dict[str, dict]:
    """Entity -> its static SeriesLines (names, colors, widths)."""
    styles: dict[str, dict] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if chunk.is_static and "SeriesLines:names" in batch.schema.names:
            styles[chunk.entity_path] = {key: batch.column(f"SeriesLines:{key}").to_pylist()[-1]
                                         for key in ("names", "colors", "widths")}
    return styles


def test_a_finished_run_opens_on_the_whole_run_and_a_live_one_follows_the_last_30_s(saved_run, tmp_path):
    whole = blueprint_time_ranges(saved_run)
    assert "engine speed" in whole and "events" in whole
    for _, title, _ in bp.view_groups(8):
        for name in (title, f"{title}: error against the reference"):
            assert whole[name] == [{"timeline": "time", "range": {"start": None, "end": None}}]
    live = tmp_path / "live.rrd"
    recording = rr.RecordingStream("hilbench", recording_id="live")
    recording.save(live, default_blueprint=bp.bench_blueprint(8, live=True))
    recording.disconnect()
    following = blueprint_time_ranges(live)
    assert following["engine speed"] == [{"timeline": "time", "range": {"start": -30_000_000_000, "end": 0}}]
    assert following["events"] == following["engine speed"]


def test_each_view_is_one_entity_per_run_and_the_reference_is_drawn_apart_alike_in_every_view(saved_run):
    styles = series_styles(saved_run)
    for view, _, _ in bp.view_groups(8):
        sim, reference = styles[f"/sim/{view}"], styles[f"/reference/{view}"]
        assert [n.removeprefix("sim ") for n in sim["names"]] == \
            [n.removeprefix("reference ") for n in reference["names"]]
        assert set(reference["widths"]) == {bp.RUN_STYLES[bp.REFERENCE].width}
        assert min(reference["widths"]) > max(sim["widths"])
        assert reference["colors"][0] != sim["colors"][0]
    assert len(styles["/sim/pulse_widths"]["names"]) == 9  # pulse_width_ms and each of 8 cylinders
    temporal = {chunk.entity_path for chunk in RrdReader(saved_run).stream()
                if not chunk.is_static and chunk.entity_path.startswith("/sim/")}
    assert temporal == {f"/sim/{view}" for view, _, _ in bp.view_groups(8)} | {"/sim/signals",
                                                                               "/sim/cycle_mean_torque"}


def test_events_are_markers_on_the_time_axis(saved_run):
    series = scalar_series(saved_run)
    t, rows = series["/markers/fault"]
    assert 600_000_000 <= t[0] <= 620_000_000 and set(rows) == {1.0}  # the injector switched off at 0.6 s
    assert "/markers/command" in series
