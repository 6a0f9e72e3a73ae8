"""`hilbench bench campaign`: a 40-run campaign of 20 s closed-loop runs on a LocalCluster of one worker
and of two, side by side in one call: throughput, the speed-up of two workers over one, Dask's overhead
per run against the run's own time, the client's CPU per run in the run phase (scheduler, nannies and the
results it keeps, all in this process, which shares the cores with the workers), and whether both made the
same results table."""

from __future__ import annotations

import json
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from server.campaign.results import comparable, read_results
from server.campaign.runner import run_campaign
from server.campaign.spec import parse_campaign

BENCH_CAMPAIGN = {
    "name": "bench_campaign",
    "description": "the full-power acceleration for 20 s at 5 payloads x 4 gradient offsets x 2 seeds",
    "base": {"profile": "full_power_acceleration_40t", "duration_s": 20, "expectations": []},
    "matrix": {"params": {"payload_kg": [5000, 10000, 15000, 20000, 25400],
                          "road_gradient_offset_pct": [-1, 0, 1, 2]}, "seeds": [1, 2]},
}
WORKER_COUNTS = (1, 2)
TARGET_SPEEDUP = 1.7
TARGET_OVERHEAD_PCT = 5.0


def run_campaign_bench(progress: Callable[[str], None] | None = None) -> dict:
    """The bench campaign on one worker, then on two, each into a fresh folder; the figures of both."""
    spec = parse_campaign(BENCH_CAMPAIGN, Path("bench campaign"))
    rows, configurations = {}, []
    with tempfile.TemporaryDirectory(prefix="hilbench-bench-campaign-") as folder:
        for workers in WORKER_COUNTS:
            if progress is not None:
                progress(f"the bench campaign on {workers} worker(s)")
            out = Path(folder) / f"workers_{workers}"
            result = run_campaign(spec, out, workers=workers)
            rows[workers] = comparable(read_results(out))
            mean_run_s = result.run_time_s / result.ran
            overhead_s = (workers * result.run_phase_s - result.run_time_s) / result.ran
            configurations.append({
                "workers": workers, "runs": result.ran, "run_phase_s": result.run_phase_s,
                "runs_per_s": result.ran / result.run_phase_s, "mean_run_s": mean_run_s,
                "overhead_per_run_s": overhead_s, "overhead_pct": 100.0 * overhead_s / mean_run_s,
                "start_and_warm_up_s": result.wall_time_s - result.run_phase_s,
                "warm_up_s": list(result.cluster.warm_up_s), "outcomes": result.outcomes,
                "client_cpu_per_run_s": result.client_cpu_s / result.ran,
            })
    one, two = configurations
    return {
        "campaign": BENCH_CAMPAIGN["description"],
        "simulated_s_per_run": BENCH_CAMPAIGN["base"]["duration_s"],
        "configurations": configurations,
        "speedup": two["runs_per_s"] / one["runs_per_s"], "target_speedup": TARGET_SPEEDUP,
        "target_overhead_pct": TARGET_OVERHEAD_PCT,
        "same_results": rows[1] == rows[2],
    }


def format_campaign_bench(summary: dict) -> str:
    """The figures as a table."""
    lines = [f"{summary['campaign']}, {summary['simulated_s_per_run']:g} s simulated each",
             f"{'workers':>8}{'runs':>6}{'wall s':>9}{'runs/s':>9}{'run s':>9}{'Dask s/run':>12}"
             f"{'overhead':>10}{'start s':>9}{'client cpu s/run':>18}"]
    for c in summary["configurations"]:
        lines.append(f"{c['workers']:>8}{c['runs']:>6}{c['run_phase_s']:>9.2f}{c['runs_per_s']:>9.2f}"
                     f"{c['mean_run_s']:>9.3f}{c['overhead_per_run_s']:>12.4f}{c['overhead_pct']:>9.1f}%"
                     f"{c['start_and_warm_up_s']:>9.1f}{c['client_cpu_per_run_s']:>18.4f}")
    lines += [f"speed-up of 2 workers over 1: {summary['speedup']:.2f} "
              f"(target >= {summary['target_speedup']:g})",
              f"Dask's overhead per run: target < {summary['target_overhead_pct']:g} % of the run's own time",
              f"same results table on 1 and 2 workers: {'yes' if summary['same_results'] else 'NO'}"]
    return "\n".join(lines)


def run_campaign_bench_command(as_json: bool) -> int:
    """`hilbench bench campaign [--json]`: the figures on stdout; exit 1 when a target is missed."""
    summary = run_campaign_bench(None if as_json else (lambda text: print(f"... {text}", file=sys.stderr,
                                                                          flush=True)))
    if as_json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_campaign_bench(summary))
    two = summary["configurations"][-1]
    met = (summary["speedup"] >= TARGET_SPEEDUP and two["overhead_pct"] < TARGET_OVERHEAD_PCT
           and summary["same_results"])
    return 0 if met else 1
