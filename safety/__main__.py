"""``python -m safety``: inspect limits and journals."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from safety.cli import configure_logging, make_parser, parse_or_exit, run_command
from safety.errors import error_tree

PROG = "python -m safety"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the safety CLI; return the exit status."""
    parser = make_parser(PROG, "fesgate safety layer: limits, journals, the error tree.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.add_parser("errors", help="print the exception tree")
    args = parse_or_exit(parser, argv)
    configure_logging(args.verbose, args.quiet)
    if args.command is None:
        parser.print_help()
        return 2

    def errors() -> int:
        print("\n".join(error_tree()))
        return 0

    return run_command(PROG, {"errors": errors}[args.command])


if __name__ == "__main__":
    sys.exit(main())
