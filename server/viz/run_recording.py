"""One run's Rerun recording: its signals, its events, its reference's traces and errors, its figures.

The recording id is the run id and the application id `hilbench`, so everything logged for a run (by
the live stream, its reference, a compare window later, a recording opened again) lands in the same
recording of a viewer. The blueprint goes with it at connect (or save) time, live or for a finished run;
series are named, coloured and sized once, static. All samples sit on the `time` timeline in integer
nanoseconds, sent in columns, one entity per view (see blueprint.py). A live recording sends a viewer
the min-max envelope of every LIVE_BUCKET_S (decimate.py) instead of every row.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from server.service.frames import Event
from server.service.window import WindowChunk
from server.viz import blueprint as bp
from server.viz.decimate import envelope
from server.viz.rerun_file import seconds_to_ns, send_scalars

APPLICATION_ID = "hilbench"
TIMELINE = bp.TIMELINE
WARNING_EVENTS = ("fault_on", "dtc_set", "lease")
LIVE_BUCKET_S = 0.1  # 20 samples a second a series: a 30 s plot's pixels, with each bucket's extremes


@dataclass(frozen=True)
class RerunTarget:
    """Where recordings go: a Rerun gRPC server (a viewer's, or the one beside the service), or one .rrd
    file per recording in a folder."""

    grpc_url: str | None = None
    save_dir: Path | None = None

    def describe(self) -> str:
        return f"{self.save_dir}/RUN_ID.rrd" if self.save_dir is not None else str(self.grpc_url)


def cylinders_of(names: Sequence[str]) -> int:
    return sum(1 for name in names if name.startswith("cyl") and name.endswith("_pulse_width_ms"))


class RunRecording:
    """See the module docstring; `names` are the run's columns (time first); `live` for a run still going
    (the live blueprint, decimated traces)."""

    def __init__(self, run_id: str, names: Sequence[str], target: RerunTarget, file_name: str | None = None,
                 live: bool = False) -> None:
        self.run_id = run_id
        self.names = tuple(names)
        self.live = live
        self.cylinders = cylinders_of(self.names)
        self.compared = [n for n in bp.compared_signals(self.cylinders) if n in self.names]
        self.recording = rr.RecordingStream(APPLICATION_ID, recording_id=run_id)
        blueprint = bp.bench_blueprint(self.cylinders, live)
        if target.save_dir is not None:
            self.path: Path | None = target.save_dir / (file_name or f"{run_id}.rrd")
            self.recording.save(self.path, default_blueprint=blueprint)
        else:
            self.path = None
            self.recording.connect_grpc(target.grpc_url, default_blueprint=blueprint)
        self._view_of = {signal: view for view, _, signals in bp.view_groups(self.cylinders)
                         for signal in signals}
        self._view_of[bp.CYCLE_MEAN_TORQUE] = bp.CYCLE_MEAN_VIEW
        self._series: dict[tuple[str, str], tuple[str, ...]] = {}  # (run, view) -> its signals, in order
        for path, style in bp.marker_styles():
            self.recording.log(path, style, static=True)

    def _entities(self, run: str, signals: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The signals as one (n, k) block per view entity; an entity's series (named and styled once, at
        its first samples) stay the signals it first had, in the run's column order."""
        grouped: dict[str, list[str]] = {}
        for name in signals:
            grouped.setdefault(self._view_of.get(name, bp.OTHER_SIGNALS), []).append(name)
        blocks = {}
        for view, names in grouped.items():
            key = (run, view)
            if key not in self._series:
                order = {name: k for k, name in enumerate(self.names)}
                self._series[key] = tuple(sorted(names, key=lambda n: order.get(n, len(order))))
                self.recording.log(bp.entity(run, view), bp.series_style(run, self._series[key]), static=True)
            blocks[bp.entity(run, view)] = np.column_stack([signals[name] for name in self._series[key]])
        return blocks

    def send(self, run: str, time_ns: np.ndarray, signals: dict[str, np.ndarray]) -> None:
        """Signals of a run (sim, reference, error, ...) on the same instants, one chunk per view."""
        if not time_ns.size:
            return
        blocks = self._entities(run, signals)
        if not self.live:
            send_scalars(self.recording, time_ns, blocks)
            return
        bucket_ns = int(LIVE_BUCKET_S * 1e9)
        for path, block in blocks.items():  # each its own envelope: its extremes, its instants
            times, values = envelope(time_ns, block, bucket_ns)
            send_scalars(self.recording, times, {path: values})

    # --- the run ---------------------------------------------------------------------------------------
    def rows(self, rows: np.ndarray, run: str = bp.SIM) -> None:
        """Rows (time first, the run's columns) under /<run>/, one batch per view."""
        signals = {name: rows[:, k] for k, name in enumerate(self.names[1:], start=1)}
        self.send(run, seconds_to_ns(rows[:, 0]), signals)
        self.recording.flush(timeout_sec=0.0)

    def event(self, event: Event) -> None:
        """An event as a line of the event log and a marker on its row of the events strip."""
        text = f"{event.kind} {event.name}: {event.detail}" if event.detail else f"{event.kind} {event.name}"
        level = "WARN" if event.kind in WARNING_EVENTS else "INFO"
        self.text_at(event.time_s, bp.EVENTS, rr.TextLog(text, level=level))
        row, category = bp.marker_category(event.kind)
        self.recording.log(f"{bp.MARKERS}/{category}", rr.Scalars(float(row)))

    def text_at(self, time_s: float, path: str, archetype) -> None:
        """Log one archetype at a simulated instant of the time timeline."""
        time_ns = int(seconds_to_ns(np.array([time_s]))[0])
        self.recording.set_time(TIMELINE, duration=np.timedelta64(time_ns, "ns"))
        self.recording.log(path, archetype)

    # --- a window's twin and reference -----------------------------------------------------------------
    def window_chunk(self, chunk: WindowChunk, compare: bool) -> None:
        """A reference process's chunk (or several joined): the reference's rows, the errors of the twin
        (the run itself) against it on the same instants, the cycle-mean torques of the cycles completed."""
        reference, error, sim = ((bp.COMPARE_REFERENCE, bp.COMPARE_ERROR, bp.COMPARE_SIM) if compare else
                                 (bp.REFERENCE, bp.ERROR, bp.SIM))
        self.rows(chunk.reference, reference)
        columns = {name: chunk.names.index(name) for name in self.compared if name in chunk.names}
        self.send(error, seconds_to_ns(chunk.reference[:, 0]),
                  {name: chunk.twin[:, k] - chunk.reference[:, k] for name, k in columns.items()})
        times, torque = seconds_to_ns(chunk.cycle_end_s), bp.CYCLE_MEAN_TORQUE
        self.send(reference, times, {torque: chunk.cycle_mean_reference_nm})
        self.send(sim, times, {torque: chunk.cycle_mean_twin_nm})
        self.send(error, times, {torque: chunk.cycle_mean_twin_nm - chunk.cycle_mean_reference_nm})

    def status(self, time_s: float, text: str, path: str = bp.REFERENCE_STATUS) -> None:
        self.text_at(time_s, path, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))

    def figures(self, figures: dict, compare: bool) -> None:
        """A window's figures as a markdown table, at the window's end."""
        path = bp.COMPARE_FIGURES if compare else bp.REFERENCE_FIGURES
        self.status(figures["end_s"], figures_markdown(figures), path)

    def close(self) -> None:
        self.recording.flush()
        self.recording.disconnect()


def figures_markdown(figures: dict) -> str:
    """`hilbench compare`'s figures of a window as a markdown table (RMS and max error per signal)."""
    lines = [f"**{figures['run_id']}**, {figures['start_s']:.2f} s to {figures['end_s']:.2f} s "
             f"(from {figures['from_s']:.2f} s), reference {figures['method']} rtol {figures['rtol']:g}, "
             f"{'compensated' if figures['compensation'] else 'uncompensated'} fixed step",
             "", "| error against the reference | rms | max | events |", "|---|---|---|---|"]
    for name, error in figures["errors"].items():
        events = f"{error['count']} / {error['reference_count']}" if "reference_count" in error else ""
        lines.append(f"| {name} | {error['rms']:.3e} | {error['max']:.3e} | {events} |")
    rtf = figures["real_time_factor"]
    lines += ["", f"reference {rtf['reference']:.3g}x real time, fixed step {rtf['fixed_step']:.3g}x; "
              f"{figures['message']}"]
    return "\n".join(lines)
