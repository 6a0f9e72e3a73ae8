"""The results table (results.parquet, one row per run) and the plotted signals (signals.parquet, one row
per sample and run), from the campaign's runs and what the output folder holds for each."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from server.campaign.runs import RunSpec, fault_label
from server.campaign.spec import CampaignFault
from server.campaign.store import PROFILE_FILE, load_signals, run_dir

RESULTS_FILE = "results.parquet"
SIGNALS_TABLE_FILE = "signals.parquet"
# columns that differ from one making of the same run to the next (where and how fast it ran)
TIMING_COLUMNS = ("worker", "wall_time_s", "loop_wall_time_s", "compile_time_s")
PLACE_COLUMNS = ("profile", "command")  # name the output folder
NOT_RUN = "not run"

def result_rows(out_dir: Path, runs: list[RunSpec], stored: dict[str, dict]) -> list[dict]:
    """One row per run in the campaign's order: its labels, specification, outcome (`not run` where there
    is no result yet), each expectation's value and verdict, trip figures, DTCs, what the ECU did, timings."""
    param_names = list(dict.fromkeys(name for run in runs for name in (run.profile.get("params") or {})))
    labels = list(dict.fromkeys(label for run in runs for label in run.expectation_labels))
    return [_row(out_dir, run, stored.get(run.hash), param_names, labels) for run in runs]


def _row(out_dir: Path, run: RunSpec, result: dict | None, param_names: list[str], labels: list[str]) -> dict:
    faults: tuple[CampaignFault, ...] = run.labels["faults"]
    result = result or {"outcome": NOT_RUN, "message": ""}
    row = {
        "hash": run.hash,
        "case": run.labels.get("case"),
        "operating_point": run.labels.get("operating_point"),
        "truck": str(run.labels["truck"]),
        **{name: float((run.profile.get("params") or {}).get(name, math.nan)) for name in param_names},
        "fault": " + ".join(fault_label(f) for f in faults) or "none",
        "fault_target": "+".join(f.target for f in faults) or None,
        "fault_kind": "+".join(f.kind for f in faults) or None,
        "fault_start_s": faults[0].start_s if len(faults) == 1 else None,
        "fault_value": faults[0].value if len(faults) == 1 else None,
        "step_s": run.step_s,
        "compensation": run.compensation,
        "seed": int(run.labels["seed"]),
        "outcome": result["outcome"],
        "message": result.get("message", ""),
    }
    expectations = [_expectation(label, e) for label, e in
                    zip(run.expectation_labels, result.get("expectations", ()), strict=False)]
    if result["outcome"] == "failed" and not row["message"]:
        row["message"] = "; ".join(_failure(e) for e in expectations if not e["passed"])
    row["expectations"] = expectations
    by_label = {e["label"]: e for e in expectations}
    for label in labels:  # each expectation's verdict and value in a column of its own (None: not asked)
        row[f"pass: {label}"] = by_label[label]["passed"] if label in by_label else None
        row[f"value: {label}"] = by_label[label]["value"] if label in by_label else None
    observed = result.get("observed", {})
    row["limp_home"] = observed.get("limp_home")
    row["min_engine_speed_rpm"] = observed.get("min_engine_speed_rpm")
    dtcs = result.get("dtcs", [])
    row["dtcs"] = [{key: d[key] for key in ("code", "source", "check", "set_time_s", "clear_time_s")}
                   for d in dtcs]
    row["dtc_codes"] = " ".join(dict.fromkeys(d["code"] for d in dtcs))
    row.update(trip_columns(result.get("trip", {})))
    final = result.get("final", {})
    for key in ("engine_speed_rpm", "vehicle_speed_kmh", "gear"):
        row[f"final_{key}"] = final.get(key)
    row["simulated_time_s"] = result.get("simulated_time_s")
    for key in TIMING_COLUMNS:
        row[key] = result.get(key)
    row["spec"] = json.dumps(run.spec(), sort_keys=True)
    profile = run_dir(out_dir, run.hash) / PROFILE_FILE
    row["profile"] = str(profile)
    row["command"] = run.command(profile)
    return row


def _expectation(label: str, e: dict) -> dict:
    """An expectation's result with one type per field: `value` the checked number (for an `all` check
    the extreme nearer its bound), `low` and `high` the range of what was checked."""
    value = e.get("value")
    if isinstance(value, list):
        low, high = (float(v) for v in value)
        value = low if (low - e["min"]) < (e["max"] - high) else high
    else:
        value = float(value) if value is not None else math.nan
        low = high = value
    return {"label": label, "expectation": e["expectation"], "signal": e["signal"], "check": e["check"],
            "value": value, "low": low, "high": high, "min": float(e["min"]), "max": float(e["max"]),
            "passed": bool(e["passed"]), "message": e.get("message", "")}


def _failure(e: dict) -> str:
    if e["message"]:
        return f"{e['label']}: {e['message']}"
    shown = f"{e['low']:.4g}..{e['high']:.4g}" if e["check"] == "all" else f"{e['value']:.4g}"
    return f"{e['label']}: {shown} outside [{e['min']:g}, {e['max']:g}]"


def write_results(out_dir: Path, rows: list[dict]) -> Path:
    """results.parquet."""
    return _write_table(pa.Table.from_pylist(_uniform(rows)), out_dir / RESULTS_FILE)


def _uniform(rows: list[dict]) -> list[dict]:
    """Every row with every column (None where a run has none), in first-seen order."""
    columns = list(dict.fromkeys(key for row in rows for key in row))
    return [{key: row.get(key) for key in columns} for row in rows]


def write_signals(out_dir: Path, runs: list[RunSpec], plot: tuple[str, ...]) -> Path:
    """signals.parquet: hash, time_s and each plotted signal, run after run."""
    columns: dict[str, list] = {"hash": [], "time_s": [], **{name: [] for name in plot}}
    for run in runs:
        signals = load_signals(out_dir, run.hash)
        if not signals or not set(plot) <= set(signals):
            continue
        n = len(signals["time_s"])
        columns["hash"].append(pa.array([run.hash] * n))
        for name in ("time_s", *plot):
            columns[name].append(pa.array(signals[name]))
    table = pa.table({name: pa.chunked_array(parts, type=pa.string() if name == "hash" else pa.float64())
                      for name, parts in columns.items()})
    return _write_table(table, out_dir / SIGNALS_TABLE_FILE)


def _write_table(table: pa.Table, path: Path) -> Path:
    """A Parquet file written beside and renamed, so a reader never sees half of it."""
    partial = path.with_name(path.name + ".partial")
    pq.write_table(table, partial)
    partial.replace(path)
    return path


def read_results(out_dir: Path) -> list[dict]:
    """results.parquet as rows (dicts)."""
    return pq.read_table(out_dir / RESULTS_FILE).to_pylist()


def comparable(rows: list[dict]) -> list[dict]:
    """Rows without what differs between two makings of the same runs (timings, worker, output folder),
    NaN as the text `nan` so that equal rows compare equal."""
    return [{k: _nan_as_text(v) for k, v in row.items() if k not in TIMING_COLUMNS + PLACE_COLUMNS}
            for row in rows]


def _nan_as_text(value):
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, dict):
        return {k: _nan_as_text(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_as_text(v) for v in value]
    return value


def trip_columns(trip: dict) -> dict[str, float]:
    """A run's trip summary (`hilbench run`'s, VECTO's .vsum figures) as columns: each energy account as
    `energy_<name>_kwh`, figures without a value (per km on a truck that stood) NaN."""
    flat = {key: value for key, value in trip.items() if not isinstance(value, dict)}
    flat |= {f"energy_{name}_kwh": value for name, value in trip.get("energy_kwh", {}).items()}
    return {key: math.nan if value is None else float(value) for key, value in flat.items()}
