"""``python -m gateway``: the service, console, replay, journal and the offline demo."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from gateway import (
    calibrate,
    console,
    demo,
    journal_cli,
    lsl_node,
    monitor,
    replay,
    run_cli,
    threshold,
)
from gateway.web import server as web_server
from safety.cli import make_parser, run_main

PROG = "python -m gateway"


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``python -m gateway``."""
    parser = make_parser(PROG, "fesgate gateway: session control over zenoh.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    run_cli.add_parser(sub)
    console.add_parser(sub)
    console.add_status_parser(sub)
    calibrate.add_parser(sub)
    threshold.add_parser(sub)
    replay.add_parser(sub)
    journal_cli.add_parser(sub)
    monitor.add_parser(sub)
    lsl_node.add_parser(sub)
    web_server.add_parser(sub)
    demo.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the gateway CLI; return the exit status."""
    return run_main(build_parser(), argv, PROG)


if __name__ == "__main__":
    sys.exit(main())
