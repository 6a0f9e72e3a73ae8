"""`hilbench warmup`: every kernel compiled into numba's cache (or loaded from it) up front, for images,
CI and a campaign's workers, so that no run waits for the compiler."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict

from server.commands.kernels import compile_kernels


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("warmup", help="compile every kernel into numba's cache now (first run only)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.sim import warmup

    report = compile_kernels() or warmup.warm_up()  # a warm cache: every kernel loaded
    if args.json:
        json.dump(report_json(report), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"{len(report.kernels)} kernels ready in {report.total_s:.1f} s: {report.compiled} compiled, "
              f"{len(report.kernels) - report.compiled} loaded from the cache {report.cache_dir}")
    return 0


def report_json(report) -> dict:
    """A `warmup.WarmUpReport` as JSON: totals, then every kernel in the order it became ready."""
    return {"total_s": report.total_s, "compiled": report.compiled, "cache_dir": report.cache_dir,
            "kernels": [asdict(kernel) for kernel in report.kernels], "extra": list(report.extra)}
