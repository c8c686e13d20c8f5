"""Commands that moved to the package they belong to: a one-line pointer instead of an error.

``gateway calibrate --kind bci|eog`` is now ``python -m bci|eog calibrate --session S`` (the live
calibration belongs to its detector); ``gateway demo`` is ``python -m plant_sim demo`` (the
simulated world runs the demo; the service does not import it).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

from safety.errors import ConfigError

__all__ = ["MOVED", "add_parsers", "moved_command"]

MOVED = {
    "calibrate": "python -m bci calibrate --session S (or python -m eog calibrate --session S)",
    "demo": "python -m plant_sim demo (./run demo)",
}
"""Old ``gateway`` subcommand -> where it is now."""


def add_parsers(sub: Any) -> None:
    """Register each moved subcommand as a pointer to its new place (any options accepted)."""
    for name, where in MOVED.items():
        p = sub.add_parser(name, help=f"moved: {where}", add_help=False)
        p.add_argument("rest", nargs=argparse.REMAINDER)  # for --help; main() answers first


def moved_command(argv: Sequence[str]) -> str | None:
    """Return the moved subcommand ``argv`` asks for (before any option parsing), if any.

    Parameters
    ----------
    argv : sequence of str
        The command line after ``python -m gateway``.

    Returns
    -------
    str or None
        The moved subcommand, or None.
    """
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in MOVED else None


def refuse(name: str) -> int:
    """Raise the one-line pointer of the moved subcommand ``name``.

    Parameters
    ----------
    name : str
        The moved subcommand.

    Returns
    -------
    int
        Never: it raises :class:`ConfigError` with the pointer.
    """
    raise ConfigError(f"'gateway {name}' moved: run {MOVED[name]}")
