"""Write named traces to a Rerun .rrd file (rerun-sdk 0.41): one entity per signal, one timeline.

Times are integer nanoseconds, so traces from different runs line up sample for sample. Samples
go in columns (`send_columns`), each entity's series name is set once (static), and a blueprint
with one time-series view per origin is saved with the recording.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import Chunk

from server.errors import UserInputError

Trace = np.ndarray | tuple[np.ndarray, np.ndarray]


def seconds_to_ns(time_s: np.ndarray) -> np.ndarray:
    """Seconds as integer nanoseconds (rounded to the nearest), the unit of the timeline."""
    return np.rint(np.asarray(time_s, dtype=np.float64) * 1e9).astype(np.int64)


def rrd_output(path: str | os.PathLike[str], option: str = "--rrd") -> Path:
    """An .rrd file to write, in a directory that exists."""
    target = Path(path)
    if target.suffix.lower() != ".rrd":
        raise UserInputError(f"{option} must name an .rrd file, got {str(path)!r}")
    if not target.parent.is_dir():
        raise UserInputError(f"{option}: directory {target.parent} does not exist")
    return target


SCALAR_FIELD = {"rerun:kind": "data", "rerun:archetype": "rerun.archetypes.Scalars",
                "rerun:component": "Scalars:scalars", "rerun:component_type": "rerun.components.Scalar"}


def send_scalars(recording: rr.RecordingStream, time_ns: np.ndarray, series: Mapping[str, np.ndarray],
                 timeline: str = "time") -> None:
    """Several entities' scalar samples on the same instants (integer ns) in one Arrow batch, one chunk per
    entity: an entity's values are (n,) for one series or (n, k) for k series (one `Scalars` batch of k a
    row, as a view of several signals takes them), at a tenth of the Python work of `send_columns`."""
    times = pa.array(np.asarray(time_ns, dtype=np.int64), type=pa.duration("ns"))
    fields = [pa.field(timeline, times.type, metadata={"rerun:kind": "index", "rerun:index_name": timeline})]
    arrays = [times]
    for entity, values in series.items():
        samples = np.asarray(values, dtype=np.float64).reshape(len(times), -1)
        offsets = pa.array(np.arange(len(times) + 1, dtype=np.int32) * samples.shape[1])
        fields.append(pa.field(f"{entity}:Scalars:scalars", pa.list_(pa.float64()),
                               metadata={**SCALAR_FIELD, "rerun:entity_path": entity}))
        arrays.append(pa.ListArray.from_arrays(offsets, pa.array(samples.reshape(-1))))
    batch = pa.RecordBatch.from_arrays(arrays, schema=pa.schema(fields))
    rr.send_chunks(Chunk.from_record_batch(batch), recording=recording)


def _check_time_ns(time_ns: np.ndarray, entity: str) -> np.ndarray:
    times = np.asarray(time_ns)
    if times.ndim != 1 or not np.issubdtype(times.dtype, np.integer):
        raise UserInputError(
            f"time of {entity} must be a 1-D array of integer nanoseconds, got {times.dtype}"
        )
    return times.astype(np.int64)


def _common_origin(entities: Sequence[str]) -> str:
    parts = [entity.strip("/").split("/")[:-1] for entity in entities]
    common: list[str] = []
    for level in zip(*parts, strict=False):
        if any(name != level[0] for name in level):
            break
        common.append(level[0])
    return "/" + "/".join(common)


def _views(
    origins: Sequence[str], timeline: str, windows_ns: Mapping[str, tuple[int, int]]
) -> list[rrb.TimeSeriesView]:
    """One time-series view per origin, or per origin and time window."""
    if not windows_ns:
        return [rrb.TimeSeriesView(origin=origin, name=origin.strip("/") or "all") for origin in origins]
    views = []
    for window, (start_ns, end_ns) in windows_ns.items():
        if not start_ns < end_ns:
            raise UserInputError(f"window {window!r} must start before it ends, got {start_ns}..{end_ns} ns")
        visible = rrb.VisibleTimeRange(
            timeline,
            start=rrb.TimeRangeBoundary.absolute(nanos=int(start_ns)),
            end=rrb.TimeRangeBoundary.absolute(nanos=int(end_ns)),
        )
        views += [
            rrb.TimeSeriesView(
                origin=origin, name=f"{origin.strip('/') or 'all'} ({window})", time_ranges=visible
            )
            for origin in origins
        ]
    return views


def write_rrd(
    path: str | os.PathLike[str],
    time_ns: np.ndarray,
    signals: Mapping[str, Trace],
    *,
    application_id: str = "hilbench",
    recording_id: str | None = None,
    timeline: str = "time",
    view_origins: Sequence[str] | None = None,
    windows_ns: Mapping[str, tuple[int, int]] | None = None,
) -> Path:
    """Write each signal (entity path -> values on `time_ns`, or its own (time_ns, values)) to path.

    `view_origins` gives one time-series view per origin (default: one view on the entities'
    common parent); `windows_ns` (name -> (start, end) in ns) repeats each view per time window,
    e.g. the beginning and the end of a run side by side. Recordings with the same application_id
    and recording_id overlay in the viewer.
    """
    target = Path(path)
    if not target.parent.is_dir():
        raise UserInputError(f"rrd path: directory {target.parent} does not exist")
    if not signals:
        raise UserInputError("signals must name at least one trace")
    shared_time = _check_time_ns(time_ns, "the recording")
    traces: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for entity, trace in signals.items():
        times, values = trace if isinstance(trace, tuple) else (shared_time, trace)
        times = _check_time_ns(times, entity)
        samples = np.asarray(values, dtype=np.float64)
        if samples.shape != times.shape:
            raise UserInputError(f"{entity} has {samples.shape} samples for {times.shape} times")
        traces[entity] = (times, samples)
    origins = list(view_origins) if view_origins else [_common_origin(list(signals))]
    blueprint = rrb.Blueprint(rrb.Grid(*_views(origins, timeline, windows_ns or {})))
    recording = rr.RecordingStream(application_id, recording_id=recording_id)
    recording.save(target, default_blueprint=blueprint)
    for entity, (times, samples) in traces.items():
        recording.log(entity, rr.SeriesLines(names=entity.rsplit("/", 1)[-1]), static=True)
        send_scalars(recording, times, {entity: samples}, timeline)
    recording.flush()
    recording.disconnect()
    return target
