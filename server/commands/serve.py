"""`hilbench serve`: the bench service with the cockpit at http://HOST:PORT."""

from __future__ import annotations

import argparse
import os
import sys

from server.commands.args import int_in


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("serve", help="start the bench service and the browser cockpit")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default 127.0.0.1; any other needs --token)")
    parser.add_argument("--port", type=int_in(1, 65535), default=8000, help="port (default 8000)")
    parser.add_argument("--token", default=os.environ.get("HILBENCH_TOKEN") or None,
                        help="a secret of 16 characters or more that every request must carry "
                             "(default $HILBENCH_TOKEN)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from server.api.config import ServiceConfig
    from server.api.main import create_app
    from server.paths import data_dir

    config = ServiceConfig(data_dir=data_dir(), host=args.host, port=args.port, token=args.token)
    print(f"hilbench: cockpit at http://{args.host}:{args.port}/ , API docs at /docs, "
          f"data in {config.data_dir}",
          file=sys.stderr)
    uvicorn.run(create_app(config), host=args.host, port=args.port, log_level="warning")
    return 0
