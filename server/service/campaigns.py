"""Test campaigns run from the service: one at a time, `server.campaign.runner.run_campaign` in a process of
its own (its Dask client, scheduler and LocalCluster workers with it), niced, so that neither their CPU nor
their Python work (the client keeps each result) competes with the live session's thread and its pacing. A
job thread of the service reads the process's progress, posts it as `campaign` events on the session's hub
and enters each run into the run registry as it finishes (source `campaign:<id>`, its figures, its
recording when recorded).

A job's folder `HILBENCH_DATA_DIR/campaigns/<id>/` is the campaign's output folder (results.parquet,
report.html, runs/<hash>/) with `job.json` and `campaign.yaml` beside, rewritten at every change, so the jobs
of earlier service lives are still listed. One left `starting` or `running` by a killed server is
`interrupted`: at the next start each result in its folder gets its registry row (a kill can come between
the two) and its report is written for the runs made; `resume` makes the rest, as `hilbench campaign` does
with the same output folder.

A campaign the service runs reads only the files a start request may (`server.campaign.spec.Confined`) and
opens only the CAN interfaces the operator allows (`server.service.can_access`).
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import queue
import re
import shutil
import threading
import traceback
from collections.abc import Collection
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

from server.campaign import store
from server.campaign.runner import (
    CAMPAIGN_COPY,
    CampaignProgress,
    CampaignResult,
    run_campaign,
    write_outputs,
)
from server.campaign.runs import RunSpec, describe_labels, expand_runs
from server.campaign.spec import CampaignSpec, Confined, load_campaign, parse_campaign
from server.errors import NotFound, UserInputError, bounded
from server.json_values import json_safe
from server.paths import CAMPAIGNS_DIR
from server.processes import die_with_parent
from server.service.can_access import DEFAULT_CAN_INTERFACES, IN_PROCESS, check_can_bus
from server.service.errors import Conflict
from server.service.frames import FrameHub
from server.service.live_run import SUMMARY_SIGNALS
from server.service.registry import RunRegistry, RunRow, new_run_id
from server.sim.scenarios.profiles import parse_yaml, read_yaml

log = logging.getLogger("hilbench.campaigns")

CAMPAIGN_ID = re.compile(r"^c[0-9]{8}-[0-9]{6}-[0-9a-f]{6}$")
JOB_FILE = "job.json"
REPORT_FILE = "report.html"
POSTED_YAML = Path("yaml")  # what messages about a posted document name: the request's field
ACTIVE = ("starting", "running")
RESUMABLE = ("interrupted", "stopped", "failed")
UNFINISHED_ROWS = ("running", "interrupted")  # a registry row added, its result not yet written in
MODELS_DIR = "models"  # in the data folder: the LOLIMOT turbo models a campaign of the service may name
INTERRUPTED = "the service stopped while it ran"
EVENT_KIND = "campaign"
# the campaign's phases as the job's status (its `done` and `stopped` phases end the job)
PHASE_STATUS = {"starting": "starting", "running": "running", "writing": "running"}
CAMPAIGN_NICE = 10  # the campaign's processes yield the cores to the session's thread when both want them
POLL_S = 0.5
_SPAWN = multiprocessing.get_context("spawn")  # a fresh interpreter: no copy of the service's threads


def campaign_names() -> list[str]:
    return sorted(p.stem for p in CAMPAIGNS_DIR.glob("*.yaml"))


def read_campaign(name: str | None, text: str | None, confined: Confined) -> tuple[CampaignSpec, str]:
    """The campaign of a request: a file of campaigns/ by name, or a posted YAML document (its messages
    name `yaml` and the key); either reads only the files `confined` allows. Returns it and its YAML."""
    if (name is None) == (text is None):
        raise UserInputError("give a campaign's name (a file of campaigns/) or its yaml, not both or neither")
    if name is not None:
        path = CAMPAIGNS_DIR / f"{name}.yaml"
        if not path.is_file():
            raise NotFound(f"name: no campaign {name!r}; campaigns are {', '.join(campaign_names())}")
        return load_campaign(str(path), confined), path.read_text(encoding="utf-8")
    return parse_campaign(parse_yaml(text, str(POSTED_YAML)), POSTED_YAML, confined), text


@dataclass
class CampaignJob:
    """One campaign run from the service: what it is, where it stands, what it came to."""

    id: str
    name: str
    source: str  # file:NAME or yaml
    out_dir: Path
    workers: int
    record: bool
    total: int
    created_at: str
    status: str = "starting"  # starting, running, finished, failed, stopped (interrupted: a past life's)
    progress: dict | None = None  # the runner's last CampaignProgress
    summary: dict | None = None
    error: str | None = None
    runs: list[str] = field(default_factory=list)  # its registry rows, in the order they finished

    def view(self) -> dict:
        return {"id": self.id, "name": self.name, "source": self.source, "out_dir": str(self.out_dir),
                "workers": self.workers, "record": self.record, "total": self.total,
                "created_at": self.created_at, "status": self.status, "progress": self.progress,
                "summary": self.summary, "error": self.error, "runs": list(self.runs)}

    def save(self) -> None:
        """job.json, whole or not at all."""
        partial = self.out_dir / f"{JOB_FILE}.partial"
        partial.write_text(json.dumps(json_safe(self.view()), indent=1), encoding="utf-8")
        os.replace(partial, self.out_dir / JOB_FILE)

    @classmethod
    def load(cls, path: Path) -> CampaignJob:
        fields = json.loads(path.read_text(encoding="utf-8"))
        fields["out_dir"] = Path(fields["out_dir"])
        return cls(**fields)


class CampaignJobs:
    """The service's campaigns: at most one running; every call is thread-safe. `can_interfaces` are the
    CAN interfaces the operator lets a campaign's runs open (`inprocess` always)."""

    def __init__(self, folder: Path, registry: RunRegistry, hub: FrameHub,
                 can_interfaces: Collection[str] = DEFAULT_CAN_INTERFACES) -> None:
        self.folder = folder
        self.registry = registry
        self.hub = hub
        self.can_interfaces = tuple(can_interfaces)
        self.confined = Confined(models=registry.data_dir / MODELS_DIR)
        self._lock = threading.Lock()
        self._jobs: dict[str, CampaignJob] = {}
        self._run_ids: dict[str, dict[str, str]] = {}  # a job's registry rows by run hash
        self._running: tuple[CampaignJob, threading.Thread, object] | None = None  # the job, its thread, stop
        folder.mkdir(parents=True, exist_ok=True)
        for path in sorted(folder.glob(f"*/{JOB_FILE}")):
            try:
                job = CampaignJob.load(path)
            except (OSError, ValueError, TypeError, KeyError):
                log.warning("campaign job %s not readable; left out", path)
                continue
            if job.status in ACTIVE:
                job.status = "interrupted"
            if job.status == "interrupted":
                self._recover(job)
            self._jobs[job.id] = job

    def submit(self, name: str | None, text: str | None, workers: int, record: bool) -> CampaignJob:
        """Check the campaign and start it in a job thread; Conflict while another one runs."""
        _check_workers(workers)
        spec, document = read_campaign(name, text, self.confined)
        runs = self._checked_runs(spec)  # every run checked before any is made
        with self._lock:
            self._refuse_while_running()
            campaign_id = "c" + new_run_id()[1:]
            out_dir = self.folder / campaign_id
            out_dir.mkdir(parents=True)
            (out_dir / CAMPAIGN_COPY).write_text(document, encoding="utf-8")
            job = CampaignJob(campaign_id, spec.name, f"file:{name}" if name is not None else "yaml", out_dir,
                              workers, record, len(runs),
                              datetime.now(UTC).isoformat(timespec="milliseconds"))
            self._jobs[job.id] = job
            self._run_ids[job.id] = {}
            self._start(job, spec, runs, f"started: {len(runs)} runs on {workers} workers")
        return job

    def resume(self, campaign_id: str, workers: int | None = None, record: bool | None = None) -> CampaignJob:
        """Make the runs an interrupted, stopped or failed campaign lacks, in its folder, on `workers`
        (default its own) and with `record` (likewise); the runs there are kept. Conflict while a campaign
        runs or when this one finished."""
        job = self.get(campaign_id)
        workers = job.workers if workers is None else _check_workers(workers)
        record = job.record if record is None else record
        self._refuse_resume(job)
        spec = self._spec_of(job)
        runs = self._checked_runs(spec)
        with self._lock:
            self._refuse_resume(job)
            self._rows(job)
            job.workers, job.record, job.total = workers, record, len(runs)
            job.status, job.progress, job.summary, job.error = "starting", None, None, None
            self._start(job, spec, runs, f"resumed: {len(runs)} runs on {workers} workers, "
                                         f"{len(job.runs)} of them made before")
        return job

    def list(self) -> list[CampaignJob]:
        """Every campaign, newest first."""
        with self._lock:
            return sorted(self._jobs.values(), key=lambda j: (j.created_at, j.id), reverse=True)

    def get(self, campaign_id: str) -> CampaignJob:
        with self._lock:
            job = self._jobs.get(campaign_id)
        if job is None:
            raise NotFound(f"no campaign {campaign_id!r}; GET /api/campaigns lists them")
        return job

    def report(self, campaign_id: str) -> Path:
        """The campaign's report.html, or Conflict while it has none."""
        job = self.get(campaign_id)
        path = job.out_dir / REPORT_FILE
        if job.status in ACTIVE or not path.is_file():
            raise Conflict(f"campaign {campaign_id} has no report yet (status {job.status}); it is written "
                           "when the campaign ends")
        return path

    def stop(self, campaign_id: str) -> CampaignJob:
        """Ask a running campaign to end after its runs in flight (the runs made so far are kept)."""
        job = self.get(campaign_id)
        with self._lock:
            running = self._running
        if running is None or running[0] is not job:
            raise Conflict(f"campaign {campaign_id} is not running (status {job.status})")
        running[2].set()
        return job

    def shutdown(self, timeout_s: float = 120.0) -> None:
        """Stop the running campaign and wait for it (its cluster closed, its report written)."""
        with self._lock:
            running = self._running
        if running is not None:
            running[2].set()
            running[1].join(timeout_s)

    # --- checks, starts and recovery ---------------------------------------------------------------------
    def _checked_runs(self, spec: CampaignSpec) -> dict[str, RunSpec]:
        """Every run of the campaign by hash, checked, each on a CAN bus the operator allows."""
        runs = {run.hash: run for run in expand_runs(spec)}
        for run in runs.values():
            check_can_bus(f"{spec.path}: run {describe_labels(run.labels)}: bus",
                          str(run.profile.get("bus", IN_PROCESS)), self.can_interfaces)
        return runs

    def _refuse_while_running(self) -> None:
        if self._running is not None:
            raise Conflict(f"campaign {self._running[0].id} is running; one campaign at a time "
                           f"(POST /api/campaigns/{self._running[0].id}/stop to end it)")

    def _refuse_resume(self, job: CampaignJob) -> None:
        self._refuse_while_running()
        if job.status not in RESUMABLE:
            raise Conflict(f"campaign {job.id} is {job.status}: only an interrupted, stopped or failed "
                           "campaign can be resumed")

    def _start(self, job: CampaignJob, spec: CampaignSpec, runs: dict[str, RunSpec], detail: str) -> None:
        """Start the job's thread (with the lock held): one campaign at a time."""
        job.save()
        stop = _SPAWN.Event()
        thread = threading.Thread(target=self._run, args=(job, spec, runs, stop),
                                  name=f"hilbench-campaign-{job.id}", daemon=True)
        self._running = (job, thread, stop)
        self._event(job, detail)  # before the thread's own
        thread.start()

    def _spec_of(self, job: CampaignJob) -> CampaignSpec:
        """The campaign as the job started it (its campaign.yaml), reading what a request may."""
        path = job.out_dir / CAMPAIGN_COPY
        return replace(parse_campaign(read_yaml(path), path, self.confined), name=job.name)

    def _rows(self, job: CampaignJob) -> dict[str, RunRow]:
        """The job's registry rows by run hash, oldest first; its `runs` made to list them."""
        rows = {row.spec.get("hash"): row for row in reversed(self.registry.list())
                if row.source == f"campaign:{job.id}"}
        self._run_ids[job.id] = {run_hash: row.id for run_hash, row in rows.items()}
        job.runs = [row.id for row in rows.values()]
        return rows

    def _recover(self, job: CampaignJob) -> None:
        """An interrupted campaign made whole as far as its folder goes: each result there with its
        registry row, its report written for the runs made. One that cannot be read again stays as it is
        and says why (the service starts all the same)."""
        try:
            rows = self._rows(job)
            results = store.load_results(job.out_dir)
            unregistered = [h for h in results if h not in rows or rows[h].status in UNFINISHED_ROWS]
            made = len(results)
            if unregistered or not (job.out_dir / REPORT_FILE).is_file():
                spec = self._spec_of(job)
                runs = {run.hash: run for run in expand_runs(spec)}
                for run_hash in unregistered:
                    if run_hash in runs:
                        self._register(job, runs[run_hash])
                made = len(set(results) & set(runs))
                write_outputs(job.out_dir, spec, list(runs.values()), results,
                              {"runs made": made, "interrupted": f"{INTERRUPTED}; POST /api/campaigns/"
                                                                 f"{job.id}/resume makes the rest"})
            job.error = (f"{INTERRUPTED} ({made} of {job.total} runs made); POST /api/campaigns/"
                         f"{job.id}/resume makes the rest")
        except Exception as exc:  # one campaign's folder, never the service's start
            log.warning("campaign %s not recovered\n%s", job.id, traceback.format_exc())
            job.error = bounded(f"{INTERRUPTED}; not recovered: {type(exc).__name__}: {exc}")
        job.save()

    # --- the job thread ---------------------------------------------------------------------------------
    def _run(self, job: CampaignJob, spec: CampaignSpec, runs: dict[str, RunSpec], stop) -> None:
        messages = _SPAWN.Queue()
        process = _SPAWN.Process(target=campaign_process, name=f"hilbench-campaign-{job.id}",
                                 args=(spec, job.out_dir, job.workers, job.record, messages, stop))
        end: tuple[str, dict | None, str | None] = ("failed", None, "the campaign did not start")
        try:
            process.start()
            while True:
                try:
                    kind, value = messages.get(timeout=POLL_S)
                except queue.Empty:
                    if not process.is_alive():
                        raise RuntimeError(f"the campaign process ended without a result "
                                           f"(exit code {process.exitcode})") from None
                    continue
                if kind == "progress":
                    self._progress(job, runs, value)
                    continue
                end = (("failed", None, value) if kind == "error" else
                       ("stopped" if value["stopped"] else "finished", value, None))
                break
        except Exception as exc:  # the job's end, told to its clients, never the service's
            log.error("campaign %s failed\n%s", job.id, traceback.format_exc())
            end = ("failed", None, f"{type(exc).__name__}: {exc}")
        finally:
            with self._lock:  # its end and the next campaign's chance at once
                job.status, job.summary, job.error = end
                job.error = None if job.error is None else bounded(job.error)
                self._running = None
            job.save()
            if job.error is not None:
                self._event(job, f"failed: {job.error}")
            else:
                counts = ", ".join(f"{n} {o}" for o, n in job.summary["outcomes"].items())
                self._event(job, f"{job.status}: {counts}")
            process.join()

    def _progress(self, job: CampaignJob, runs: dict[str, RunSpec], p: CampaignProgress) -> None:
        if p.last is not None:
            self._register(job, runs[p.last["hash"]])
        job.progress = {"phase": p.phase, "done": p.done, "failed": p.failed, "total": p.total,
                        "elapsed_s": p.elapsed_s, "eta_s": p.eta_s, "last": p.last}
        job.status = PHASE_STATUS.get(p.phase, job.status)
        job.save()
        self._event(job, f"{p.done}/{p.total} done, {p.failed} failed ({p.phase})")

    def _register(self, job: CampaignJob, run: RunSpec) -> None:
        """The finished run as a registry row (its own, or the one it had when made again), with its
        figures and (when recorded) its recording."""
        folder = store.run_dir(job.out_dir, run.hash)
        result_file = folder / store.RESULT_FILE
        result = (json.loads(result_file.read_text(encoding="utf-8")) if result_file.is_file()
                  else {"outcome": "error", "message": "the cluster lost the run (made again on a rerun)"})
        ids = self._run_ids.setdefault(job.id, {})
        run_id = ids.get(run.hash)
        if run_id is None:
            run_id = ids[run.hash] = new_run_id(salt=run.hash)
            spec = {"campaign": job.id, "hash": run.hash, "run": describe_labels(run.labels),
                    "command": run.command(folder / store.PROFILE_FILE), **run.spec()}
            self.registry.add(run_id, f"campaign:{job.id}", str(run.labels["truck"]), spec)
            job.runs.append(run_id)
        recording = None
        if result.get("recording"):
            target = self.registry.run_dir(run_id)
            target.mkdir(parents=True, exist_ok=True)
            recording = str(_link_or_copy(folder / store.RECORDING_FILE, target / store.RECORDING_FILE))
        self.registry.update(run_id, status=registry_status(result),
                             duration_s=float(result.get("simulated_time_s") or 0.0),
                             summary=run_summary(result), recording=recording)

    def _event(self, job: CampaignJob, detail: str) -> None:
        """A `campaign` event on the hub (no run's: run_id empty, time_s the job's wall seconds so far)."""
        elapsed = job.progress.get("elapsed_s", 0.0) if job.progress else 0.0
        self.hub.add_event("", float(elapsed), EVENT_KIND, job.id, detail)


def _check_workers(workers: int) -> int:
    cores = os.cpu_count() or 1
    if not 1 <= workers <= cores:
        raise UserInputError(f"workers must be within [1, {cores}] (the CPU count), got {workers}")
    return workers


def campaign_process(spec: CampaignSpec, out_dir: Path, workers: int, record: bool, messages, stop) -> None:
    """A campaign in this (spawned) process: ("progress", CampaignProgress) as it goes, then ("done", its
    summary) or ("error", why) on `messages`; `stop` set ends it after the runs in flight."""
    die_with_parent()
    os.nice(CAMPAIGN_NICE)  # the Dask workers this process starts inherit it
    try:
        result = run_campaign(spec, out_dir, scheduler=None, workers=workers,
                              progress=lambda p: messages.put(("progress", p)), record=record, stop=stop)
    except UserInputError as exc:
        messages.put(("error", str(exc)))
    except Exception as exc:
        log.error("campaign in %s failed\n%s", out_dir, traceback.format_exc())
        messages.put(("error", f"{type(exc).__name__}: {exc}"))
    else:
        messages.put(("done", campaign_summary(result)))


def registry_status(result: dict) -> str:
    """How the run ended, in the registry's words: `finished` (its verdict in the summary's `passed`),
    `failed` when it left physics (the loop's message), `error` when it could not be made."""
    if result["outcome"] == "error":
        return "error"
    return "failed" if result["outcome"] == "failed" and result.get("message") else "finished"


def run_summary(result: dict) -> dict:
    """A campaign run's figures as the registry keeps a live run's (`LiveRun.summary`): final values,
    DTCs, expectations, the verdict and the trip summary of `hilbench run --json`, with the outcome."""
    final = result.get("final", {})
    expectations = result.get("expectations", [])
    return json_safe({
        "outcome": result["outcome"], "message": result.get("message", ""),
        "time_s": final.get("time_s", result.get("simulated_time_s")),
        "final": {name: final[name] for name in SUMMARY_SIGNALS if name in final},
        "dtcs": len(result.get("dtcs", [])), "dtc_records": result.get("dtcs", []),
        "expectations": expectations,
        "passed": result["outcome"] == "passed",
        "trip": result.get("trip"),
        "observed": result.get("observed", {}), "wall_time_s": result.get("wall_time_s"),
    })


def campaign_summary(result: CampaignResult) -> dict:
    """What a finished (or stopped) campaign came to, for GET /api/campaigns/{id}."""
    summary = result.summary()
    return json_safe({key: summary[key] for key in ("campaign", "out", "results", "report", "runs", "ran",
                                                    "outcomes", "passed", "stopped", "wall_time_s",
                                                    "failures")})


def _link_or_copy(source: Path, target: Path) -> Path:
    """A hard link where the two folders share a file system (no second copy), else a copy."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)
    return target
