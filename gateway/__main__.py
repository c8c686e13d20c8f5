"""``python -m gateway``: the service, replay, console and the offline demo."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from gateway import demo
from safety.cli import make_parser, run_main

PROG = "python -m gateway"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the gateway CLI; return the exit status."""
    parser = make_parser(PROG, "fesgate gateway: session control over zenoh.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    demo.add_parser(sub)
    return run_main(parser, argv, PROG)


if __name__ == "__main__":
    sys.exit(main())
