"""The ``serve`` and ``demo`` subcommands' arguments, with their modules imported on use.

Both modules pull in the signal processing (scipy.signal, scikit-learn: about 1.5 s); every
other ``python -m plant_sim`` command (an emulator a test starts, ``--help``) does not pay it.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from gateway.node import add_client_arguments
from plant_sim.emulators.devices import DEVICES
from plant_sim.params import ARTIFACT_RATIO
from safety.cli import NON_NEGATIVE

__all__ = ["add_demo_parser", "add_serve_parser"]

ROOT = Path(__file__).resolve().parents[1]


def _run_demo(args: argparse.Namespace) -> int:
    from plant_sim.demo import run

    return run(args)


def _run_serve(args: argparse.Namespace) -> int:
    from plant_sim.serve import main_serve

    return main_serve(args)


def add_demo_parser(sub: Any) -> None:
    """Register the ``demo`` subcommand.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subcommands of ``python -m plant_sim``.
    """
    p = sub.add_parser("demo", help="the offline patient session end to end (processes)")
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--device", choices=DEVICES, default="rehastim2",
                   help="stimulator link: ScienceMode2 (rehastim2) or ScienceMode4 (p24) on a "
                   "pty, or CANopen over slcan")
    p.add_argument("--seed", type=int, default=2, help="the synthetic patient (default: 2)")
    p.add_argument("--artifact-ratio", type=NON_NEGATIVE, default=ARTIFACT_RATIO,
                   help="stimulation pulse spike at Cz over the patient's beta RMS; 0: clean "
                   f"EEG/EOG (default: {ARTIFACT_RATIO:g})")
    p.add_argument("--tour", action="store_true",
                   help="instead: run each part on its own, in this process (quick)")
    p.set_defaults(func=_run_demo)


def add_serve_parser(sub: Any) -> None:
    """Register ``serve``.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subcommands of ``python -m plant_sim``.
    """
    p = sub.add_parser("serve", help="the simulated plant with its emulated stimulator, live")
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--device", choices=DEVICES, default="rehastim2",
                   help="emulated stimulator")
    p.add_argument("--profile", default=str(ROOT / "examples" / "profile.toml"),
                   help="patient profile TOML (limits, channels)")
    p.add_argument("--subject", type=int, default=0, help="0 = reference, 1-20 the population")
    p.add_argument("--assist-rpm", type=NON_NEGATIVE, default=15.0, help="motor assist (0 = none)")
    p.add_argument("--eeg", help="the patient's EEG recording, played live on signal/eeg")
    p.add_argument("--eog", help="the patient's EOG recording, played live on signal/eog")
    p.add_argument("--artifacts", help="artefact patients (JSON, plant_sim.live_signals): add "
                   "the stimulation's pulses and the pedalling to the played signals")
    p.add_argument("--play", choices=("now", "stdin"), default="now",
                   help="start playing at once, or at a stdin line {\"play\": true} "
                   "(default: now)")
    add_client_arguments(p)
    p.set_defaults(func=_run_serve, long_running=True)
