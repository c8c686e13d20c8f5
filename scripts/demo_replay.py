"""Replay a demo's recorded EOG through the gaze detector with the pulses the live node had.

Usage::

    .venv/bin/python scripts/demo_replay.py DEMO_FOLDER [--from-s 39] [--to-s 50] [--json]

See :mod:`plant_sim.demo_replay`. Prints the replayed commands, the live ones (the session
log's ``cmd/eog``) and the replayed ones decided in the span (the blink storm by default);
the exit status is 0 when replayed and live are the same (the same code ran live).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from plant_sim.demo_replay import replay_gaze


def main(argv: list[str] | None = None) -> int:
    """Print the replayed commands (those decided in the span marked), the live ones."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path)
    p.add_argument("--from-s", type=float, default=39.0, help="span start [s] (blink storm)")
    p.add_argument("--to-s", type=float, default=50.0, help="span end [s]")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = replay_gaze(args.folder)
    res["in_span"] = [c for c, t in zip(res["replayed"], res["decided_s"], strict=True)
                      if args.from_s <= t <= args.to_s]
    if args.json:
        print(json.dumps(res))
    else:
        print(f"replayed: {res['replayed']}\nlive:     {res['live']}\n"
              f"decided in {args.from_s:g}-{args.to_s:g} s: {res['in_span']}")
    return 0 if res["replayed"] == res["live"] else 1


if __name__ == "__main__":
    sys.exit(main())
