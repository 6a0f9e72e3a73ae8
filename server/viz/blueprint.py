"""The Rerun layout of a bench recording, as code: one view per quantity an engine-control engineer
watches, each with the runs overlaid and a view of their difference beside it.

Entity paths: `/sim/<signal>` (the run), `/reference/<signal>` (its variable-step reference),
`/error/<signal>` (sim minus reference on the samples both have); a compare window adds
`/compare/reference/<signal>` and `/compare/error/<signal>` (and its twin's cycle-mean torque,
`/compare/sim/...`), `hilbench compare PROFILE --rrd` the
uncompensated run as `/uncompensated/<signal>` and `/uncompensated/error/<signal>`. Events are text logs
under `/events`, figures and the reference's progress text documents. Every series gets its name and
colour once (static), so the views need no per-sample styling.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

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
EVENTS = "/events"
REFERENCE_STATUS = "/reference/status"
REFERENCE_FIGURES = "/reference/figures"
COMPARE_FIGURES = "/compare/figures"
CYCLE_MEAN_TORQUE = "engine_torque_cycle_mean_nm"  # over each 720 deg cycle of the reference

# what each run's traces are drawn in; an error in the colour of the run it belongs to
RUN_COLORS = {
    SIM: (31, 119, 180), REFERENCE: (255, 127, 14), COMPARE_SIM: (23, 190, 207),
    COMPARE_REFERENCE: (44, 160, 44), UNCOMPENSATED: (214, 39, 40),
    ERROR: (31, 119, 180), COMPARE_ERROR: (44, 160, 44), UNCOMPENSATED_ERROR: (214, 39, 40),
}
TRACE_RUNS = (SIM, REFERENCE, COMPARE_SIM, COMPARE_REFERENCE, UNCOMPENSATED)
ERROR_RUNS = (ERROR, COMPARE_ERROR, UNCOMPENSATED_ERROR)


def view_groups(cylinders: int) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """(view name, signals) of each view, in the order they are laid out."""
    pulse_widths = tuple(f"cyl{i + 1}_pulse_width_ms" for i in range(cylinders))
    return (
        ("engine speed", ("engine_speed_rpm",)),
        ("vehicle speed", ("vehicle_speed_kmh",)),
        ("torque demand and cycle-mean torque", ("torque_demand_nm", CYCLE_MEAN_TORQUE)),
        ("charge-air pressure", ("charge_air_pressure_bar",)),
        ("injection quantity", ("injection_quantity_mg",)),
        ("pulse widths", ("pulse_width_ms", *pulse_widths)),
        ("gear and pedal", ("gear", "pedal")),
    )


def compared_signals(cylinders: int) -> tuple[str, ...]:
    """Every signal a view shows, so the one whose difference the error views show."""
    return tuple(name for _, names in view_groups(cylinders) for name in names)


def entity(run: str, signal: str) -> str:
    return f"/{run}/{signal}"


def bench_blueprint(cylinders: int) -> rrb.Blueprint:
    """The views of view_groups, each over the runs and beside its error view, and the text panels."""
    columns = []
    for title, names in view_groups(cylinders):
        traces = rrb.TimeSeriesView(origin="/", name=title,
                                    contents=[entity(run, n) for run in TRACE_RUNS for n in names])
        errors = rrb.TimeSeriesView(origin="/", name=f"{title}: error against the reference",
                                    contents=[entity(run, n) for run in ERROR_RUNS for n in names])
        columns.append(rrb.Vertical(traces, errors, row_shares=[2, 1]))
    text = rrb.Vertical(
        rrb.TextLogView(origin=EVENTS, name="events"),
        rrb.TextDocumentView(origin=REFERENCE_STATUS, name="reference"),
        rrb.TextDocumentView(origin=REFERENCE_FIGURES, name="run against the reference"),
        rrb.TextDocumentView(origin=COMPARE_FIGURES, name="compare window"),
        row_shares=[3, 1, 2, 2],
    )
    return rrb.Blueprint(rrb.Horizontal(rrb.Grid(*columns, grid_columns=4), text, column_shares=[4, 1]),
                         rrb.TimePanel(state="expanded"), collapse_panels=False)


def _shade(color: tuple[int, int, int], index: int, count: int) -> list[int]:
    """The run's colour for the index-th of count signals in one view: lighter towards the last."""
    mix = 0.55 * index / max(count - 1, 1)
    return [round(c + (255 - c) * mix) for c in color]


def style_series(recording: rr.RecordingStream, runs: Iterable[str], signals: Sequence[str],
                 cylinders: int) -> None:
    """Name and colour every series of these runs once (static): `<run> <signal>`, in the run's colour,
    shaded by the signal's place in its view."""
    place = {}
    for _, names in view_groups(cylinders):
        for index, name in enumerate(names):
            place[name] = (index, len(names))
    for run in runs:
        for signal in signals:
            index, count = place.get(signal, (0, 1))
            color = _shade(RUN_COLORS[run], index, count)
            recording.log(entity(run, signal), rr.SeriesLines(names=f"{run} {signal}", colors=[color]),
                          static=True)
