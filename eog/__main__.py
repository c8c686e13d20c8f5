"""``python -m eog``: command-line entry point."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from safety.cli import configure_logging, make_parser, parse_or_exit

PROG = "python -m eog"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the eog CLI; return the exit status."""
    parser = make_parser(PROG, "fesgate gaze commands from EOG.")
    parser.add_subparsers(dest="command", metavar="COMMAND")
    args = parse_or_exit(parser, argv)
    configure_logging(args.verbose, args.quiet)
    parser.print_help()
    return 2


if __name__ == "__main__":
    sys.exit(main())
