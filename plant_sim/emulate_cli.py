"""``python -m plant_sim emulate --device rehastim2|p24|canopen`` (contracts.md): on a new pty."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from typing import Any

from plant_sim.emulators.devices import DEVICES, emulated_device

__all__ = ["add_parser", "emulate"]

_lock = threading.Lock()


def _print(obj: dict[str, Any]) -> None:
    """Write one JSON line; events also carry ``mono_s`` (monotonic clock [s], an extension).

    Drills compare the device's moment of zero output with their own clock through it.
    """
    if "t_s" in obj:
        obj = {**obj, "mono_s": round(time.monotonic(), 6)}
    with _lock:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()


def add_parser(sub: Any) -> None:
    """Register the ``emulate`` subcommand."""
    p = sub.add_parser("emulate", help="a stimulator emulator on a new pty (JSON lines)")
    p.add_argument("--device", choices=DEVICES, default="rehastim2",
                   help="emulated stimulator (p24: a HasomedScience P24, ScienceMode4)")
    p.set_defaults(func=emulate)


def emulate(args: argparse.Namespace) -> int:
    """Run the emulator until SIGTERM/SIGINT or end of stdin... (stdin carries injections).

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0: done; errors raise and exit 1 with one line).
    """
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with emulated_device(args.device, _print) as (device, first):
        _print(first)
        _serve(device, done)
    return 0


def _serve(device: Any, done: threading.Event) -> None:
    reader = threading.Thread(target=_read_injections, args=(device, done), daemon=True)
    reader.start()
    try:
        while not done.wait(0.1):
            pass
    except KeyboardInterrupt:
        pass


def _read_injections(emu: Any, done: threading.Event,
                     play: threading.Event | None = None) -> None:
    """Stdin lines are injections; with ``play``, ``{"play": true}`` sets it (``serve``)."""
    for line in sys.stdin:
        try:
            msg = json.loads(line)
            if play is not None and msg.get("play"):
                play.set()
                continue
            kind = msg.pop("inject")
            emu.inject(str(kind), **msg)
        except (ValueError, KeyError, TypeError, AttributeError) as err:
            _print({"error": f"bad injection {line.strip()!r}: {err}"})
