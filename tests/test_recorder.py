"""Recordings written while the run goes: streamed CSV/MDF4, the crash-safe spool, streamed profile runs."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from server.errors import UserInputError
from server.sim.scenarios.profiles import load_drive_profile, run_drive_profile
from server.sim.scenarios.recorder import RecordingStream, RowSpool, finish_spool, spool_rows
from server.sim.scenarios.recording import RecordedEvent, read_recording

NAMES = ("time_s", "engine_speed_rpm", "gear")


def chunk(k: int) -> np.ndarray:
    t = np.arange(k * 100, (k + 1) * 100) * 0.01
    return np.column_stack([t, 600.0 + t, np.full_like(t, 3.0)])


@pytest.mark.parametrize("suffix", [".mf4", ".csv"])
def test_a_stream_written_in_chunks_reads_back_whole_with_units_and_events(tmp_path, suffix):
    stream = RecordingStream(tmp_path / f"run{suffix}", NAMES, comments={"engine_speed_rpm": "crankshaft"})
    for k in range(3):
        stream.write(chunk(k))
    stream.add_events([RecordedEvent(0.5, "fault_on", "cyl3", "injector_off 0")])
    stream.close()
    recording = read_recording(tmp_path / f"run{suffix}")
    assert np.array_equal(recording.time_s, np.concatenate([chunk(k)[:, 0] for k in range(3)]))
    assert recording.units == {"engine_speed_rpm": "rpm", "gear": ""}
    assert recording.events == (RecordedEvent(0.5, "fault_on", "cyl3", "injector_off 0"),)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_mdf4_events_are_ev_blocks_that_viewers_show_as_markers(tmp_path):
    from asammdf import MDF

    stream = RecordingStream(tmp_path / "run.mf4", NAMES, comments={"engine_speed_rpm": "crankshaft"})
    stream.write(chunk(0))
    stream.add_events([RecordedEvent(0.25, "command", "controls", "pedal 0.5")])
    stream.close()
    with MDF(tmp_path / "run.mf4") as mdf:
        assert [(e.name, e.comment, e.value) for e in mdf.events] == [("command controls", "pedal 0.5", 0.25)]
        assert mdf.get("engine_speed_rpm").comment == "crankshaft"


def test_time_must_go_on_increasing_across_chunks(tmp_path):
    stream = RecordingStream(tmp_path / "run.csv", NAMES)
    stream.write(chunk(1))
    with pytest.raises(UserInputError, match="time_s must increase strictly"):
        stream.write(chunk(0))
    stream.abort()
    assert not list(tmp_path.iterdir())


def test_a_spool_left_by_a_killed_process_is_finished_up_to_its_last_flush(tmp_path):
    """A child appends two flushed seconds and a half-written row, then is killed with SIGKILL."""
    folder = tmp_path / "spool"
    script = textwrap.dedent(f"""
        import os, signal, numpy as np
        from pathlib import Path
        from server.sim.scenarios.recorder import RowSpool
        from server.sim.scenarios.recording import RecordedEvent
        spool = RowSpool(Path({str(folder)!r}), {NAMES!r})
        for k in range(2):
            t = np.arange(k * 100, (k + 1) * 100) * 0.01
            spool.append(np.column_stack([t, 600 + t, np.full_like(t, 3.0)]))
        spool.add_events([RecordedEvent(1.5, "command", "controls", "pedal 0.2")])
        spool.flush()
        spool._rows.write(b"\\0" * 12)  # a torn row
        spool._rows.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    child = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert child.returncode == -9, child.stderr
    assert spool_rows(folder).shape == (200, 3)
    recording = read_recording(finish_spool(folder, tmp_path / "run.mf4"))
    assert recording.time_s[-1] == pytest.approx(1.99)
    assert recording.events[0].detail == "pedal 0.2"
    assert not folder.exists()


def test_an_empty_spool_is_refused(tmp_path):
    spool = RowSpool(tmp_path / "spool", NAMES)
    spool.close()
    with pytest.raises(UserInputError, match="holds no rows"):
        finish_spool(tmp_path / "spool", tmp_path / "run.mf4")


def test_a_streamed_profile_run_equals_the_kept_run_bit_for_bit(tmp_path):
    profile = load_drive_profile("idle_injector_cutoff")
    kept = run_drive_profile(profile, duration_s=3.0, out=str(tmp_path / "kept.csv"))
    streamed = run_drive_profile(profile, duration_s=3.0, keep_rows=False, out=str(tmp_path / "streamed.csv"))
    assert (tmp_path / "kept.csv").read_bytes() == (tmp_path / "streamed.csv").read_bytes()
    assert streamed.result.data.shape[0] == 1
    assert np.array_equal(streamed.result.data[0], kept.result.data[-1])
    assert streamed.expectations == kept.expectations
    assert os.path.getsize(tmp_path / "kept.csv.json") == os.path.getsize(tmp_path / "streamed.csv.json")
