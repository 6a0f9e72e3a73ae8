"""Two recorded runs side by side (`hilbench rerun RUN_A RUN_B`, `POST /api/compare/runs`) on one time axis,
aligned at their starts (each run's time from its first row), at a snapshot (a run and its branch: the
parent's time from the snapshot, the branch's from its start, which is the snapshot) or by distance driven
(cycle runs: run B's rows placed where run A drove the same distance); the differences of every signal both
have (RMS and max, as `hilbench compare` gives them) and the times of their events matched by kind, name and
occurrence; into Rerun, run A as `/sim`, run B as `/other`, A minus B as `/difference`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from server.errors import UserInputError
from server.json_values import json_safe
from server.sim.error_metrics import rms_max
from server.sim.scenarios.recording import RecordedEvent, Recording
from server.viz import blueprint as bp
from server.viz.rerun_file import seconds_to_ns
from server.viz.run_recording import RunRecording

ALIGNMENTS = ("start", "snapshot", "distance")
DISTANCE = "distance_m"
SERIES_POINTS = 20_000  # rows of a run the cockpit's traces get at most: more than a plot's pixels


@dataclass(frozen=True)
class Alignment:
    """How two runs share one time axis: each run's rows on it (ns from A's origin), the rows of A where
    both have a value, and run B's value of a signal at those rows."""

    how: str
    times_a_ns: np.ndarray
    rows_b_shown: np.ndarray  # run B's rows on the axis (by distance: those within the distance A drove)
    times_b_ns: np.ndarray
    rows_a: np.ndarray
    b_at_rows: Callable[[np.ndarray], np.ndarray]
    origin_a_s: float
    origin_b_s: float
    b_time_on_a: Callable[[float], float]  # an instant of B (its own time) on the pair's axis, in s

    def series(self, a: Recording, b: Recording, names: list[str]) -> dict:
        """Each run's rows of `names` (those it has) on the pair's axis, times in s, and A minus B where
        both have a value: what the cockpit's traces overlay, so the alignment stays here rather than
        again in the browser."""
        both = [n for n in names if n in a.signals and n in b.signals]
        difference = self.differences(a, b, both)
        common_ns = self.times_a_ns[self.rows_a]
        return {"a": _on_axis(a.signals, names, self.times_a_ns, np.arange(self.times_a_ns.size)),
                "b": _on_axis(b.signals, names, self.times_b_ns, self.rows_b_shown),
                "difference": _on_axis(difference, both, common_ns, np.arange(common_ns.size))}

    def differences(self, a: Recording, b: Recording, names: list[str]) -> dict[str, np.ndarray]:
        """A minus B of `names` at A's rows where both have a value (`rows_a`)."""
        return {n: a.signals[n][self.rows_a] - self.b_at_rows(b.signals[n]) for n in names}


def _on_axis(signals: dict[str, np.ndarray], names: list[str], times_ns: np.ndarray,
             rows: np.ndarray) -> dict:
    """`names` of `signals` (those there are) at `rows`, whose times are `times_ns`, as JSON in s; every k-th
    row where there are more than SERIES_POINTS (a 30 min run at 100 Hz would be tens of MB otherwise)."""
    every = slice(None, None, max(1, -(-rows.size // SERIES_POINTS)))
    rows, times_ns = rows[every], times_ns[every]
    values = {n: json_safe(signals[n][rows].tolist()) for n in names if n in signals}
    return {"time_s": (times_ns / 1e9).tolist(), "values": values}


def pair_recording_id(a_id: str, b_id: str, how: str) -> str:
    """The pair's Rerun recording: one per pair and alignment, so the viewer keeps each one asked for."""
    return f"{a_id}-vs-{b_id}" + ("" if how == "start" else f"-by-{how}")


def _first_reach(distance_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the distances a run reached, strictly increasing; the row where it first reached each)."""
    return np.unique(np.maximum.accumulate(distance_m), return_index=True)


def align(a: Recording, b: Recording, how: str = "start", snapshot_a_s: float | None = None) -> Alignment:
    """The pair's alignment (see the module docstring); `snapshot_a_s`: with "snapshot", the snapshot's
    instant in run A's time (run B is its branch and starts there)."""
    if how not in ALIGNMENTS:
        raise UserInputError(f"align must be one of {', '.join(ALIGNMENTS)}, got {how!r}")
    if how == "distance":
        return _by_distance(a, b)
    if how == "snapshot":
        if snapshot_a_s is None:
            raise UserInputError("align: snapshot needs the snapshot's instant in run A")
        origin_a = snapshot_a_s
    else:
        origin_a = float(a.time_s[0])
    origin_b = float(b.time_s[0])
    times_a, times_b = seconds_to_ns(a.time_s - origin_a), seconds_to_ns(b.time_s - origin_b)
    _, rows_a, rows_b = np.intersect1d(times_a, times_b, assume_unique=True, return_indices=True)
    return Alignment(how, times_a, np.arange(times_b.size), times_b, rows_a, lambda values: values[rows_b],
                     origin_a, origin_b, lambda t_s: t_s - origin_b)


def _by_distance(a: Recording, b: Recording) -> Alignment:
    for name, run in (("A", a), ("B", b)):
        if DISTANCE not in run.signals:
            raise UserInputError(f"align: distance needs {DISTANCE} in both recordings; run {name} has none")
    reached_a, first_a = _first_reach(a.signals[DISTANCE])
    reached_b, first_b = _first_reach(b.signals[DISTANCE])
    if reached_a.size < 2 or reached_b.size < 2:
        raise UserInputError("align: distance needs both runs to move (a run that stands has one distance)")
    time_a = a.time_s - float(a.time_s[0])
    at_a = time_a[first_a]  # A's time at each distance it reached
    shown_b = np.flatnonzero(b.signals[DISTANCE] <= reached_a[-1])
    times_b = seconds_to_ns(np.interp(b.signals[DISTANCE][shown_b], reached_a, at_a))
    distance_a = a.signals[DISTANCE]
    rows_a = np.flatnonzero((distance_a >= reached_b[0]) & (distance_a <= reached_b[-1]))

    def b_at_rows(values: np.ndarray) -> np.ndarray:
        return np.interp(distance_a[rows_a], reached_b, values[first_b])

    def b_time_on_a(t_s: float) -> float:
        return float(np.interp(np.interp(t_s, b.time_s, b.signals[DISTANCE]), reached_a, at_a))

    return Alignment("distance", seconds_to_ns(time_a), shown_b, times_b, rows_a, b_at_rows,
                     float(a.time_s[0]), float(b.time_s[0]), b_time_on_a)


def pair_figures(a: Recording, b: Recording, a_id: str, b_id: str,
                 alignment: Alignment | None = None) -> dict:
    """The pair's figures (see the module docstring); event times in seconds on the pair's axis (from
    A's origin: its start, or the snapshot), so with any alignment their difference is B's lag."""
    pair = alignment or align(a, b)
    differences = {}
    for name, delta in pair.differences(a, b, [n for n in a.signals if n in b.signals]).items():
        differences[name] = rms_max(delta) if delta.size else {"rms": None, "max": None}
    seen: dict[tuple[str, str], list[float]] = {}
    for event in b.events:
        seen.setdefault((event.kind, event.name), []).append(pair.b_time_on_a(event.time_s))
    events, taken = [], {}
    for event in a.events:
        key = (event.kind, event.name)
        k = taken[key] = taken.get(key, -1) + 1
        at_a = event.time_s - pair.origin_a_s
        at_b = seen.get(key, [])[k] if k < len(seen.get(key, [])) else None
        events.append({"kind": event.kind, "name": event.name, "a_s": at_a, "b_s": at_b,
                       "difference_s": None if at_b is None else at_a - at_b})
    for key, times in seen.items():
        events += [{"kind": key[0], "name": key[1], "a_s": None, "b_s": t, "difference_s": None}
                   for t in times[taken.get(key, -1) + 1:]]
    common = pair.times_a_ns[pair.rows_a]
    span = (common[-1] - common[0]) / 1e9 if common.size else 0.0
    return {"run_a": a_id, "run_b": b_id, "aligned": pair.how, "start_a_s": float(a.time_s[0]),
            "start_b_s": float(b.time_s[0]), "origin_a_s": pair.origin_a_s,
            "duration_a_s": float(a.time_s[-1] - a.time_s[0]),
            "duration_b_s": float(b.time_s[-1] - b.time_s[0]), "common_samples": int(common.size),
            "common_s": span, "differences": differences, "events": events}


def pair_markdown(figures: dict) -> str:
    """The figures as the markdown table the viewer shows and the command prints."""
    where = {"start": "at their starts", "snapshot": f"at the snapshot ({figures['origin_a_s']:.3f} s of A)",
             "distance": "by distance driven"}[figures["aligned"]]
    lines = [f"**{figures['run_a']}** against **{figures['run_b']}**, aligned {where}: "
             f"{figures['common_samples']} common instants over {figures['common_s']:.2f} s",
             "", "| signal (A minus B) | rms | max |", "|---|---|---|"]
    for name, d in figures["differences"].items():
        lines.append(f"| {name} | {d['rms']:.3e} | {d['max']:.3e} |" if d["rms"] is not None else
                     f"| {name} | | |")
    lines += ["", "| event | A s | B s | A minus B s |", "|---|---|---|---|"]
    for e in figures["events"]:
        cells = [f"{e[k]:.3f}" if e[k] is not None else "" for k in ("a_s", "b_s", "difference_s")]
        lines.append(f"| {e['kind']} {e['name']} | {' | '.join(cells)} |")
    return "\n".join(lines)


def log_pair(target: RunRecording, a: Recording, b: Recording, figures: dict,
             alignment: Alignment | None = None) -> None:
    """Both runs on the pair's time axis, A minus B where both have a value, A's events and B's (named with
    B's run id), the figures as text."""
    pair = alignment or align(a, b)
    target.send(bp.SIM, pair.times_a_ns, dict(a.signals))
    target.send(bp.OTHER, pair.times_b_ns, {n: v[pair.rows_b_shown] for n, v in b.signals.items()})
    shown = [n for n in target.compared if n in a.signals and n in b.signals]
    target.send(bp.DIFFERENCE, pair.times_a_ns[pair.rows_a], pair.differences(a, b, shown))
    for event in a.events:
        target.event(RecordedEvent(event.time_s - pair.origin_a_s, event.kind, event.name, event.detail))
    for event in b.events:
        target.event(RecordedEvent(pair.b_time_on_a(event.time_s), event.kind,
                                   f"{event.name} ({figures['run_b']})", event.detail))
    end_ns = max(pair.times_a_ns[-1], pair.times_b_ns[-1] if pair.times_b_ns.size else 0)
    target.status(end_ns / 1e9, pair_markdown(figures), bp.COMPARE_FIGURES)


def snapshot_in_a(a: Recording, a_id: str, b_id: str, b_parent_run: str | None,
                  b_parent_snapshot: str | None) -> float:
    """The instant, in run A's time, of the snapshot run B was branched from (its `snapshot` event in A's
    recording); a one-line error when B is not a branch of A."""
    if b_parent_run != a_id or b_parent_snapshot is None:
        raise UserInputError(f"align: snapshot needs run B ({b_id}) to be a branch of run A ({a_id}); "
                             f"its parent is {b_parent_run or 'none'}")
    for event in a.events:
        if event.kind == "snapshot" and event.name == b_parent_snapshot:
            return event.time_s
    raise UserInputError(f"align: snapshot {b_parent_snapshot} is not among run {a_id}'s recorded events")
