"""`hilbench demo reset-integrator|latch`: the source's two worked examples, theory against each method."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from server.commands.args import float_in
from server.commands.kernels import compile_kernels
from server.errors import UserInputError

POSITIVE = float_in(0.0, lo_open=True)


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("demo", help="run the source's examples: reset walk and latch")
    examples = parser.add_subparsers(dest="example", metavar="EXAMPLE")
    examples.required = True

    reset = examples.add_parser(
        "reset-integrator", help="self-resetting integrator: the reset walk of conventional methods"
    )
    reset.add_argument("--input", type=POSITIVE, default=1.0, help="constant input, > 0 (default 1.0)")
    reset.add_argument(
        "--threshold", type=POSITIVE, default=0.505, help="reset threshold, > 0 (default 0.505)"
    )
    reset.add_argument("--step", type=POSITIVE, default=0.01, help="fixed step in s, > 0 (default 0.01)")
    reset.add_argument(
        "--duration", type=POSITIVE, default=10.0, help="simulated time in s, > 0 (default 10)"
    )
    reset.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    reset.add_argument("--rrd", type=Path, metavar="PATH", help="also write every trace to a Rerun file")
    reset.set_defaults(func=run_reset_integrator)

    latch = examples.add_parser(
        "latch", help="ramp latched when it reaches a level: compensated vs conventional"
    )
    latch.add_argument("--slope", type=POSITIVE, default=1.0, help="ramp slope per s, > 0 (default 1.0)")
    latch.add_argument("--level", type=POSITIVE, default=1.675, help="latch level, > 0 (default 1.675)")
    latch.add_argument("--step", type=POSITIVE, default=0.01, help="fixed step in s, > 0 (default 0.01)")
    latch.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    latch.add_argument("--rrd", type=Path, metavar="PATH", help="also write every trace to a Rerun file")
    latch.set_defaults(func=run_latch)


def _check_rrd(path: Path | None, step_s: float) -> None:
    """The recording's directory must exist and its timeline (whole ns) must resolve the step."""
    if path is None:
        return
    if not path.parent.is_dir():
        raise UserInputError(f"--rrd: directory {path.parent} does not exist")
    if step_s < 1e-9:
        raise UserInputError(
            f"--step must be >= 1e-09 s with --rrd (the timeline counts whole ns), got {step_s:g}"
        )


def run_reset_integrator(args: argparse.Namespace) -> int:
    from server.demos import reset_integrator as demo_module

    _check_rrd(args.rrd, args.step)
    compile_kernels(["event blocks"])
    demo = demo_module.run_reset_integrator_demo(args.input, args.threshold, args.step, args.duration)
    if args.rrd is not None:
        from server.viz.rerun_file import seconds_to_ns, write_rrd

        signals: dict[str, np.ndarray | tuple[np.ndarray, np.ndarray]] = {
            "/demo/reset_integrator/theoretical": demo_module.theoretical_trace(demo),
        }
        signals.update({f"/demo/reset_integrator/{name}": run.output for name, run in demo.methods.items()})
        write_rrd(
            args.rrd,
            seconds_to_ns(demo.time_s),
            signals,
            application_id="hilbench_demo_reset_integrator",
            windows_ns=demo_module.beginning_and_end_ns(demo),
        )
    print(json.dumps(demo.summary()) if args.json else demo_module.format_table(demo))
    return 0


def run_latch(args: argparse.Namespace) -> int:
    from server.demos import latch as demo_module

    _check_rrd(args.rrd, args.step)
    demo = demo_module.run_latch_demo(args.slope, args.level, args.step)
    if args.rrd is not None:
        from server.viz.rerun_file import seconds_to_ns, write_rrd

        signals = {"/demo/latch/ramp": demo.ramp, "/demo/latch/theoretical": demo.theoretical.output}
        signals.update({f"/demo/latch/{name}": run.output for name, run in demo.methods.items()})
        write_rrd(args.rrd, seconds_to_ns(demo.time_s), signals, application_id="hilbench_demo_latch")
    print(json.dumps(demo.summary()) if args.json else demo_module.format_table(demo))
    return 0
