"""`run_campaign`: a campaign from its file to its results, the entry point of `hilbench campaign` and of the
service (callable from any thread).

The runs already in the output folder are skipped; the others go to the cluster, and each result is kept as
it arrives (so a killed client loses only the runs in flight); results.parquet, signals.parquet and
report.html are written at the end, also when the campaign is stopped or interrupted.
"""

from __future__ import annotations

import math
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from server.campaign import store
from server.campaign.cluster import (
    CampaignStopped,
    ClusterInfo,
    check_cluster_options,
    open_cluster,
    run_tasks,
)
from server.campaign.report import axis_labels, varied_axes, write_report
from server.campaign.results import result_rows, write_results, write_signals
from server.campaign.runs import RunSpec, describe_labels, expand_runs
from server.campaign.spec import CampaignSpec

CAMPAIGN_COPY = "campaign.yaml"


@dataclass(frozen=True)
class CampaignProgress:
    """Where a campaign stands: `phase` starting, running, writing, done or stopped; runs `done` of
    `total` (those `skipped` as already there included), `failed` of them (failed or error), the time
    left (None until a run has finished), the Dask dashboard (None where there is none), the last run."""

    phase: str
    total: int
    done: int
    skipped: int
    failed: int
    elapsed_s: float
    eta_s: float | None
    dashboard: str | None = None
    last: dict | None = None


@dataclass(frozen=True)
class CampaignResult:
    """A finished (or stopped) campaign: where its files are, what its runs came to, what it ran on and how
    long it took (`run_phase_s` from the first task to the last result, `run_time_s` the runs' own,
    `client_cpu_s` this process's CPU over the run phase: the local scheduler, nannies, results kept)."""

    name: str
    out_dir: Path
    results_path: Path
    signals_path: Path
    report_path: Path
    outcomes: dict[str, int]
    runs: int
    ran: int
    skipped: int
    stopped: bool
    wall_time_s: float
    run_phase_s: float
    run_time_s: float
    client_cpu_s: float
    cluster: ClusterInfo | None = None
    failures: list[dict] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return self.outcomes.get("passed", 0) == self.runs

    def summary(self) -> dict:
        """The result as plain JSON-able values."""
        cluster = None if self.cluster is None else {
            "scheduler": self.cluster.scheduler, "workers": self.cluster.workers,
            "dashboard": self.cluster.dashboard, "warm_up_s": list(self.cluster.warm_up_s)}
        return {"campaign": self.name, "out": str(self.out_dir), "results": str(self.results_path),
                "signals": str(self.signals_path), "report": str(self.report_path), "runs": self.runs,
                "ran": self.ran, "skipped": self.skipped, "outcomes": self.outcomes, "passed": self.passed,
                "stopped": self.stopped, "wall_time_s": self.wall_time_s, "run_phase_s": self.run_phase_s,
                "run_time_s": self.run_time_s, "client_cpu_s": self.client_cpu_s, "cluster": cluster,
                "failures": self.failures}


def run_campaign(spec: CampaignSpec, out_dir: Path, scheduler: str | None = None, workers: int | None = None,
                 progress: Callable[[CampaignProgress], None] | None = None, *, record: bool = False,
                 stop: threading.Event | None = None) -> CampaignResult:
    """Run every run of `spec` not already in `out_dir` on a LocalCluster (`scheduler` None or `local`,
    `workers` processes, default one per core) or on the Dask scheduler at `scheduler`; `record` keeps
    each run's recording; setting `stop` ends it after the runs in flight. Bad input raises
    UserInputError before anything runs."""
    started = time.perf_counter()
    check_cluster_options(scheduler, workers)
    runs = expand_runs(spec)
    out_dir.mkdir(parents=True, exist_ok=True)
    if spec.path.is_file() and spec.path.resolve() != (out_dir / CAMPAIGN_COPY).resolve():
        shutil.copyfile(spec.path, out_dir / CAMPAIGN_COPY)
    for run in runs:
        store.write_profile(out_dir, run)
    results = store.load_results(out_dir)
    todo = [run for run in runs if not store.is_complete(results.get(run.hash), spec.plot, record)]
    tally = _Tally(len(runs), len(runs) - len(todo), progress, started)
    waiting = {run.hash for run in todo}
    tally.failed = sum(results[r.hash]["outcome"] != "passed" for r in runs if r.hash not in waiting)
    tally.report("starting")
    cluster, stopped = None, False
    transient: dict[str, dict] = {}

    def take(run: RunSpec, result: dict) -> None:
        if result.get("transient"):
            transient[run.hash] = result
        else:
            results[run.hash] = store.save_result(out_dir, result)
        tally.finished(run, result)

    try:
        if todo:
            with open_cluster(scheduler, workers) as (client, cluster):
                tally.dashboard = cluster.dashboard
                tally.begin_runs()
                try:
                    run_tasks(client, todo, spec.plot, record, take, stop)
                except CampaignStopped:
                    stopped = True
                tally.end_runs()
    finally:
        tally.report("writing")
        facts = {"runs made now": tally.ran, "runs already there": tally.skipped,
                 "on": "nothing (every run was already there)" if cluster is None else
                 f"{cluster.workers} Dask workers at {cluster.scheduler}",
                 "wall time, s": f"{time.perf_counter() - started:.1f}"}
        rows, results_path, signals_path, report_path = write_outputs(out_dir, spec, runs,
                                                                      {**results, **transient}, facts)
    outcomes: dict[str, int] = {}
    for row in rows:
        outcomes[row["outcome"]] = outcomes.get(row["outcome"], 0) + 1
    labels = axis_labels(runs)
    axes = varied_axes(labels)
    failures = [{"hash": row["hash"], "outcome": row["outcome"],
                 "run": ", ".join(f"{axis}={one[axis]}" for axis in axes if axis in one),
                 "message": row["message"], "command": row["command"]}
                for one, row in zip(labels, rows, strict=True) if row["outcome"] in ("failed", "error")]
    tally.report("stopped" if stopped else "done")
    return CampaignResult(spec.name, out_dir, results_path, signals_path, report_path, outcomes, len(runs),
                          tally.ran, tally.skipped, stopped, time.perf_counter() - started, tally.run_phase_s,
                          tally.run_time_s, tally.client_cpu_s, cluster, failures)


def write_outputs(out_dir: Path, spec: CampaignSpec, runs: list[RunSpec], results: dict[str, dict],
                  facts: dict) -> tuple[list[dict], Path, Path, Path]:
    """results.parquet, signals.parquet and report.html of the runs as `results` has them (by hash; a run
    without one is `not run`), `facts` in the report's header; returns the rows and the three paths."""
    rows = result_rows(out_dir, runs, results)
    return (rows, write_results(out_dir, rows), write_signals(out_dir, runs, spec.plot),
            write_report(out_dir, spec, runs, rows, facts))


class _Tally:
    """Counts and times as results arrive, handed to the progress callback."""

    def __init__(self, total: int, skipped: int, progress, started: float) -> None:
        self.total, self.skipped, self.progress, self.started = total, skipped, progress, started
        self.ran = self.failed = 0
        self.run_time_s = self.run_phase_s = self.client_cpu_s = 0.0
        self.first_task: float | None = None
        self.first_cpu = 0.0
        self.dashboard: str | None = None

    def begin_runs(self) -> None:
        self.first_task, self.first_cpu = time.perf_counter(), time.process_time()
        self.report("running")

    def end_runs(self) -> None:
        if self.first_task is not None:
            self.run_phase_s = time.perf_counter() - self.first_task
            self.client_cpu_s = time.process_time() - self.first_cpu

    def finished(self, run: RunSpec, result: dict) -> None:
        self.ran += 1
        self.failed += result["outcome"] != "passed"
        wall = result.get("wall_time_s")
        self.run_time_s += wall if wall is not None and not math.isnan(wall) else 0.0
        self.report("running", {"hash": run.hash, "run": describe_labels(run.labels),
                                "outcome": result["outcome"], "message": result.get("message", "")})

    def report(self, phase: str, last: dict | None = None) -> None:
        if self.progress is None:
            return
        now = time.perf_counter()
        eta = None
        remaining = self.total - self.skipped - self.ran
        if self.first_task is not None and self.ran:
            eta = (now - self.first_task) / self.ran * remaining
        self.progress(CampaignProgress(phase, self.total, self.skipped + self.ran, self.skipped, self.failed,
                                       now - self.started, eta, self.dashboard, last))
