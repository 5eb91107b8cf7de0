"""The ``harness`` command line: one subcommand per module listed in ``COMMANDS``.

Each command module defines ``register(subparsers)``, which adds its parser and
sets ``func(args) -> int``. Bad input (:class:`HarnessError`) prints one line
and exits 2; Ctrl-C exits 130.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from harness.errors import HarnessError

COMMANDS = [
    "harness.commands.basic",
    "harness.commands.exceptions",
    "harness.commands.cluster",
    "harness.commands.sweep",
    "harness.commands.solve",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="harness",
        description="Face cluster radiosity bounds-validation harness (Willmott 2000, ch. 4).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except HarnessError as exc:
        print(f"harness: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("harness: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
