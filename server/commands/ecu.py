"""`hilbench ecu fmr`: the bench's vehicle unit FMR as a virtual ECU in a process of its own, on any bus
python-can opens (the bench's `--ecu process` starts it; run it by hand to put it on a bus yourself)."""

from __future__ import annotations

import argparse
import json
import signal
import sys

from server.commands.args import float_in


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("ecu", help="run an ECU of the bench as a virtual ECU on a CAN bus")
    units = parser.add_subparsers(dest="unit", metavar="UNIT", required=True, parser_class=type(parser))
    fmr = units.add_parser("fmr", help="the vehicle unit FMR (pedal, cruise control, limiter, torque)")
    fmr.add_argument("--can-interface", required=True,
                     help="python-can interface: udp_multicast, socketcan, virtual, pcan, kvaser, ...")
    fmr.add_argument("--can-channel",
                     help="the interface's channel (udp_multicast: GROUP[:PORT], e.g. 239.255.1.2:43113)")
    fmr.add_argument("--lockstep", action="store_true",
                     help="run one task per bench time frame (HIL_Time) instead of on its own 10 ms clock")
    fmr.add_argument("--truck", help="preset name or VECTO job whose engine curves give the pedal map "
                                     "(default: the bench's default truck)")
    fmr.add_argument("--calibration", help=argparse.SUPPRESS)  # the bench's own FMR calibration (.npz)
    fmr.add_argument("--step", type=float_in(50e-6, 2e-3), default=500e-6,
                     help="the bench's base step in seconds, to load the kernels before the first frame "
                          "(the time frames say it again; default 500e-6)")
    fmr.add_argument("--duration", type=float_in(0.0, 36000.0, lo_open=True),
                     help="wall seconds to run (default: until stopped)")
    fmr.set_defaults(func=run_fmr)


def run_fmr(args: argparse.Namespace) -> int:
    from server.errors import UserInputError
    from server.sim.ecu.boundary import check_interface, fresh_channel, open_can_bus
    from server.sim.ecu.fmr import fmr_params_for_engine
    from server.sim.ecu.fmr_node import FmrNode, load_calibration
    from server.sim.ecu.fmr_process import READY_LINE
    from server.sim.trucks.presets import DEFAULT_TRUCK, load_truck

    if args.calibration is not None and args.truck is not None:
        raise UserInputError("--calibration and --truck: give one")
    if args.calibration is not None:
        params = load_calibration(args.calibration)
    else:
        params = fmr_params_for_engine(load_truck(args.truck or DEFAULT_TRUCK).engine)
    check_interface(args.can_interface)
    channel = args.can_channel or fresh_channel(args.can_interface)
    bus = open_can_bus(args.can_interface, channel)
    try:
        node = FmrNode(params, bus, args.lockstep)
        node.build(round(args.step * 1e6))
        node.warm_up()
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
        print(READY_LINE, flush=True)
        mode = "lockstep" if args.lockstep else "free-running"
        print(f"FMR on {args.can_interface} channel {channel} ({mode})", file=sys.stderr, flush=True)
        counts = node.run(stop_after_s=args.duration)
        print(json.dumps(vars(counts)), file=sys.stderr)
    finally:
        bus.shutdown()
    return 0
