"""`hilbench a2l [--truck T] [--out PATH]`: the A2L of the bench's ECU for XCP masters (CANape, INCA,
pyxcp)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from server.commands.args import int_in

DEFAULT_XCP_PORT = 5555


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser("a2l", help="write the A2L (ASAP2) of the bench's ECU for an XCP master")
    parser.add_argument("--truck", default=None, metavar="NAME|PATH.vecto",
                        help="the truck whose ECU it describes (default: the preset a run by hand uses); the "
                             "curves' sizes and the cylinders' signals follow the truck")
    parser.add_argument("--out", type=Path, default=None, help="write it there (default: stdout)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="the XCP slave's address the A2L names (default 127.0.0.1)")
    parser.add_argument("--port", type=int_in(1, 65535), default=DEFAULT_XCP_PORT,
                        help=f"its TCP and UDP port, as `hilbench serve --xcp PORT` "
                             f"(default {DEFAULT_XCP_PORT})")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.errors import UserInputError
    from server.xcp.a2l import a2l_text
    from server.xcp.description import description_of_truck

    if args.out is not None and not args.out.parent.is_dir():
        raise UserInputError(f"--out: folder {args.out.parent} does not exist")
    description = description_of_truck(args.truck)
    text = a2l_text(description, host=args.host, port=args.port)
    if args.out is None:
        sys.stdout.write(text)
        return 0
    args.out.write_text(text, encoding="ascii", errors="replace")
    print(f"hilbench a2l: {description.name} ({len(description.signals)} measurements, "
          f"{len(description.params) + len(description.tables)} characteristics) in {args.out}",
          file=sys.stderr)
    return 0
