"""Two recorded runs side by side (`hilbench rerun RUN_A RUN_B`, `POST /api/compare/runs`): aligned at their
starts (each run's time counted from its first row), the differences of every signal both have on the
instants both have (RMS and max, as `hilbench compare` gives them) and the times of their events matched by
kind, name and occurrence; into Rerun, run A as `/sim`, run B as `/other`, A minus B as `/difference`."""

from __future__ import annotations

import numpy as np

from server.sim.scenarios.recording import RecordedEvent, Recording
from server.viz import blueprint as bp
from server.viz.rerun_file import seconds_to_ns
from server.viz.run_recording import RunRecording


def _aligned_ns(recording: Recording) -> np.ndarray:
    return seconds_to_ns(recording.time_s - recording.time_s[0])


def pair_figures(a: Recording, b: Recording, a_id: str, b_id: str) -> dict:
    """The pair's figures (see the module docstring); times in seconds from each run's start."""
    times_a, times_b = _aligned_ns(a), _aligned_ns(b)
    common, rows_a, rows_b = np.intersect1d(times_a, times_b, assume_unique=True, return_indices=True)
    differences = {}
    for name in (n for n in a.signals if n in b.signals):
        delta = a.signals[name][rows_a] - b.signals[name][rows_b]
        differences[name] = ({"rms": float(np.sqrt(np.mean(delta ** 2))), "max": float(np.max(np.abs(delta)))}
                             if delta.size else {"rms": None, "max": None})
    seen: dict[tuple[str, str], list[float]] = {}
    for event in b.events:
        seen.setdefault((event.kind, event.name), []).append(event.time_s - float(b.time_s[0]))
    events, taken = [], {}
    for event in a.events:
        key = (event.kind, event.name)
        k = taken[key] = taken.get(key, -1) + 1
        at_a = event.time_s - float(a.time_s[0])
        at_b = seen.get(key, [])[k] if k < len(seen.get(key, [])) else None
        events.append({"kind": event.kind, "name": event.name, "a_s": at_a, "b_s": at_b,
                       "difference_s": None if at_b is None else at_a - at_b})
    for key, times in seen.items():
        events += [{"kind": key[0], "name": key[1], "a_s": None, "b_s": t, "difference_s": None}
                   for t in times[taken.get(key, -1) + 1:]]
    span = (common[-1] - common[0]) / 1e9 if common.size else 0.0
    return {"run_a": a_id, "run_b": b_id, "aligned": "start", "start_a_s": float(a.time_s[0]),
            "start_b_s": float(b.time_s[0]), "duration_a_s": float(times_a[-1] / 1e9),
            "duration_b_s": float(times_b[-1] / 1e9), "common_samples": int(common.size), "common_s": span,
            "differences": differences, "events": events}


def pair_markdown(figures: dict) -> str:
    """The figures as the markdown table the viewer shows and the command prints."""
    lines = [f"**{figures['run_a']}** against **{figures['run_b']}**, aligned at their starts: "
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


def log_pair(target: RunRecording, a: Recording, b: Recording, figures: dict) -> None:
    """Both runs on one time axis from their starts, A minus B on their common instants, A's events and
    B's (named with B's run id), the figures as text."""
    times_a, times_b = _aligned_ns(a), _aligned_ns(b)
    target.send(bp.SIM, times_a, dict(a.signals))
    target.send(bp.OTHER, times_b, dict(b.signals))
    common, rows_a, rows_b = np.intersect1d(times_a, times_b, assume_unique=True, return_indices=True)
    shown = [n for n in target.compared if n in a.signals and n in b.signals]
    target.send(bp.DIFFERENCE, common, {n: a.signals[n][rows_a] - b.signals[n][rows_b] for n in shown})
    for event in a.events:
        target.event(RecordedEvent(event.time_s - float(a.time_s[0]), event.kind, event.name, event.detail))
    for event in b.events:
        target.event(RecordedEvent(event.time_s - float(b.time_s[0]), event.kind,
                                   f"{event.name} ({figures['run_b']})", event.detail))
    target.status(max(times_a[-1], times_b[-1]) / 1e9, pair_markdown(figures), bp.COMPARE_FIGURES)
