"""Rerun file writer: what is written reads back as the same entities, nanosecond times and values."""

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from server.errors import UserInputError
from server.viz.rerun_file import seconds_to_ns, write_rrd


def read_series(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every temporal scalar series in the file: entity -> (time_ns, values)."""
    series: dict[str, tuple[list, list]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static or "time" not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        times = batch.column("time").cast(pa.int64()).to_numpy()
        values = np.array([row[0] for row in batch.column("Scalars:scalars").to_pylist()])
        old_times, old_values = series.setdefault(chunk.entity_path, ([], []))
        old_times.extend(times)
        old_values.extend(values)
    return {entity: (np.array(t), np.array(v)) for entity, (t, v) in series.items()}


def test_signals_read_back_with_their_times_and_values(tmp_path):
    time_ns = np.arange(1000, dtype=np.int64) * 500_000
    fine_ns = np.arange(3, dtype=np.int64) * 333
    signals = {
        "/demo/test/ramp": np.linspace(0.0, 1.0, 1000),
        "/demo/test/sine": np.sin(np.arange(1000) * 0.01),
        "/demo/test/own_time": (fine_ns, np.array([1.0, -2.0, 3.5])),
    }
    path = write_rrd(tmp_path / "run.rrd", time_ns, signals, recording_id="run-1")
    reader = RrdReader(path)
    (recording,) = reader.recordings()
    assert recording.application_id == "hilbench"
    assert recording.recording_id == "run-1"
    assert len(reader.blueprints()) == 1
    series = read_series(path)
    assert set(series) == set(signals)
    for entity in ("/demo/test/ramp", "/demo/test/sine"):
        times, values = series[entity]
        order = np.argsort(times, kind="stable")
        np.testing.assert_array_equal(times[order], time_ns)
        np.testing.assert_array_equal(values[order], signals[entity])
    np.testing.assert_array_equal(series["/demo/test/own_time"][0], fine_ns)


def test_series_names_are_static_once_per_entity(tmp_path):
    path = write_rrd(tmp_path / "names.rrd", np.arange(3), {"/a/x": np.zeros(3), "/a/y": np.ones(3)})
    names = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if chunk.is_static and "SeriesLines:names" in batch.schema.names:
            names[chunk.entity_path] = batch.column("SeriesLines:names").to_pylist()[0]
    assert names == {"/a/x": ["x"], "/a/y": ["y"]}


def blueprint_column(path, column: str) -> list:
    """Every value of one blueprint component column (e.g. the views' origins), sorted."""
    reader = RrdReader(path)
    values = []
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        if column in batch.schema.names:
            values += [row[0] for row in batch.column(column).to_pylist()]
    return sorted(values)


def view_origins(path) -> list[str]:
    return blueprint_column(path, "ViewBlueprint:space_origin")


def test_blueprint_views_the_common_parent_or_the_given_origins(tmp_path):
    signals = {"/demo/q/x": np.zeros(3), "/demo/q/y": np.zeros(3)}
    assert view_origins(write_rrd(tmp_path / "a.rrd", np.arange(3), signals)) == ["/demo/q"]
    given = write_rrd(tmp_path / "b.rrd", np.arange(3), signals, view_origins=["/demo/q/x", "/demo/q/y"])
    assert view_origins(given) == ["/demo/q/x", "/demo/q/y"]


def test_time_windows_repeat_each_view(tmp_path):
    signals = {"/demo/q/x": np.zeros(3)}
    path = write_rrd(
        tmp_path / "w.rrd", np.arange(3), signals, windows_ns={"beginning": (0, 1), "end": (1, 2)}
    )
    assert view_origins(path) == ["/demo/q", "/demo/q"]
    assert blueprint_column(path, "ViewBlueprint:display_name") == ["demo/q (beginning)", "demo/q (end)"]
    with pytest.raises(UserInputError, match="window 'end' must start before it ends"):
        write_rrd(tmp_path / "bad.rrd", np.arange(3), signals, windows_ns={"end": (2, 2)})


def test_seconds_become_integer_nanoseconds():
    ns = seconds_to_ns(np.arange(4) * 0.01)
    assert ns.dtype == np.int64
    assert ns.tolist() == [0, 10_000_000, 20_000_000, 30_000_000]


def test_bad_input_is_named(tmp_path):
    with pytest.raises(UserInputError, match="integer nanoseconds"):
        write_rrd(tmp_path / "x.rrd", np.arange(3) * 0.1, {"/a": np.zeros(3)})
    with pytest.raises(UserInputError, match="/a has"):
        write_rrd(tmp_path / "x.rrd", np.arange(3), {"/a": np.zeros(4)})
    with pytest.raises(UserInputError, match="does not exist"):
        write_rrd(tmp_path / "missing" / "x.rrd", np.arange(3), {"/a": np.zeros(3)})
    with pytest.raises(UserInputError, match="at least one"):
        write_rrd(tmp_path / "x.rrd", np.arange(3), {})
    assert not (tmp_path / "x.rrd").exists()
