"""``python -m safety``: print limits, check a limits file, read a journal, the error tree."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from safety.cli import make_parser, print_json, run_main
from safety.errors import error_tree
from safety.journal import print_journal
from safety.limits import StimLimits, limits_markdown

PROG = "python -m safety"


def _limits(args: argparse.Namespace) -> int:
    limits = StimLimits.from_toml(args.file) if args.file else StimLimits()
    if args.json:
        print_json(limits.as_dict())
    else:
        sys.stdout.write(limits_markdown(limits))
    return 0


def _journal(args: argparse.Namespace) -> int:
    print_journal(args.file, kinds=args.kind, as_json=args.json)
    return 0


def _errors(args: argparse.Namespace) -> int:
    sys.stdout.write("\n".join(error_tree()) + "\n")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``python -m safety``."""
    parser = make_parser(PROG, "fesgate safety layer: limits, journals, the error tree.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("limits", help="print the limits table (defaults or a TOML file)")
    p.add_argument("--file", help="limits TOML to load and validate")
    p.add_argument("--json", action="store_true", help="one JSON object")
    p.set_defaults(func=_limits)
    p = sub.add_parser("journal", help="print a safety journal")
    p.add_argument("file", help="journal file (JSON lines)")
    p.add_argument("--kind", action="append", help="only records of this kind (repeatable)")
    p.add_argument("--json", action="store_true", help="JSON lines")
    p.set_defaults(func=_journal)
    p = sub.add_parser("errors", help="print the exception tree")
    p.set_defaults(func=_errors)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the safety CLI; return the exit status."""
    return run_main(build_parser(), argv, PROG)


if __name__ == "__main__":
    sys.exit(main())
