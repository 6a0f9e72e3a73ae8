"""`hilbench serve`: the bench service with the cockpit at http://HOST:PORT."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from server.commands.args import float_in, int_in
from server.commands.run_closed import add_ecu_arguments
from server.errors import UserInputError
from server.viz.config import DEFAULT_MEMORY_LIMIT


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("serve", help="start the bench service and the browser cockpit")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default 127.0.0.1; any other needs a token)")
    parser.add_argument("--port", type=int_in(1, 65535), default=8000, help="port (default 8000)")
    parser.add_argument("--token-file", metavar="PATH",
                        help="a file holding the token, a secret of 16 characters or more that every request "
                             "must then carry (default: $HILBENCH_TOKEN; there is no --token, which every "
                             "local user could read in ps)")
    parser.add_argument("--allow-host", action="append", default=[], metavar="NAME[:PORT]",
                        help="a name the server answers to beside 127.0.0.1, localhost, [::1] and --host (a "
                             "request naming another Host is refused, against DNS rebinding); NAME alone "
                             "on --port, NAME:PORT as a proxy in front shows it; repeatable")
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
    parser.add_argument("--max-run-h", type=float_in(0.01, 1000.0), default=4.0,
                        help="a run is stopped after this many simulated hours (default 4)")
    parser.add_argument("--max-disk-gb", type=float_in(0.001, 1e6), default=20.0,
                        help="recordings and spools in the data folder's runs/ at most this many GB: the "
                             "live run is stopped there and a start refused until runs are deleted "
                             "(default 20)")
    parser.add_argument("--viz-public", action="store_true",
                        help="with --host beyond loopback and a token: Rerun and viser listen on that host "
                             "too (they have no authentication of their own; by default they stay on "
                             "127.0.0.1)")
    parser.add_argument("--can-interfaces", metavar="LIST",
                        help="the python-can interfaces a request (a campaign's `bus:`, a start request's "
                             "`ecu.interface`) may open, comma-separated, or none (default "
                             "virtual,udp_multicast: python-can's in-process bus and multicast on the local "
                             "link, nothing of the host's CAN hardware; the bench's own `inprocess` bus is "
                             "always allowed)")
    parser.add_argument("--xcp", type=int_in(1, 65535), default=None, metavar="PORT",
                        help="an XCP-on-Ethernet slave (TCP and UDP) on PORT for CANape, INCA or pyxcp, on "
                             "127.0.0.1 (default: none); its A2L comes by GET_ID or `hilbench a2l`")
    parser.add_argument("--xcp-public", action="store_true",
                        help="with --host beyond loopback and a token: the XCP slave listens on that host "
                             "too (XCP has no authentication; by default it stays on 127.0.0.1)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.paths import writable_data_dir

    data_dir = writable_data_dir()  # an unusable data folder is said before the service's seconds of imports
    token = read_token(args.token_file)

    import uvicorn

    from server.api.config import ServiceConfig
    from server.api.main import create_app
    from server.service.can_access import DEFAULT_CAN_INTERFACES, parse_can_interfaces
    from server.service.session import Session
    from server.sim.ecu.boundary import EcuSpec
    from server.viz.viewers import start_viewers

    _make_rerun_folder(args.rerun)
    config = ServiceConfig(data_dir=data_dir, host=args.host, port=args.port, token=token,
                           allowed_hosts=tuple(args.allow_host),
                           rerun=args.rerun, viser=not args.no_viser, viz_public=args.viz_public,
                           rerun_memory_limit=args.rerun_memory_limit,
                           live_reference=not args.no_live_reference,
                           can_interfaces=DEFAULT_CAN_INTERFACES if args.can_interfaces is None
                           else parse_can_interfaces(args.can_interfaces),
                           xcp_port=args.xcp, xcp_public=args.xcp_public)
    if config.xcp_port is not None:
        from server.xcp.server import check_port_free

        check_port_free(config.xcp_bind, config.xcp_port)
    viz = config.viz()
    ecu = EcuSpec(args.ecu, args.can_interface, args.can_channel, args.lockstep).as_dict()
    # the data folder's lock first: a second server on it stops here, before it starts any viewer
    session = Session(config.data_dir, max_run_s=args.max_run_h * 3600.0,
                      max_disk_bytes=int(args.max_disk_gb * 1e9), ecu=ecu)
    viewers = start_viewers(viz, config.data_dir / "viewers")
    try:
        session.sinks = viewers.sinks
        viewers.attach(session)
        print(f"hilbench: cockpit at http://{args.host}:{args.port}/ , API docs at /docs, "
              f"data in {config.data_dir}", file=sys.stderr)
        urls = viewers.urls
        if viewers.stream is not None:
            grpc = f" (gRPC {urls['rerun_grpc']})" if urls["rerun_grpc"] else ""
            print(f"hilbench: Rerun: {urls['rerun'] or viewers.stream.target.describe()}{grpc}, "
                  f"server memory limit {config.rerun_memory_limit}", file=sys.stderr)
        if config.xcp_port is not None:
            print(f"hilbench: XCP on Ethernet (TCP and UDP) at {config.xcp_bind}:{config.xcp_port}, A2L by "
                  f"GET_ID or `hilbench a2l --port {config.xcp_port}`", file=sys.stderr)
        if urls["viser"]:
            print(f"hilbench: 3D scene (viser): {urls['viser']}", file=sys.stderr)
        uvicorn.run(create_app(config, session, viewers), host=args.host, port=args.port, log_level="warning")
    finally:
        viewers.close()
        session.shutdown()
    return 0


def read_token(path: str | None) -> str | None:
    """The token from `--token-file` (its first line), else $HILBENCH_TOKEN, else None."""
    if path is None:
        return os.environ.get("HILBENCH_TOKEN") or None
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise UserInputError(f"--token-file {path}: cannot read it ({exc.strerror or exc})") from None
    token = lines[0].strip() if lines else ""
    if not token:
        raise UserInputError(f"--token-file {path}: the file is empty (its first line is the token)")
    return token


def _make_rerun_folder(rerun: str) -> None:
    """`--rerun save:DIR`: DIR made when it does not exist yet, as `--out` folders are."""
    if not rerun.startswith("save:"):
        return
    folder = Path(rerun[len("save:"):]).expanduser()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserInputError(f"--rerun save:DIR: cannot make {folder} ({exc.strerror or exc})") from None
