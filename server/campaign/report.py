"""report.html: one self-contained page (plots as embedded PNGs, no script, no server): the counts, the
failures first with their messages and the command that makes each alone, the coverage map (pass/fail over
two varied axes, with the DTCs the ECU set and whether it went to limp-home), plots of the chosen signals
across the variations, and every run."""

from __future__ import annotations

import base64
import html
import io
import math
from collections import defaultdict
from pathlib import Path

from matplotlib.figure import Figure

from server.campaign.runs import RunSpec, fault_label
from server.campaign.spec import CampaignSpec
from server.campaign.store import load_signals

REPORT_FILE = "report.html"
FIXED_AXES = ("case", "operating_point", "truck")
RUN_AXES = ("step_s", "compensation", "seed")
OUTCOME_ORDER = {"error": 0, "failed": 1, "not run": 2, "passed": 3}
STYLE = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 24px; color: #222; }
table { border-collapse: collapse; margin: 8px 0 24px; }
th, td { border: 1px solid #ccc; padding: 3px 6px; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
td.passed { background: #d8f0d8; } td.failed { background: #f6d0d0; } td.error { background: #f8e0b8; }
td.not.run, td.none { background: #eee; color: #777; }
.lh { font-weight: bold; color: #a05000; } code { font-size: 12px; } img { max-width: 100%; }
.counts span { margin-right: 16px; }
"""
LINE_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                "#bcbd22", "#17becf")
PLOT_PANELS_MAX = 8


def write_report(out_dir: Path, spec: CampaignSpec, runs: list[RunSpec], rows: list[dict],
                 facts: dict) -> Path:
    """report.html in `out_dir`, from the campaign, its runs, their result rows and a few facts (what the
    campaign ran on, how long it took) for the header."""
    labels = axis_labels(runs)
    axes = varied_axes(labels)
    signals = {run.hash: load_signals(out_dir, run.hash) for run in runs}
    row_axis, column_axis = coverage_axes(spec, axes, labels)
    order = sorted(range(len(rows)), key=lambda i: OUTCOME_ORDER.get(rows[i]["outcome"], 9))
    parts = [
        f"<h1>Campaign {_e(spec.name)}</h1>",
        f"<p>{_e(spec.description)}</p>" if spec.description else "",
        _counts(rows, facts),
        "<h2>Failures</h2>",
        _failures(rows, labels, axes, order),
        f"<h2>Coverage: {_e(row_axis)} x {_e(column_axis or 'all runs')}</h2>",
        _coverage(rows, labels, row_axis, column_axis),
        "<h2>Signals across the variations</h2>",
        *(_plot(signals, runs, rows, labels, name, row_axis, column_axis) for name in spec.plot),
        "<h2>Every run</h2>",
        _every_run(rows, labels, axes, order),
    ]
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>{_e(spec.name)}</title>"
            f"<style>{STYLE}</style></head><body>{''.join(parts)}</body></html>")
    path = out_dir / REPORT_FILE
    partial = path.with_name(path.name + ".partial")
    partial.write_text(page, encoding="utf-8")
    partial.replace(path)
    return path


def axis_labels(runs: list[RunSpec]) -> list[dict[str, str]]:
    """Each run's value on every axis, as text (a fault's start only where the campaign's starts differ)."""
    starts = {f.start_s for run in runs for f in run.labels["faults"]}
    params = list(dict.fromkeys(name for run in runs for name in (run.profile.get("params") or {})))
    out = []
    for run in runs:
        labels = {axis: str(run.labels[axis]) for axis in FIXED_AXES if run.labels.get(axis) is not None}
        labels["truck"] = Path(str(run.labels["truck"])).stem
        for name in params:
            value = (run.profile.get("params") or {}).get(name)
            labels[name] = f"{value:g}" if value is not None else "-"
        faults = run.labels["faults"]
        labels["fault"] = " + ".join(fault_label(f, start=len(starts) > 1) for f in faults) or "none"
        for axis in RUN_AXES:
            labels[axis] = f"{run.labels[axis]:g}" if axis == "step_s" else str(run.labels[axis])
        out.append(labels)
    return out


def varied_axes(labels: list[dict[str, str]]) -> list[str]:
    """The axes on which the runs differ, in the table's order."""
    names = list(dict.fromkeys(k for one in labels for k in one))
    return [name for name in names if len({one.get(name) for one in labels}) > 1]


def coverage_axes(spec: CampaignSpec, axes: list[str],
                  labels: list[dict[str, str]]) -> tuple[str, str | None]:
    """The coverage map's rows and columns: the campaign's choice, else the fault (or the axis with most
    values) down and the operating point (or the next) across."""
    by_size = sorted(axes, key=lambda a: -len({one.get(a) for one in labels}))
    rows = spec.rows or ("fault" if "fault" in axes else (by_size[0] if by_size else "fault"))
    rest = [a for a in by_size if a != rows]
    columns = spec.columns or ("operating_point" if "operating_point" in rest
                               else (rest[0] if rest else None))
    return rows, columns


def _e(text: object) -> str:
    return html.escape(str(text))


def _counts(rows: list[dict], facts: dict) -> str:
    counts = defaultdict(int)
    for row in rows:
        counts[row["outcome"]] += 1
    spans = [f"<span><b>{len(rows)}</b> runs</span>"] + [
        f"<span><b>{counts[k]}</b> {k}</span>" for k in ("passed", "failed", "error", "not run") if counts[k]]
    details = "".join(f"<li>{_e(k)}: {_e(v)}</li>" for k, v in facts.items())
    return f"<p class='counts'>{''.join(spans)}</p><ul>{details}</ul>"


def _failures(rows, labels, axes, order) -> str:
    bad = [i for i in order if rows[i]["outcome"] in ("failed", "error")]
    if not bad:
        return "<p>None: every run met every expectation.</p>"
    head = "".join(f"<th>{_e(a)}</th>" for a in axes)
    body = "".join(
        f"<tr>{''.join(f'<td>{_e(labels[i].get(a, str()))}</td>' for a in axes)}"
        f"<td class='{rows[i]['outcome']}'>{_e(rows[i]['outcome'])}</td><td>{_e(rows[i]['message'])}</td>"
        f"<td><code>{_e(rows[i]['command'])}</code></td></tr>" for i in bad)
    return f"<table><tr>{head}<th>outcome</th><th>message</th><th>alone</th></tr>{body}</table>"


def _coverage(rows, labels, row_axis: str, column_axis: str | None) -> str:
    """Each (row, column) cell: its runs' verdict, the DTCs set and limp-home; a tooltip with the details."""
    cells: dict[tuple[str, str], list[int]] = defaultdict(list)
    for i, one in enumerate(labels):
        cells[(one.get(row_axis, "-"), one.get(column_axis, "all") if column_axis else "all")].append(i)
    row_values = list(dict.fromkeys(one.get(row_axis, "-") for one in labels))
    column_values = (list(dict.fromkeys(one.get(column_axis, "all") for one in labels)) if column_axis
                     else ["all"])
    head = "".join(f"<th>{_e(c)}</th>" for c in column_values)
    lines = []
    for r in row_values:
        tds = []
        for c in column_values:
            members = cells.get((r, c), [])
            tds.append(_cell([rows[i] for i in members]))
        lines.append(f"<tr><th>{_e(r)}</th>{''.join(tds)}</tr>")
    return f"<table><tr><th>{_e(row_axis)}</th>{head}</tr>{''.join(lines)}</table>"


def _cell(members: list[dict]) -> str:
    if not members:
        return "<td class='none'>not tried</td>"
    outcomes = {m["outcome"] for m in members}
    status = next(o for o in ("error", "failed", "not run", "passed") if o in outcomes)
    passed = sum(m["outcome"] == "passed" for m in members)
    codes = " ".join(dict.fromkeys(c for m in members for c in (m.get("dtc_codes") or "").split()))
    limp = any(m.get("limp_home") for m in members)
    verdict = ("ok" if status == "passed" else status) if len(members) == 1 else f"{passed}/{len(members)} ok"
    title = "; ".join(f"{m['outcome']}: {m['message']}" if m["message"] else m["outcome"] for m in members)
    rpm = [m["min_engine_speed_rpm"] for m in members if m.get("min_engine_speed_rpm") is not None]
    if rpm:
        title += f" (lowest engine speed {min(rpm):.0f} rpm)"
    return (f"<td class='{status}' title='{_e(title)}'>{_e(verdict)} {_e(codes or 'no DTC')}"
            f"{' <span class=lh>limp-home</span>' if limp else ''}</td>")


def _plot(kept: dict[str, dict], runs, rows, labels, signal: str, row_axis: str,
          column_axis: str | None) -> str:
    """One signal over time: a panel per column value, a line per run (coloured by the row axis where it
    has few values, else grey when passed and red when not)."""
    panels = list(dict.fromkeys(one.get(column_axis, "all") for one in labels)) if column_axis else ["all"]
    panels = panels[:PLOT_PANELS_MAX]
    row_values = list(dict.fromkeys(one.get(row_axis, "-") for one in labels))
    by_colour = len(row_values) <= len(LINE_COLOURS)
    columns = min(len(panels), 4)
    height = math.ceil(len(panels) / columns)
    figure = Figure(figsize=(4.2 * columns, 2.8 * height), layout="constrained")
    axes = figure.subplots(height, columns, squeeze=False)
    plotted = 0
    for k, panel in enumerate(panels):
        ax = axes[k // columns][k % columns]
        seen = set()
        for i, run in enumerate(runs):
            if column_axis and labels[i].get(column_axis, "all") != panel:
                continue
            signals = kept[run.hash]
            if signal not in signals:
                continue
            plotted += 1
            ok = rows[i]["outcome"] == "passed"
            if by_colour:
                value = labels[i].get(row_axis, "-")
                colour = LINE_COLOURS[row_values.index(value)]
                label = value if value not in seen else None
                seen.add(value)
                ax.plot(signals["time_s"], signals[signal], color=colour, lw=1.0, label=label,
                        ls="-" if ok else "--")
            else:
                ax.plot(signals["time_s"], signals[signal], color="#999" if ok else "#d62728",
                        lw=0.6 if ok else 1.2, alpha=0.6 if ok else 1.0)
        ax.set_title(f"{column_axis} {panel}" if column_axis else signal, fontsize=9)
        ax.set_xlabel("time_s", fontsize=8)
        ax.set_ylabel(signal, fontsize=8)
        ax.tick_params(labelsize=7)
        if by_colour and seen:
            ax.legend(fontsize=6, title=row_axis, title_fontsize=6)
    for k in range(len(panels), height * columns):
        axes[k // columns][k % columns].set_visible(False)
    if not plotted:
        return f"<p>{_e(signal)}: no samples kept (runs not made yet).</p>"
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90)
    note = "" if by_colour else " (grey: passed, red: failed or error)"
    data = base64.b64encode(buffer.getvalue()).decode()
    return f"<h3>{_e(signal)}{_e(note)}</h3><img alt='{_e(signal)}' src='data:image/png;base64,{data}'>"


def _every_run(rows, labels, axes, order) -> str:
    figures = ("dtc_codes", "limp_home", "min_engine_speed_rpm", "distance_km", "average_speed_kmh",
               "fuel_g_per_km", "gear_changes", "wall_time_s")
    head = "".join(f"<th>{_e(a)}</th>" for a in (*axes, "outcome", *figures, "run"))
    lines = []
    for i in order:
        row = rows[i]
        cells = [f"<td>{_e(labels[i].get(a, ''))}</td>" for a in axes]
        cells.append(f"<td class='{row['outcome']}'>{_e(row['outcome'])}</td>")
        cells += [f"<td>{_e(_shown(row.get(f)))}</td>" for f in figures]
        cells.append(f"<td><a href='runs/{row['hash']}/profile.yaml'>{row['hash']}</a></td>")
        lines.append(f"<tr>{''.join(cells)}</tr>")
    return f"<table><tr>{head}</tr>{''.join(lines)}</table>"


def _shown(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.4g}"
    return str(value)
