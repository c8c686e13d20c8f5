"""``python -m plant_sim identify``: the relay identification run on a simulated patient.

The run is the ``identify`` controller (:mod:`gateway.cycling.identify`) through the profile
and the safety guard, as a real session would run it; the result (Ku, Tu and the patient's
gains) goes to stdout and, with ``--out``, to a JSON file that ``plant_sim run --gains`` and
the gateway's ``gains = "FILE"`` read.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from gateway.cycling.identify import SubjectGains
from gateway.profile import StimProfile
from plant_sim.closed_loop import LoopConfig, run_loop
from plant_sim.population import Subject, population
from safety.cli import POSITIVE, emit, read_json_file
from safety.errors import CalibrationError, ConfigError
from safety.limits import StimLimits

__all__ = ["add_parser", "example_profile", "read_gains", "subject"]

ROOT = Path(__file__).resolve().parents[1]


def example_profile() -> StimProfile:
    """Return ``examples/profile.toml`` under the default limits (the simulated patient's)."""
    return StimProfile.from_toml(ROOT / "examples" / "profile.toml", StimLimits())


def subject(index: int | None) -> Subject:
    """Return the population's subject ``index`` (None: the reference, 0).

    Parameters
    ----------
    index : int or None
        0 = the reference, 1-20 the population.

    Returns
    -------
    Subject
        The simulated patient.

    Raises
    ------
    ConfigError
        An index outside the population.
    """
    subjects = population(20)
    if not 0 <= (index or 0) < len(subjects):
        raise ConfigError(f"--subject must be 0-{len(subjects) - 1}")
    return subjects[index or 0]


def read_gains(path: str | None) -> SubjectGains | None:
    """Return the gains in a JSON file (``identify --out`` or a journal record).

    Parameters
    ----------
    path : str or None
        The file; None: no gains.

    Returns
    -------
    SubjectGains or None
        The gains, or None without a file.
    """
    return SubjectGains.from_dict(read_json_file(path, "gains")) if path else None


def _identify(args: argparse.Namespace) -> int:
    subj = subject(args.subject)
    res = run_loop(LoopConfig("identify", example_profile(), subj, duration_s=args.duration_s,
                              target_rpm=args.target_rpm))
    found = res.controller.identification() if res.controller is not None else None
    if found is None:
        raise CalibrationError(f"subject {subj.index}: the relay did not settle into an "
                               f"oscillation within {args.duration_s:g} s; try --duration-s "
                               "longer or a target the patient can pedal")
    out: dict[str, Any] = {"subject": subj.index, **found}
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
        out["file"] = str(args.out)
    emit(args, out)
    return 0


def add_parser(sub: Any) -> None:
    """Register ``identify``.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subcommands of ``python -m plant_sim``.
    """
    p = sub.add_parser("identify", help="relay identification run: the patient's loop gain and "
                       "controller gains")
    p.add_argument("--subject", type=int, help="0 = reference, 1-20 the population")
    p.add_argument("--target-rpm", type=POSITIVE, default=30.0, help="cadence to identify at [rpm]")
    p.add_argument("--duration-s", type=POSITIVE, default=150.0,
                   help="longest run [s] (the relay usually ends by 100 s)")
    p.add_argument("--out", help="write the result (with the gains) to this JSON file")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_identify)
