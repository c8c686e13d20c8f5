"""``python -m plant_sim``: command-line entry point."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from safety.cli import make_parser, run_main

PROG = "python -m plant_sim"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the plant_sim CLI; return the exit status."""
    parser = make_parser(PROG, "fesgate simulated FES-cycling plant and device emulators.")
    parser.add_subparsers(dest="command", metavar="COMMAND")
    return run_main(parser, argv, PROG)


if __name__ == "__main__":
    sys.exit(main())
