"""``python -m gateway``: the service, console, status, replay, journal, monitor, page, tools."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from gateway.service import run_cli
from gateway.tools import (
    brainflow_node,
    console,
    journal_cli,
    lsl_node,
    monitor,
    moved,
    replay,
    router,
    threshold,
)
from gateway.tools.web import server as web_server
from safety.cli import make_parser, run_command, run_main

PROG = "python -m gateway"


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``python -m gateway``."""
    parser = make_parser(PROG, "fesgate gateway: session control over zenoh.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    run_cli.add_parser(sub)
    console.add_parser(sub)
    console.add_status_parser(sub)
    threshold.add_parser(sub)
    replay.add_parser(sub)
    journal_cli.add_parser(sub)
    monitor.add_parser(sub)
    lsl_node.add_parser(sub)
    brainflow_node.add_parser(sub)
    router.add_parser(sub)
    web_server.add_parser(sub)
    moved.add_parsers(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the gateway CLI; return the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    old = moved.moved_command(args)
    if old is not None:  # before parsing: the old options are not this parser's
        return run_command(PROG, lambda: moved.refuse(old))
    return run_main(build_parser(), args, PROG)


if __name__ == "__main__":
    sys.exit(main())
