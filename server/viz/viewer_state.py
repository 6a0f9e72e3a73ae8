"""What a Rerun web viewer shows, from its own state: the page's `window._handle.viewer_state()` (rerun
0.41's web viewer) returns a `GetViewerStateResponse` (rerun's `viewer.proto`): the active recording and,
for every open recording, each timeline's time range (the data the viewer has taken in) and the time
cursor. For the browser test and the viewer-latency benchmark; field numbers from that file."""

from __future__ import annotations

from dataclasses import dataclass, field

from server.viz.grpc_probe import field_list, fields

READ_IN_PAGE = "Array.from(window._handle.viewer_state())"  # the bytes, as a page.evaluate() returns them


def _signed(value: int) -> int:
    return value - (1 << 64) if value >= 1 << 63 else value


@dataclass(frozen=True)
class ViewedRecording:
    recording_id: str
    time_ranges: dict[str, tuple[int, int]] = field(default_factory=dict)  # timeline -> (first, last)
    cursor: tuple[str, int | None] | None = None  # (timeline, time) of the time cursor


@dataclass(frozen=True)
class ViewerState:
    url: str
    active_recording: str | None
    recordings: dict[str, ViewedRecording]

    @property
    def active(self) -> ViewedRecording | None:
        return self.recordings.get(self.active_recording) if self.active_recording else None


def _recording_id(store_id: bytes) -> str:
    """0.41 names a store as text, `Recording:<application id>:<recording id>`."""
    return store_id.decode(errors="replace").rsplit(":", 1)[-1]


def _timeline_name(timeline: bytes) -> str:
    value = fields(timeline).get(1, b"")
    return value.decode() if isinstance(value, bytes) else ""


def decode_viewer_state(data: bytes | list[int]) -> ViewerState:
    """A GetViewerStateResponse: url 1, active store 2, recordings 3 (ViewerRecording: store 1,
    timelines 2 (ViewerTimeline: timeline 1, time_type 2, time_range 3 (start 1, end 2)), current_time 3
    (TimeCursor: timeline 1, time_type 2, time 3 (TimelineTime: time 1)))."""
    message = fields(bytes(data))
    recordings = {}
    for number, value in field_list(bytes(data)):
        if number != 3:
            continue
        parts = field_list(value)
        recording_id = next((_recording_id(v) for n, v in parts if n == 1), "")
        ranges = {}
        cursor = None
        for n, v in parts:
            if n == 2:
                timeline = fields(v)
                if 3 in timeline:
                    bounds = fields(timeline[3])
                    ranges[_timeline_name(timeline.get(1, b""))] = (_signed(bounds.get(1, 0)),
                                                                    _signed(bounds.get(2, 0)))
            elif n == 3:
                at = fields(v)
                time = _signed(fields(at[3]).get(1, 0)) if 3 in at else None
                cursor = (_timeline_name(at.get(1, b"")), time)
        recordings[recording_id] = ViewedRecording(recording_id, ranges, cursor)
    url = message.get(1, b"")
    active = message.get(2)
    return ViewerState(url.decode() if isinstance(url, bytes) else "",
                       _recording_id(active) if isinstance(active, bytes) else None, recordings)
