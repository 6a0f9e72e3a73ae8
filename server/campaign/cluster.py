"""The Dask side of a campaign: a LocalCluster of worker processes on 127.0.0.1 (one thread each, as many as
cores) or a running cluster at an address, each worker loading the kernels once as it joins, and the runs
as tasks keyed by their hash; a worker that dies has its runs made again on another (Dask's own retry)."""

from __future__ import annotations

import asyncio
import importlib.util
import logging
import os
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from distributed import Client, LocalCluster, WorkerPlugin, wait

from server.campaign.execute import execute_run
from server.campaign.runs import RunSpec
from server.errors import UserInputError
from server.sim.warmup import warm_up

LOCAL = "local"
CONNECT_TIMEOUT_S = 10
WORKERS_MAX = 256
POLL_S = 0.5


class CampaignStopped(Exception):
    """The campaign was asked to stop; the runs finished so far are kept."""


def warm_up_kernels() -> float:
    """Compile (or load from the cache) the closed loop's kernels; returns seconds. Workers starting together
    on a cold cache compile once: server.sim.warmup holds a file lock in the cache folder."""
    return warm_up(workloads=["closed loop"]).total_s


class KernelWarmUp(WorkerPlugin):
    """Each worker loads the kernels once as it starts (and again after a restart), before its first run;
    in a thread, so that the worker keeps answering its scheduler while a cold cache compiles for minutes."""

    name = "hilbench-kernel-warm-up"

    async def setup(self, worker) -> None:
        worker.hilbench_warm_up_s = await asyncio.get_running_loop().run_in_executor(None, warm_up_kernels)


@dataclass(frozen=True)
class ClusterInfo:
    """What the campaign ran on."""

    scheduler: str
    workers: int
    dashboard: str | None
    warm_up_s: tuple[float, ...]


def check_cluster_options(scheduler: str | None, workers: int | None) -> None:
    """A worker count only for the local cluster, and within range."""
    if scheduler not in (None, LOCAL) and workers is not None:
        raise UserInputError("--workers: only for the local cluster (a running cluster has its own workers)")
    if workers is not None and not 1 <= workers <= WORKERS_MAX:
        raise UserInputError(f"--workers must be within [1, {WORKERS_MAX}], got {workers}")


@contextmanager
def open_cluster(scheduler: str | None, workers: int | None) -> Iterator[tuple[Client, ClusterInfo]]:
    """A client on a new LocalCluster (`scheduler` None or `local`) or on the running cluster at
    `scheduler` (tcp://host:port), with every worker warmed up; closed (the local cluster stopped) after."""
    check_cluster_options(scheduler, workers)
    local = scheduler in (None, LOCAL)
    cluster = None
    if local:
        # the scheduler's HTTP server (the dashboard where bokeh is installed) on a free loopback port too
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               host="127.0.0.1", scheduler_port=0, dashboard_address="127.0.0.1:0",
                               silence_logs=logging.ERROR)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise UserInputError(f"--scheduler: cannot reach a Dask scheduler at {scheduler!r} within "
                                 f"{CONNECT_TIMEOUT_S} s ({exc})") from None
    try:
        try:
            client.register_plugin(KernelWarmUp())
        except Exception as exc:  # a worker without the bench installed cannot even unpickle the plugin
            raise UserInputError(f"--scheduler: the workers at {client.scheduler.address} cannot load the "
                                 f"bench's kernels (is hilbench installed beside them?): "
                                 f"{type(exc).__name__}: {exc}") from None
        warm = client.run(lambda dask_worker: getattr(dask_worker, "hilbench_warm_up_s", float("nan")))
        if not warm:
            raise UserInputError(f"--scheduler: the Dask cluster at {scheduler} has no workers")
        yield client, ClusterInfo(client.scheduler.address, len(warm), _dashboard(client),
                                  tuple(warm[k] for k in sorted(warm)))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _dashboard(client: Client) -> str | None:
    """The dashboard's address where the scheduler serves one (its HTTP server always runs; the dashboard
    only where bokeh is installed beside the scheduler)."""
    services = client.scheduler_info().get("services", {})
    if "dashboard" not in services or not client.run_on_scheduler(_has_bokeh):
        return None
    return client.dashboard_link


def _has_bokeh() -> bool:
    return importlib.util.find_spec("bokeh") is not None


def run_tasks(client: Client, runs: list[RunSpec], plot: tuple[str, ...], record: bool,
              on_result: Callable[[RunSpec, dict], None], stop: threading.Event | None = None) -> None:
    """Every run as a task keyed by its hash; `on_result(run, result)` as each finishes, in the order they
    finish. A run whose workers kept dying gets an error result marked `transient` (made again on a rerun)."""
    futures = {client.submit(execute_run, run.spec(), run.hash, plot, record, key=f"hilbench-run-{run.hash}",
                             pure=False): run for run in runs}
    pending = set(futures)
    try:
        while pending:
            if stop is not None and stop.is_set():
                raise CampaignStopped()
            try:
                done, pending = wait(pending, timeout=POLL_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                continue
            for future in done:
                run = futures.pop(future)  # dropping the future lets the cluster forget the result
                try:
                    result = future.result()
                except Exception as exc:  # KilledWorker and the like: the cluster's failure, not the run's
                    result = {"hash": run.hash, "outcome": "error", "transient": True,
                              "message": f"{type(exc).__name__}: {exc}", "wall_time_s": float("nan")}
                on_result(run, result)
    finally:
        if pending:
            client.cancel(list(pending))
