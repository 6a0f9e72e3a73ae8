"""A campaign's output folder, run by run: `runs/<hash>/` holds the run's driver profile (`profile.yaml`,
what `hilbench run` reproduces it from), its plotted signals (`signals.npz`), its recording (`recording.mf4`
with --record) and, written last and whole, its result (`result.json`): a run whose result.json is there
is done, so a rerun skips it, whatever killed the one before."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import yaml

from server.campaign.runs import RunSpec

RUNS_DIR = "runs"
RESULT_FILE = "result.json"
SIGNALS_FILE = "signals.npz"
RECORDING_FILE = "recording.mf4"
PROFILE_FILE = "profile.yaml"


def run_dir(out_dir: Path, run_hash: str) -> Path:
    return out_dir / RUNS_DIR / run_hash


def write_profile(out_dir: Path, run: RunSpec) -> Path:
    """The run's driver profile, with the command that makes it alone on its first line."""
    folder = run_dir(out_dir, run.hash)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / PROFILE_FILE
    text = f"# {run.command(path)}\n" + yaml.safe_dump(run.profile, sort_keys=False)
    _write_whole(path, text.encode())
    return path


def save_result(out_dir: Path, result: dict) -> dict:
    """Keep a run's result (signals and recording beside it); returns what result.json holds."""
    folder = run_dir(out_dir, result["hash"])
    folder.mkdir(parents=True, exist_ok=True)
    kept = {k: v for k, v in result.items() if k not in ("signals", "recording")}
    signals = result.get("signals")
    if signals:
        with open(folder / f"{SIGNALS_FILE}.partial", "wb") as file:
            np.savez(file, **signals)
        os.replace(folder / f"{SIGNALS_FILE}.partial", folder / SIGNALS_FILE)
    kept["signals"] = sorted(signals) if signals else []
    if result.get("recording") is not None:
        _write_whole(folder / RECORDING_FILE, result["recording"])
    kept["recording"] = (folder / RECORDING_FILE).is_file()
    _write_whole(folder / RESULT_FILE, json.dumps(kept, indent=1).encode())
    return kept


def load_results(out_dir: Path) -> dict[str, dict]:
    """Every finished run's result.json in the folder, by hash."""
    results = {}
    for path in sorted((out_dir / RUNS_DIR).glob(f"*/{RESULT_FILE}")):
        try:
            results[path.parent.name] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue  # not whole: the run is made again
    return results


def is_complete(stored: dict | None, plot: tuple[str, ...], record: bool) -> bool:
    """Whether a stored result has all a campaign asks of it now (its plotted signals, its recording)."""
    if stored is None:
        return False
    if stored["outcome"] == "error":
        return True
    return set(plot) <= set(stored.get("signals", ())) and (stored.get("recording", False) or not record)


def load_signals(out_dir: Path, run_hash: str) -> dict[str, np.ndarray]:
    path = run_dir(out_dir, run_hash) / SIGNALS_FILE
    if not path.is_file():
        return {}
    with np.load(path) as data:
        return {name: data[name] for name in data.files}


def _write_whole(path: Path, data: bytes) -> None:
    """Write beside and rename, so the file is either whole or not there."""
    partial = path.with_name(path.name + ".partial")
    partial.write_bytes(data)
    os.replace(partial, path)
