"""The Rerun layout of a bench recording, as code: one view per quantity an engine-control engineer
watches, each with the runs overlaid and a view of their difference beside it, and the run's events as
markers on the same time axis.

Entity paths: one entity per view and run, `/<run>/<view>` (e.g. `/sim/engine_speed`), its signals as the
series of one `Scalars` batch (a viewer takes one chunk per view and batch, not one per signal); the
cycle-mean torque, on the instants of the reference's 720 deg cycles, is `/<run>/cycle_mean_torque`, and
every other signal of the run the series of `/<run>/signals`. Runs: `sim` (the run), `reference` (its
variable-step reference), `error` (sim minus reference on the samples both have); a compare window adds
`compare/reference`, `compare/error` (and its twin's cycle-mean torque, `compare/sim`), `hilbench
compare PROFILE --rrd` the uncompensated run as `uncompensated` and `uncompensated/error`, and
`hilbench rerun RUN_A RUN_B` the second run as `other` and `difference` (sim minus other). Events are
text logs under `/events` and points under `/markers/<category>`; figures and the reference's progress are
text documents. Every series gets its name, colour and width once (static): each run has one colour and
one width in every view (the reference wide and translucent under the thin run), so the views need no
per-sample styling.

Two uses: live (`live=True`), every view follows the last LIVE_WINDOW_S of the newest data; a finished
run opens on the whole run.
"""

from __future__ import annotations

from dataclasses import dataclass

import rerun as rr
import rerun.blueprint as rrb

SIM = "sim"
REFERENCE = "reference"
ERROR = "error"
COMPARE_REFERENCE = "compare/reference"
COMPARE_SIM = "compare/sim"  # the window's twin: only its cycle-mean torque (the rest is /sim itself)
COMPARE_ERROR = "compare/error"
UNCOMPENSATED = "uncompensated"
UNCOMPENSATED_ERROR = "uncompensated/error"
OTHER = "other"  # the second run of `hilbench rerun RUN_A RUN_B`
DIFFERENCE = "difference"  # sim minus other, on the instants both have
EVENTS = "/events"
MARKERS = "/markers"
REFERENCE_STATUS = "/reference/status"
REFERENCE_FIGURES = "/reference/figures"
COMPARE_FIGURES = "/compare/figures"
CYCLE_MEAN_TORQUE = "engine_torque_cycle_mean_nm"  # over each 720 deg cycle of the reference
CYCLE_MEAN_VIEW = "cycle_mean_torque"  # its entity, apart: on other instants than the rows
OTHER_SIGNALS = "signals"  # the entity of every signal no view shows
TIMELINE = "time"
LIVE_WINDOW_S = 30.0


@dataclass(frozen=True)
class RunStyle:
    """How a run's series are drawn, the same in every view."""

    color: tuple[int, int, int, int]
    width: float


# the reference wide and translucent under the thin run, so both show where they lie on each other
RUN_STYLES = {
    SIM: RunStyle((31, 119, 180, 255), 1.5), REFERENCE: RunStyle((255, 127, 14, 150), 5.0),
    COMPARE_SIM: RunStyle((23, 190, 207, 255), 1.5), COMPARE_REFERENCE: RunStyle((44, 160, 44, 150), 5.0),
    UNCOMPENSATED: RunStyle((214, 39, 40, 255), 1.5), OTHER: RunStyle((148, 103, 189, 150), 5.0),
    ERROR: RunStyle((31, 119, 180, 255), 1.5), COMPARE_ERROR: RunStyle((44, 160, 44, 255), 1.5),
    UNCOMPENSATED_ERROR: RunStyle((214, 39, 40, 255), 1.5), DIFFERENCE: RunStyle((148, 103, 189, 255), 1.5),
}
TRACE_RUNS = (SIM, REFERENCE, COMPARE_SIM, COMPARE_REFERENCE, UNCOMPENSATED, OTHER)
ERROR_RUNS = (ERROR, COMPARE_ERROR, UNCOMPENSATED_ERROR, DIFFERENCE)

# event kinds as marker rows of the events strip: (category, kinds, colour, marker shape)
MARKER_CATEGORIES = (
    ("fault", ("fault_on", "fault_off"), (214, 39, 40), "Cross"),
    ("dtc", ("dtc_set", "dtc_cleared"), (255, 127, 14), "Diamond"),
    ("shift", ("shift",), (90, 90, 90), "Up"),
    ("command", ("command",), (148, 103, 189), "Circle"),
    ("parameter", ("param",), (140, 86, 75), "Square"),
    ("snapshot", ("snapshot", "restore"), (44, 160, 44), "Asterisk"),
    ("other", (), (127, 127, 127), "Plus"),
)


def view_groups(cylinders: int) -> tuple[tuple[str, str, tuple[str, ...]], ...]:
    """(entity name, view title, signals) of each view, in the order they are laid out."""
    pulse_widths = tuple(f"cyl{i + 1}_pulse_width_ms" for i in range(cylinders))
    return (
        ("engine_speed", "engine speed", ("engine_speed_rpm",)),
        ("vehicle_speed", "vehicle speed", ("vehicle_speed_kmh",)),
        ("torque", "torque demand and cycle-mean torque", ("torque_demand_nm",)),
        ("charge_air_pressure", "charge-air pressure", ("charge_air_pressure_bar",)),
        ("injection_quantity", "injection quantity", ("injection_quantity_mg",)),
        ("pulse_widths", "pulse widths", ("pulse_width_ms", *pulse_widths)),
        ("gear_and_pedal", "gear and pedal", ("gear", "pedal")),
    )


def compared_signals(cylinders: int) -> tuple[str, ...]:
    """Every signal a view shows, so the ones whose difference the error views show."""
    return tuple(name for _, _, names in view_groups(cylinders) for name in names)


def entity(run: str, view: str) -> str:
    return f"/{run}/{view}"


def series_name(run: str, signal: str) -> str:
    """A series' name in the viewer's legend: `<run> <signal>` (what `series_signal` reads back)."""
    return f"{run} {signal}"


def marker_category(kind: str) -> tuple[int, str]:
    """(row in the events strip, counted from 1; category) of an event kind."""
    for row, (category, kinds, _, _) in enumerate(MARKER_CATEGORIES, start=1):
        if kind in kinds:
            return row, category
    return len(MARKER_CATEGORIES), MARKER_CATEGORIES[-1][0]


def time_range(live: bool) -> rrb.VisibleTimeRange:
    """Live: the last LIVE_WINDOW_S up to the time cursor (which follows the newest data); else all."""
    if live:
        start = rrb.TimeRangeBoundary.cursor_relative(seconds=-LIVE_WINDOW_S)
        return rrb.VisibleTimeRange(TIMELINE, start=start, end=rrb.TimeRangeBoundary.cursor_relative())
    return rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                end=rrb.TimeRangeBoundary.infinite())


def bench_blueprint(cylinders: int, live: bool) -> rrb.Blueprint:
    """The views of view_groups, each over the runs with its error view (its y axis fitted to the errors
    alone), the events strip under them on the same time axis, and the text panels. A finished run has
    each error view under its traces; live, the traces and the errors are two tabs (a viewer draws the
    shown tab only: half the plots each frame, so a software-rendered page keeps up) and the viewer's
    side panels are collapsed (the plots get the cockpit's tab), the time bar following the newest data."""
    visible = time_range(live)
    traces, errors = [], []
    for view, title, _ in view_groups(cylinders):
        views = [view, CYCLE_MEAN_VIEW] if view == "torque" else [view]
        traces.append(rrb.TimeSeriesView(origin="/", name=title, time_ranges=visible,
                                         contents=[entity(run, v) for run in TRACE_RUNS for v in views]))
        errors.append(rrb.TimeSeriesView(origin="/", name=f"{title}: error against the reference",
                                         time_ranges=visible,
                                         contents=[entity(run, v) for run in ERROR_RUNS for v in views]))
    rows = rrb.ScalarAxis(range=(0.0, len(MARKER_CATEGORIES) + 1.0), zoom_lock=True)
    events = rrb.TimeSeriesView(origin=MARKERS, name="events", time_ranges=visible, axis_y=rows)
    texts = [rrb.TextLogView(origin=EVENTS, name="event log"),
             rrb.TextDocumentView(origin=REFERENCE_STATUS, name="reference"),
             rrb.TextDocumentView(origin=REFERENCE_FIGURES, name="run against the reference"),
             rrb.TextDocumentView(origin=COMPARE_FIGURES, name="compare window")]
    if live:
        plots = rrb.Vertical(rrb.Tabs(rrb.Grid(*traces, grid_columns=4, name="traces"),
                                      rrb.Grid(*errors, grid_columns=4, name="errors against the reference")),
                             events, row_shares=[8, 1])
        following = rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="following")
        return rrb.Blueprint(rrb.Horizontal(plots, rrb.Tabs(*texts), column_shares=[4, 1]), following,
                             rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))
    columns = [rrb.Vertical(t, e, row_shares=[2, 1]) for t, e in zip(traces, errors, strict=True)]
    plots = rrb.Vertical(rrb.Grid(*columns, grid_columns=4), events, row_shares=[8, 1])
    text = rrb.Vertical(*texts, row_shares=[3, 1, 2, 2])
    return rrb.Blueprint(rrb.Horizontal(plots, text, column_shares=[4, 1]),
                         rrb.TimePanel(state="expanded", timeline=TIMELINE), collapse_panels=False)


def _shade(color: tuple[int, int, int, int], index: int, count: int) -> list[int]:
    """The run's colour for the index-th of count signals in one view: lighter towards the last."""
    mix = 0.55 * index / max(count - 1, 1)
    return [*(round(c + (255 - c) * mix) for c in color[:3]), color[3]]


def series_style(run: str, signals: tuple[str, ...]) -> rr.SeriesLines:
    """The names, colours and widths of one entity's series (its signals in order)."""
    style = RUN_STYLES[run]
    count = len(signals)
    return rr.SeriesLines(names=[series_name(run, s) for s in signals],
                          colors=[_shade(style.color, k, count) for k in range(count)],
                          widths=[style.width] * count)


def marker_styles() -> list[tuple[str, rr.SeriesPoints]]:
    """(entity, style) of each events-strip category."""
    return [(f"{MARKERS}/{category}", rr.SeriesPoints(names=category, colors=[color], markers=[marker],
                                                      marker_sizes=[6.0]))
            for category, _, color, marker in MARKER_CATEGORIES]
