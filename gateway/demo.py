"""The offline demo behind ``./run demo``: runs every part of fesgate that exists so far."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from gateway.recordings import read_recording

__all__ = ["add_parser", "data_dir", "run"]


def data_dir() -> Path:
    """Return the shared data folder (``FESGATE_DATA``, default ``../shared/data``)."""
    env = os.environ.get("FESGATE_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared" / "data"


def add_parser(sub: Any) -> None:
    """Register the ``demo`` subcommand."""
    p = sub.add_parser("demo", help="run the offline demo (the parts that exist)")
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the demo steps that exist; say which are still to come."""
    out = sys.stdout
    out.write("fesgate offline demo\n")
    out.write("The closed loop (bci, eog, gateway, safety, links, plant) is not built yet;\n"
              "this demo runs the parts that exist.\n\n")
    folder = data_dir()
    edf = folder / "eeg" / "S001R06.edf"
    if edf.is_file():
        rec = read_recording(edf)
        feet = rec.events("T2")
        out.write(f"[recordings] {edf.name}: {len(rec.labels)} channels at {rec.fs_hz:g} Hz, "
                  f"{rec.duration_s:.1f} s, {len(rec.annotations)} annotations "
                  f"({len(feet)} x T2 both-feet imagery)\n")
        cz_fcz = rec.derivation("Cz-FCz")
        out.write(f"[recordings] Cz-FCz derivation: {cz_fcz.size} samples, "
                  f"RMS {float((cz_fcz**2).mean() ** 0.5):.1f} uV\n")
    else:
        out.write(f"[recordings] shared data not found at {folder} (set FESGATE_DATA)\n")
    return 0
