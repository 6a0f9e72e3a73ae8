"""The `hilbench` command line: one verb per module in `server.commands`."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from server import __version__
from server.errors import UserInputError

# Each name is a module in server.commands with `register(subparsers)`.
COMMAND_MODULES: tuple[str, ...] = ("serve", "demo", "truck", "run", "replay", "identify", "reference",
                                    "compare", "bench", "campaign", "warmup", "rerun", "ecu", "a2l")


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> OneLineParser:
    """The full parser with every registered verb."""
    parser = OneLineParser(
        prog="hilbench",
        description="Software hardware-in-the-loop bench for diesel truck engine control.",
    )
    parser.add_argument("--version", action="version", version=f"hilbench {__version__}")
    verbs = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    verbs.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(f"server.commands.{name}").register(verbs)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, run the chosen verb, and turn a `UserInputError` into one line and exit status 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserInputError as exc:
        print(f"hilbench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader (`| head`) went away: not an error of ours; silence the flush at exit too.
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
