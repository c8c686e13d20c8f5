"""Helpers shared by the five command-line tools (``python -m bci`` ...).

A tool's ``main(argv) -> int`` builds its parser with :func:`make_parser`, parses, then runs
its command through :func:`run_command`, which turns every expected error into one line on
stderr and a non-zero exit status (contracts: never a traceback as the only message).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from safety.errors import ConfigError, FesError

__all__ = [
    "EXIT_ERROR",
    "EXIT_NOT_USABLE",
    "EXIT_OK",
    "EXIT_USAGE",
    "configure_logging",
    "emit",
    "make_parser",
    "print_json",
    "read_json_file",
    "run_command",
    "run_main",
    "table",
]

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_NOT_USABLE = 3
"""A calibration ran and was saved, but the detector is not usable for this user."""


class HelpFormatter(argparse.HelpFormatter):
    """Shows each option's default (when it has one worth showing: not None, not a flag)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        shown = action.default not in (None, False, True, argparse.SUPPRESS) \
            and action.option_strings and "default" not in text and action.nargs != 0
        return f"{text} (default: %(default)s)" if shown else text


def with_defaults_shown(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give ``parser`` and all its subcommands' parsers the :class:`HelpFormatter`."""
    parser.formatter_class = HelpFormatter
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                with_defaults_shown(sub)
    return parser


def make_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """Return an argument parser with the options every tool shares (``-v``, ``-q``)."""
    parser = argparse.ArgumentParser(prog=prog, description=description,
                                     formatter_class=HelpFormatter)
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument("-q", "--quiet", action="store_true", help="errors only")
    return parser


def configure_logging(verbose: int = 0, quiet: bool = False, *, info: bool = False) -> None:
    """Configure the root logger for a CLI (only ``main`` functions call this).

    ``info``: the command runs for long (a node, the gateway, a calibration): its INFO lines
    (connected, streaming, cue n of N) are shown without ``-v``.
    """
    level = logging.ERROR if quiet else (logging.DEBUG if verbose > 1 else
                                         logging.INFO if verbose == 1 or info
                                         else logging.WARNING)
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def print_json(obj: Any, stream: TextIO | None = None) -> None:
    """Write one JSON object and a newline on stdout (or ``stream``) and flush."""
    out = stream if stream is not None else sys.stdout
    out.write(json.dumps(obj, allow_nan=False) + "\n")
    out.flush()


def run_command(prog: str, func: Callable[[], int]) -> int:
    """Run ``func`` and map expected errors to a one-line message and exit status 1.

    Parameters
    ----------
    prog : str
        Tool name used as the message prefix.
    func : callable
        The command; returns its exit status.

    Returns
    -------
    int
        ``func``'s status, 1 on a fesgate or OS error, 130 on Ctrl-C.
    """
    try:
        return func()
    except FesError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return EXIT_ERROR
    except (OSError, ValueError) as err:
        print(f"{prog}: error: {type(err).__name__}: {err}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


def run_main(parser: argparse.ArgumentParser, argv: Sequence[str] | None, prog: str) -> int:
    """Parse, configure logging, and run the chosen subcommand's ``func(args)``.

    Prints the help and returns 2 when no subcommand is given.
    """
    args = parse_or_exit(with_defaults_shown(parser), argv)
    configure_logging(args.verbose, args.quiet, info=getattr(args, "long_running", False))
    if getattr(args, "command", None) is None:
        parser.print_help()
        return EXIT_USAGE
    return run_command(prog, lambda: args.func(args))


def emit(args: argparse.Namespace, obj: dict[str, Any],
         text: Callable[[dict[str, Any]], str] | None = None) -> None:
    """Write ``obj`` as JSON with ``--json``, else ``text(obj)`` or ``key: value`` lines.

    ``text`` renders the object for a person (a table); without it, one line per key.
    """
    if getattr(args, "json", False):
        print_json(obj)
    elif text is not None:
        sys.stdout.write(text(obj).rstrip("\n") + "\n")
    else:
        for k, v in obj.items():
            sys.stdout.write(f"{k}: {v}\n")


def table(rows: Sequence[Sequence[Any]], header: Sequence[str]) -> str:
    """Return an aligned plain-text table (numbers right-aligned, ``-`` for None)."""
    cells = [[str(h) for h in header]] + [
        ["-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v) for v in r]
        for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def read_toml_file(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """Read a TOML file; a missing or malformed file is a :class:`ConfigError`."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(f"{what} not found: {p}") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{p}: not valid TOML: {err}") from err


def read_json_file(path: str | os.PathLike[str], what: str) -> Any:
    """Read a JSON file; a missing or malformed file is a :class:`ConfigError`."""
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(f"{what} not found: {p}") from err
    except json.JSONDecodeError as err:
        raise ConfigError(f"{p}: not JSON: {err}") from err


def parse_or_exit(parser: argparse.ArgumentParser,
                  argv: Sequence[str] | None) -> argparse.Namespace:
    """Parse ``argv``; argparse itself exits 2 with usage on bad arguments."""
    return parser.parse_args(None if argv is None else list(argv))
