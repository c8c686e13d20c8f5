"""Helpers shared by the five command-line tools (``python -m bci`` ...).

A tool's ``main(argv) -> int`` builds its parser with :func:`make_parser`, parses, then runs
its command through :func:`run_command`, which turns every expected error into one line on
stderr and a non-zero exit status (contracts: never a traceback as the only message).
"""

from __future__ import annotations

import argparse
import atexit
import json
import logging
import logging.handlers
import math
import os
import queue as _queue
import sys
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from safety.errors import ConfigError, FesError

__all__ = [
    "CHANNEL",
    "EXIT_ERROR",
    "EXIT_NOT_USABLE",
    "EXIT_OK",
    "EXIT_USAGE",
    "NON_NEGATIVE",
    "NON_NEGATIVE_INT",
    "POSITIVE",
    "POSITIVE_INT",
    "SIGNAL_RATE_HZ",
    "TCP_PORT",
    "Bounded",
    "configure_logging",
    "emit",
    "finite_float",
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


class Bounded:
    """An argparse ``type`` for a finite number within bounds.

    A value out of bounds is argparse's one-line usage error naming the bound (exit 2).

    Parameters
    ----------
    kind : type
        ``float`` or ``int``.
    gt, ge, le : float or None
        Greater than, at least, at most (None: no bound).
    """

    def __init__(self, kind: type[float] | type[int], *, gt: float | None = None,
                 ge: float | None = None, le: float | None = None) -> None:
        self.kind, self.gt, self.ge, self.le = kind, gt, ge, le
        parts = [f"{w}{v:g}" for w, v in (("> ", gt), (">= ", ge), ("<= ", le)) if v is not None]
        self.rule = " and ".join(parts)

    def __call__(self, text: str) -> Any:
        """Parse ``text``; raise :class:`argparse.ArgumentTypeError` naming the bound.

        Parameters
        ----------
        text : str
            The option's value.

        Returns
        -------
        float or int
            The number.
        """
        if self.kind is int:
            try:
                value: float = int(text)
            except ValueError:
                raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        else:
            try:
                value = float(text)
            except ValueError:
                raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
            if not math.isfinite(value):  # --duration-s inf, --target-rpm nan: no request
                raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if ((self.gt is not None and not value > self.gt)
                or (self.ge is not None and not value >= self.ge)
                or (self.le is not None and not value <= self.le)):
            what = "a whole number" if self.kind is int else "a number"
            raise argparse.ArgumentTypeError(f"must be {what} {self.rule}, got {text!r}")
        return value


finite_float = Bounded(float)
"""A finite number: what every ``type=float`` option takes (:class:`ArgumentParser`)."""
POSITIVE = Bounded(float, gt=0.0)
"""A finite number > 0 (durations, rates, gains)."""
NON_NEGATIVE = Bounded(float, ge=0.0)
"""A finite number >= 0 (event rates, amplitudes that may be off)."""
POSITIVE_INT = Bounded(int, ge=1)
"""A whole number >= 1 (counts that must hold something)."""
NON_NEGATIVE_INT = Bounded(int, ge=0)
"""A whole number >= 0 (counts that may be none, indices)."""
SIGNAL_RATE_HZ = Bounded(float, ge=100.0, le=2000.0)
"""A sampling rate of EEG/EOG [Hz], the range ``contracts.md`` says recordings have."""
CHANNEL = Bounded(int, ge=1, le=8)
"""A stimulation channel, numbered 1-8 as on the RehaStim2's front panel."""
TCP_PORT = Bounded(int, ge=0, le=65535)
"""A TCP port (0: any free one)."""


class ArgumentParser(argparse.ArgumentParser):
    """The tools' parser: ``type=float`` options take finite numbers only (subcommands too)."""

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        """Add an option as :meth:`argparse.ArgumentParser.add_argument` does.

        Parameters
        ----------
        *args : str
            The option's names.
        **kwargs
            As argparse's; ``type=float`` becomes :data:`finite_float`.

        Returns
        -------
        argparse.Action
            The option.
        """
        if kwargs.get("type") is float:
            kwargs["type"] = finite_float
        return super().add_argument(*args, **kwargs)


def with_defaults_shown(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give ``parser`` and all its subcommands' parsers the :class:`HelpFormatter`.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The tool's parser; its subcommands' parsers get the same formatter.

    Returns
    -------
    argparse.ArgumentParser
        The same parser (for chaining).
    """
    parser.formatter_class = HelpFormatter
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                with_defaults_shown(sub)
    return parser


def with_shared_options_after_command(parser: argparse.ArgumentParser
                                       ) -> argparse.ArgumentParser:
    """Let ``-v`` and ``-q`` come after the subcommand too (``python -m bci synth ... -q``).

    Each subcommand's parser gets the two options with a suppressed default, so that one
    given before the subcommand is kept and one given after it wins.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The tool's parser (from :func:`make_parser`).

    Returns
    -------
    argparse.ArgumentParser
        The same parser (for chaining).
    """
    for action in parser._actions:
        if not isinstance(action, argparse._SubParsersAction):
            continue
        for sub in action.choices.values():
            known = {o for a in sub._actions for o in a.option_strings}
            if "-v" not in known and "--verbose" not in known:
                sub.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                                 help="more log output")
            if "-q" not in known and "--quiet" not in known:
                sub.add_argument("-q", "--quiet", action="store_true",
                                 default=argparse.SUPPRESS, help="errors only")
            with_shared_options_after_command(sub)
    return parser


def make_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """Return an argument parser with the options every tool shares (``-v``, ``-q``).

    Parameters
    ----------
    prog : str
        The tool's name in usage lines, e.g. ``python -m gateway``.
    description : str
        One sentence for ``--help``.

    Returns
    -------
    argparse.ArgumentParser
        A parser with ``-v``/``--verbose`` (repeatable) and ``-q``/``--quiet``.
    """
    parser = ArgumentParser(prog=prog, description=description, formatter_class=HelpFormatter)
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument("-q", "--quiet", action="store_true", help="errors only")
    return parser


def configure_logging(verbose: int = 0, quiet: bool = False, *,
                      info: bool = False) -> Callable[[], None]:
    """Configure the root logger for a CLI (only ``main`` functions call this).

    ``info``: the command runs for long (a node, the gateway, a calibration): its INFO lines
    (connected, streaming, cue n of N) are shown without ``-v``, and they are written by a
    background thread (:class:`logging.handlers.QueueListener`): a terminal or a pipe that is
    slow to take a line never delays a stop (the record is queued, not written, on the way).

    Returns
    -------
    callable
        Call it when the command ends: writes what is queued and puts the handlers back.

    Parameters
    ----------
    verbose : int
        Number of ``-v``: 1 shows INFO, 2 and more DEBUG.
    quiet : bool
        Only errors.
    info : bool
        A long-running command (see above).
    """
    level = logging.ERROR if quiet else (logging.DEBUG if verbose > 1 else
                                         logging.INFO if verbose == 1 or info
                                         else logging.WARNING)
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return _write_in_background(logging.getLogger()) if info else (lambda: None)


class _QueueFront(logging.handlers.QueueHandler):
    """Queue the record as it is: the listener thread formats it (same process, no pickle)."""

    def prepare(self, record: logging.LogRecord) -> logging.LogRecord:
        return record


def _write_in_background(root: logging.Logger) -> Callable[[], None]:
    """Move the root's plain stream handlers behind a queue written by its own thread."""
    moved = [h for h in root.handlers if type(h) is logging.StreamHandler]
    if not moved:  # a host (a test runner) configured logging itself: leave it alone
        return lambda: None
    queue: _queue.SimpleQueue[logging.LogRecord] = _queue.SimpleQueue()
    listener = logging.handlers.QueueListener(queue, *moved, respect_handler_level=True)
    front = _QueueFront(queue)
    for h in moved:
        root.removeHandler(h)
    root.addHandler(front)
    listener.start()

    def stop() -> None:
        if front not in root.handlers:
            return
        listener.stop()  # writes what is queued
        root.removeHandler(front)
        for h in moved:
            root.addHandler(h)

    atexit.register(stop)  # a command that ends by sys.exit still writes its last lines
    return stop


def json_safe(obj: Any) -> Any:
    """Return ``obj`` with every NaN or infinite float replaced by None (JSON ``null``).

    JSON has no NaN: a figure that could not be computed (a cross-validation with one trial
    per class) is written as ``null``, so that every file and line fesgate writes is strict
    JSON that other programs read.

    Parameters
    ----------
    obj : object
        Dicts, lists, tuples and scalars, as :func:`json.dumps` takes them.

    Returns
    -------
    object
        The same structure (tuples become lists), non-finite floats as None.
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def print_json(obj: Any, stream: TextIO | None = None) -> None:
    """Write one JSON object and a newline on stdout (or ``stream``) and flush.

    Parameters
    ----------
    obj : object
        Anything :func:`json.dumps` takes; NaN and infinities are written as ``null``
        (:func:`json_safe`).
    stream : file-like or None
        Where to write (default: ``sys.stdout``).
    """
    out = stream if stream is not None else sys.stdout
    out.write(json.dumps(json_safe(obj), allow_nan=False) + "\n")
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
        ``func``'s status, 1 on a fesgate, OS, value or arithmetic error, 130 on Ctrl-C.
    """
    try:
        return func()
    except FesError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return EXIT_ERROR
    except (OSError, ValueError, ArithmeticError) as err:
        print(f"{prog}: error: {type(err).__name__}: {err}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


def run_main(parser: argparse.ArgumentParser, argv: Sequence[str] | None, prog: str) -> int:
    """Parse, configure logging, and run the chosen subcommand's ``func(args)``.

    Prints the help and returns 2 when no subcommand is given.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The tool's parser; subcommands set ``func`` (and ``long_running``).
    argv : sequence of str or None
        The arguments (None: ``sys.argv[1:]``).
    prog : str
        The prefix of the one-line error messages.

    Returns
    -------
    int
        The exit status: 0 ok, 1 error, 2 usage, 3 not usable, 130 interrupted.
    """
    args = parse_or_exit(with_shared_options_after_command(with_defaults_shown(parser)), argv)
    stop_logging = configure_logging(args.verbose, args.quiet,
                                     info=getattr(args, "long_running", False))
    try:
        if getattr(args, "command", None) is None:
            parser.print_help()
            return EXIT_USAGE
        return run_command(prog, lambda: args.func(args))
    finally:
        stop_logging()


def emit(args: argparse.Namespace, obj: dict[str, Any],
         text: Callable[[dict[str, Any]], str] | None = None) -> None:
    """Write ``obj`` as JSON with ``--json``, else ``text(obj)`` or ``key: value`` lines.

    ``text`` renders the object for a person (a table); without it, one line per key.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options (``args.json`` chooses JSON).
    obj : dict
        The result, JSON-ready.
    text : callable or None
        Renders ``obj`` for a person.
    """
    if getattr(args, "json", False):
        print_json(obj)
    elif text is not None:
        sys.stdout.write(text(obj).rstrip("\n") + "\n")
    else:
        for k, v in obj.items():
            sys.stdout.write(f"{k}: {v}\n")


def table(rows: Sequence[Sequence[Any]], header: Sequence[str]) -> str:
    """Return an aligned plain-text table (numbers right-aligned, ``-`` for None).

    Parameters
    ----------
    rows : sequence of sequences
        The cells, one sequence per row.
    header : sequence of str
        The column titles.

    Returns
    -------
    str
        The table, one line per row after the header and a rule, ending in a newline.
    """
    cells = [[str(h) for h in header]] + [
        ["-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v) for v in r]
        for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def read_toml_file(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """Read a TOML file; a missing or malformed file is a :class:`ConfigError`.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    what : str
        What the file is, for the error message (e.g. ``profile``).

    Returns
    -------
    dict
        The parsed document.
    """
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(f"{what} not found: {p}") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{p}: not valid TOML: {err}") from err


def read_json_file(path: str | os.PathLike[str], what: str) -> Any:
    """Read a JSON file; a missing or malformed file is a :class:`ConfigError`.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    what : str
        What the file is, for the error message (e.g. ``calibration``).

    Returns
    -------
    object
        The parsed document.
    """
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(f"{what} not found: {p}") from err
    except json.JSONDecodeError as err:
        raise ConfigError(f"{p}: not JSON: {err}") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"{p}: not JSON: not UTF-8 text ({what} expected)") from err


def parse_or_exit(parser: argparse.ArgumentParser,
                  argv: Sequence[str] | None) -> argparse.Namespace:
    """Parse ``argv``; argparse itself exits 2 with usage on bad arguments.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The tool's parser.
    argv : sequence of str or None
        The arguments (None: ``sys.argv[1:]``).

    Returns
    -------
    argparse.Namespace
        The parsed options.
    """
    return parser.parse_args(None if argv is None else list(argv))
