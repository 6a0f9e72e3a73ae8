"""`hilbench campaign FILE`: a test campaign (campaigns/*.yaml) on Dask, on this machine or on a running
cluster, resumable in its output folder, with results.parquet and report.html; a progress bar on stderr."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from server.commands.args import int_in
from server.errors import UserInputError
from server.json_values import json_safe

SCHEDULER_ADDRESS = re.compile(r"^([a-z]+://)?[\w.\-\[\]:]+:\d+$")


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("campaign", help="run a test campaign on Dask (locally or on a cluster), "
                                               "resumable, with a results table and a report")
    parser.add_argument("file", help="campaign name in campaigns/ or a YAML path")
    parser.add_argument("--scheduler", default="local",
                        help="local (a Dask LocalCluster on this machine, the default) or the address of a "
                             "running Dask scheduler, e.g. tcp://host:8786")
    parser.add_argument("--workers", type=int_in(1, 256),
                        help="worker processes of the local cluster (default: one per core)")
    parser.add_argument("--out", help="output folder (default HILBENCH_DATA_DIR/campaigns/NAME); a rerun "
                                      "with the same folder makes only the runs not there yet")
    parser.add_argument("--record", action="store_true",
                        help="keep each run's recording (runs/HASH/recording.mf4 in the output folder)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.campaign.runner import run_campaign
    from server.campaign.spec import load_campaign
    from server.paths import data_dir

    if args.scheduler != "local" and not SCHEDULER_ADDRESS.match(args.scheduler):
        raise UserInputError(f"--scheduler must be local or a Dask scheduler address such as "
                             f"tcp://host:8786, got {args.scheduler!r}")
    spec = load_campaign(args.file)
    out = Path(args.out) if args.out else data_dir() / "campaigns" / spec.name
    bar = ProgressBar()
    try:
        result = run_campaign(spec, out, scheduler=args.scheduler, workers=args.workers, progress=bar,
                              record=args.record)
    except KeyboardInterrupt:
        bar.close()
        print(f"hilbench campaign: interrupted; the runs made so far are in {out}, and the same command "
              "makes the rest", file=sys.stderr)
        return 130
    finally:
        bar.close()
    if args.json:
        json.dump(json_safe(result.summary()), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        on = "nothing to run" if result.cluster is None else f"{result.cluster.workers} Dask workers"
        outcomes = ", ".join(f"{n} {outcome}" for outcome, n in result.outcomes.items())
        print(f"{result.name}: {result.runs} runs ({result.ran} made now, {result.skipped} already there) "
              f"on {on}: {outcomes}")
        for failure in result.failures:
            print(f"{failure['outcome'].upper()} {failure['run']}: {failure['message']}")
        print(f"results: {result.results_path}\nreport:  {result.report_path}")
    return 0 if result.passed else 1


class ProgressBar:
    """The campaign's progress on stderr: what starts, the dashboard's address, then a bar with the runs
    done, failed and the time left (on a terminal; elsewhere, as a log, a line every LOG_EVERY_S)."""

    LOG_EVERY_S = 10.0

    def __init__(self) -> None:
        self.bar = None
        self.dashboard_shown = False
        self.logged_at = -math.inf

    def __call__(self, progress) -> None:
        from tqdm import tqdm

        if progress.phase == "starting":
            todo = progress.total - progress.skipped
            print(f"{progress.total} runs, {progress.skipped} already there"
                  + (f"; starting Dask workers for {todo} (each loads the kernels once: minutes when "
                     "they were never compiled on this machine)" if todo else ""),
                  file=sys.stderr, flush=True)
        if progress.dashboard and not self.dashboard_shown:
            self.dashboard_shown = True
            print(f"Dask dashboard: {progress.dashboard}", file=sys.stderr, flush=True)
        if progress.phase != "running":
            self.close()
            return
        left = "?" if progress.eta_s is None else f"{progress.eta_s:.0f} s"
        status = f"{progress.failed} failed, {left} left"
        if not sys.stderr.isatty():
            if progress.elapsed_s - self.logged_at >= self.LOG_EVERY_S or progress.done == progress.total:
                self.logged_at = progress.elapsed_s
                print(f"{progress.done}/{progress.total} runs, {status}", file=sys.stderr, flush=True)
            return
        if self.bar is None:
            self.bar = tqdm(total=progress.total, initial=progress.skipped, unit="run", file=sys.stderr,
                            bar_format="{percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} runs "
                                       "[{elapsed}{postfix}]")
        self.bar.n = progress.done
        self.bar.set_postfix_str(status)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
