"""`hilbench replay RUN_ID`: rerun a recorded session from its command log and compare it bit for bit."""

from __future__ import annotations

import argparse
import json
import sys


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("replay", help="rerun a recorded run from its command log and compare it")
    parser.add_argument("run_id", help="a run id of the registry (GET /api/runs, the cockpit's Runs panel)")
    parser.add_argument("--out", help="write the replayed recording to this .mf4 or .csv file")
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.paths import data_dir
    from server.service.registry import RunRegistry, check_run_id
    from server.service.replay import replay_run

    result = replay_run(RunRegistry(data_dir()), check_run_id(args.run_id), args.out)
    if args.json:
        json.dump(result.as_dict(), sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif result.identical:
        print(f"run {result.run_id}: replayed {result.simulated_s:g} s with {result.commands} commands; "
              f"{result.signals} signals x {result.rows} rows identical to the recording, bit for bit")
    else:
        print(f"run {result.run_id}: replay differs from the recording: {result.first_difference}")
    return 0 if result.identical else 1
