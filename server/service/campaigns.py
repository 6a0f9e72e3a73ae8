"""Test campaigns run from the service: one at a time, `server.campaign.runner.run_campaign` in a process of
its own (its Dask client, scheduler and LocalCluster workers with it), niced, so that neither their CPU nor
their Python work (the client keeps each result) competes with the live session's thread and its pacing. A
job thread of the service reads the process's progress, posts it as `campaign` events on the session's hub
and enters each run into the run registry as it finishes (source `campaign:<id>`, its figures, its
recording when recorded).

A job's folder `HILBENCH_DATA_DIR/campaigns/<id>/` is the campaign's output folder (results.parquet,
report.html, runs/<hash>/) with `job.json` beside, rewritten at every change, so the jobs of earlier service
lives are still listed (one left `starting` or `running` by a killed server shows as `interrupted`).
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
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import yaml

from server.campaign import store
from server.campaign.runner import CampaignProgress, CampaignResult, run_campaign
from server.campaign.runs import RunSpec, describe_labels, expand_runs
from server.campaign.spec import CampaignSpec, load_campaign, parse_campaign
from server.errors import UserInputError
from server.json_values import json_safe
from server.paths import CAMPAIGNS_DIR
from server.processes import die_with_parent
from server.service.errors import Conflict
from server.service.frames import FrameHub
from server.service.live_run import SUMMARY_SIGNALS
from server.service.registry import RunRegistry, new_run_id
from server.service.specs import NotFound

log = logging.getLogger("hilbench.campaigns")

CAMPAIGN_ID = re.compile(r"^c[0-9]{8}-[0-9]{6}-[0-9a-f]{6}$")
JOB_FILE = "job.json"
REPORT_FILE = "report.html"
POSTED_YAML = Path("yaml")  # what messages about a posted document name: the request's field
ACTIVE = ("starting", "running")
EVENT_KIND = "campaign"
# the campaign's phases as the job's status (its `done` and `stopped` phases end the job)
PHASE_STATUS = {"starting": "starting", "running": "running", "writing": "running"}
CAMPAIGN_NICE = 10  # the campaign's processes yield the cores to the session's thread when both want them
POLL_S = 0.5
_SPAWN = multiprocessing.get_context("spawn")  # a fresh interpreter: no copy of the service's threads


def campaign_names() -> list[str]:
    return sorted(p.stem for p in CAMPAIGNS_DIR.glob("*.yaml"))


def read_campaign(name: str | None, text: str | None) -> tuple[CampaignSpec, str]:
    """The campaign of a request: a file of campaigns/ by name, or a posted YAML document (its messages
    name `yaml` and the key; relative paths in it are relative to the server's working folder, so such a
    document names profiles and presets, `vecto:` files or absolute paths). Returns it and its YAML."""
    if (name is None) == (text is None):
        raise UserInputError("give a campaign's name (a file of campaigns/) or its yaml, not both or neither")
    if name is not None:
        path = CAMPAIGNS_DIR / f"{name}.yaml"
        if not path.is_file():
            raise NotFound(f"name: no campaign {name!r}; campaigns are {', '.join(campaign_names())}")
        return load_campaign(str(path)), path.read_text(encoding="utf-8")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        where = getattr(exc, "problem_mark", None)
        line = f" at line {where.line + 1}, column {where.column + 1}" if where is not None else ""
        raise UserInputError(f"yaml: not a YAML document{line}: {getattr(exc, 'problem', exc)}") from None
    return parse_campaign(doc, POSTED_YAML), text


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
    """The service's campaigns: at most one running; every call is thread-safe."""

    def __init__(self, folder: Path, registry: RunRegistry, hub: FrameHub) -> None:
        self.folder = folder
        self.registry = registry
        self.hub = hub
        self._lock = threading.Lock()
        self._jobs: dict[str, CampaignJob] = {}
        self._running: tuple[CampaignJob, threading.Thread, object] | None = None  # the job, its thread, stop
        folder.mkdir(parents=True, exist_ok=True)
        for path in sorted(folder.glob(f"*/{JOB_FILE}")):
            try:
                job = CampaignJob.load(path)
            except (OSError, ValueError, TypeError, KeyError):
                log.warning("campaign job %s not readable; left out", path)
                continue
            if job.status in ACTIVE:
                job.status, job.error = "interrupted", "the service stopped while it ran"
                job.save()
            self._jobs[job.id] = job

    def submit(self, name: str | None, text: str | None, workers: int, record: bool) -> CampaignJob:
        """Check the campaign and start it in a job thread; Conflict while another one runs."""
        cores = os.cpu_count() or 1
        if not 1 <= workers <= cores:
            raise UserInputError(f"workers must be within [1, {cores}] (the CPU count), got {workers}")
        spec, document = read_campaign(name, text)
        runs = {run.hash: run for run in expand_runs(spec)}  # every run checked before any is made
        with self._lock:
            if self._running is not None:
                raise Conflict(f"campaign {self._running[0].id} is running; one campaign at a time "
                               f"(POST /api/campaigns/{self._running[0].id}/stop to end it)")
            campaign_id = "c" + new_run_id()[1:]
            out_dir = self.folder / campaign_id
            out_dir.mkdir(parents=True)
            (out_dir / "campaign.yaml").write_text(document, encoding="utf-8")
            job = CampaignJob(campaign_id, spec.name, f"file:{name}" if name is not None else "yaml", out_dir,
                              workers, record, len(runs),
                              datetime.now(UTC).isoformat(timespec="milliseconds"))
            job.save()
            stop = _SPAWN.Event()
            thread = threading.Thread(target=self._run, args=(job, spec, runs, stop),
                                      name=f"hilbench-campaign-{campaign_id}", daemon=True)
            self._jobs[job.id] = job
            self._running = (job, thread, stop)
            self._event(job, f"started: {len(runs)} runs on {workers} workers")  # before the thread's own
            thread.start()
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
        """The finished run as a registry row, with its figures and (when recorded) its recording."""
        folder = store.run_dir(job.out_dir, run.hash)
        result_file = folder / store.RESULT_FILE
        result = (json.loads(result_file.read_text(encoding="utf-8")) if result_file.is_file()
                  else {"outcome": "error", "message": "the cluster lost the run (made again on a rerun)"})
        run_id = new_run_id(salt=run.hash)
        spec = {"campaign": job.id, "hash": run.hash, "run": describe_labels(run.labels),
                "command": run.command(folder / store.PROFILE_FILE), **run.spec()}
        self.registry.add(run_id, f"campaign:{job.id}", str(run.labels["truck"]), spec)
        recording = None
        if result.get("recording"):
            target = self.registry.run_dir(run_id)
            target.mkdir(parents=True, exist_ok=True)
            recording = str(_link_or_copy(folder / store.RECORDING_FILE, target / store.RECORDING_FILE))
        self.registry.update(run_id, status=registry_status(result),
                             duration_s=float(result.get("simulated_time_s") or 0.0),
                             summary=run_summary(result), recording=recording)
        job.runs.append(run_id)

    def _event(self, job: CampaignJob, detail: str) -> None:
        """A `campaign` event on the hub (no run's: run_id empty, time_s the job's wall seconds so far)."""
        elapsed = job.progress.get("elapsed_s", 0.0) if job.progress else 0.0
        self.hub.add_event("", float(elapsed), EVENT_KIND, job.id, detail)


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
