"""``python -m gateway``: the service, replay, console and the offline demo."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from gateway import demo
from safety.cli import configure_logging, make_parser, parse_or_exit, run_command

PROG = "python -m gateway"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the gateway CLI; return the exit status."""
    parser = make_parser(PROG, "fesgate gateway: session control over zenoh.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    demo.add_parser(sub)
    args = parse_or_exit(parser, argv)
    configure_logging(args.verbose, args.quiet)
    if args.command is None:
        parser.print_help()
        return 2
    return run_command(PROG, lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())
