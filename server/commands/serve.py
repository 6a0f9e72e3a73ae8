"""`hilbench serve`: the bench service with the cockpit at http://HOST:PORT."""

from __future__ import annotations

import argparse
import os
import sys

from server.commands.args import int_in
from server.commands.run_closed import add_ecu_arguments
from server.viz.config import DEFAULT_MEMORY_LIMIT


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("serve", help="start the bench service and the browser cockpit")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default 127.0.0.1; any other needs --token)")
    parser.add_argument("--port", type=int_in(1, 65535), default=8000, help="port (default 8000)")
    parser.add_argument("--token", default=os.environ.get("HILBENCH_TOKEN") or None,
                        help="a secret of 16 characters or more that every request must carry "
                             "(default $HILBENCH_TOKEN)")
    parser.add_argument("--rerun", default="serve", metavar="serve|spawn|save:DIR|off",
                        help="live traces in Rerun: serve (default) starts Rerun's gRPC server and web "
                             "viewer on free loopback ports, spawn the native viewer, save:DIR writes one "
                             ".rrd per run into DIR, off streams nothing")
    parser.add_argument("--rerun-memory-limit", default=DEFAULT_MEMORY_LIMIT, metavar="SIZE",
                        help=f"most log data Rerun's server keeps for viewers that connect late, oldest "
                             f"dropped first (default {DEFAULT_MEMORY_LIMIT})")
    parser.add_argument("--no-live-reference", action="store_true",
                        help="no live variable-step reference beside profile and cycle runs (compare windows "
                             "still run)")
    parser.add_argument("--no-viser", action="store_true", help="no viser 3D scene")
    add_ecu_arguments(parser)  # the FMR of a start request that names none
    parser.add_argument("--viz-public", action="store_true",
                        help="with --host beyond loopback and --token: Rerun and viser listen on that host "
                             "too (they have no authentication of their own; by default they stay on "
                             "127.0.0.1)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from server.api.config import ServiceConfig
    from server.api.main import create_app
    from server.paths import data_dir
    from server.service.session import Session
    from server.sim.ecu.boundary import EcuSpec
    from server.viz.viewers import start_viewers

    config = ServiceConfig(data_dir=data_dir(), host=args.host, port=args.port, token=args.token,
                           rerun=args.rerun, viser=not args.no_viser, viz_public=args.viz_public,
                           rerun_memory_limit=args.rerun_memory_limit,
                           live_reference=not args.no_live_reference)
    viewers = start_viewers(config.viz(), config.data_dir / "viewers")
    try:
        ecu = EcuSpec(args.ecu, args.can_interface, args.can_channel, args.lockstep).as_dict()
        session = Session(config.data_dir, sinks=viewers.sinks, ecu=ecu)
        viewers.attach(session)
        print(f"hilbench: cockpit at http://{args.host}:{args.port}/ , API docs at /docs, "
              f"data in {config.data_dir}", file=sys.stderr)
        urls = viewers.urls
        if viewers.stream is not None:
            grpc = f" (gRPC {urls['rerun_grpc']})" if urls["rerun_grpc"] else ""
            print(f"hilbench: Rerun: {urls['rerun'] or viewers.stream.target.describe()}{grpc}, "
                  f"server memory limit {config.rerun_memory_limit}", file=sys.stderr)
        if urls["viser"]:
            print(f"hilbench: 3D scene (viser): {urls['viser']}", file=sys.stderr)
        uvicorn.run(create_app(config, session, viewers), host=args.host, port=args.port, log_level="warning")
    finally:
        viewers.close()
    return 0
