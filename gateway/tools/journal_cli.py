"""``python -m gateway journal --session S``: print a session's safety journal."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from gateway.service.config import DEFAULT_JOURNAL_DIR, journal_path, load_config
from safety.errors import ConfigError
from safety.journal import print_journal

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    """Register the ``journal`` subcommand."""
    p = sub.add_parser("journal", help="print a session's safety journal")
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--config", help="gateway TOML (its journal_dir); default folder otherwise")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="configuration overrides, as for run")
    p.add_argument("--dir", help=f"journal folder (default {DEFAULT_JOURNAL_DIR})")
    p.add_argument("--kind", action="append", help="only records of this kind (repeatable)")
    p.add_argument("--json", action="store_true", help="JSON lines")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    if args.dir:
        folder = Path(args.dir)
    elif args.config:
        folder = load_config(args.config, args.set).journal_dir
    else:
        folder = DEFAULT_JOURNAL_DIR
    path = journal_path(args.session, folder)
    if not path.is_file():
        raise ConfigError(f"no journal for session {args.session!r}: {path} not found")
    print_journal(path, kinds=args.kind, as_json=args.json)
    return 0
