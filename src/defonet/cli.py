"""The `defonet` command. Subcommands register here; each is a thin wrapper over the package."""

from __future__ import annotations

import argparse
import sys

from defonet import __version__
from defonet.errors import run_guarded


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="defonet",
        description="Predict how a body deforms under a robot's load (Defo-Net).",
    )
    parser.add_argument("--version", action="version", version=f"defonet {__version__}")
    parser.add_subparsers(dest="command", metavar="COMMAND")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    return run_guarded(lambda: args.handler(args))


if __name__ == "__main__":
    raise SystemExit(main())
