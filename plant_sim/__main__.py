"""``python -m plant_sim``: command-line entry point."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from safety.cli import configure_logging, make_parser, parse_or_exit

PROG = "python -m plant_sim"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the plant_sim CLI; return the exit status."""
    parser = make_parser(PROG, "fesgate simulated FES-cycling plant and device emulators.")
    parser.add_subparsers(dest="command", metavar="COMMAND")
    args = parse_or_exit(parser, argv)
    configure_logging(args.verbose, args.quiet)
    parser.print_help()
    return 2


if __name__ == "__main__":
    sys.exit(main())
