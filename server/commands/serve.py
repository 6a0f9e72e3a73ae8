"""`hilbench serve`: the bench service with the cockpit at http://HOST:PORT."""

from __future__ import annotations

import argparse

from server.commands.args import int_in


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("serve", help="start the bench service and the browser cockpit")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    parser.add_argument("--port", type=int_in(1, 65535), default=8000, help="port (default 8000)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from server.api.main import create_app

    uvicorn.run(create_app(), host=args.host, port=args.port, log_level="info")
    return 0
