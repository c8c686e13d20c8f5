"""``python -m plant_sim emulate --device rehastim2|p24|canopen`` (contracts.md): on a new pty."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from typing import Any

from plant_sim.emulators.devices import DEVICES, emulated_device

__all__ = ["add_parser", "emulate", "parse_injection"]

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
    """Stdin lines are injections; with ``play``, ``{"play": true}`` sets it (``serve``).

    A bad line is one ``{"error": ...}`` line on stdout and changes nothing; the reader goes
    on with the next line, whatever went wrong with this one.
    """
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            msg = json.loads(line)
            if play is not None and isinstance(msg, dict) and msg.get("play") is True:
                play.set()
                continue
            kind, kw = parse_injection(msg)
            emu.inject(kind, **kw)
        except Exception as err:  # a harness's reader must outlive any line
            _print({"error": f"bad injection {line.strip()!r}: {err}"})


_INJECTION_ARGS: dict[str, dict[str, str]] = {
    "unplug": {}, "emergency_switch": {}, "corrupt_next": {},
    "electrode_error": {"ch": "channel"}, "drop_acks": {"n": "count"},
    "delay_acks": {"s": "delay"},
}
MAX_DELAY_S = 10.0
"""Longest ack delay an injection may ask for [s]."""
MAX_DROPPED = 1000
"""Most acks one injection may drop."""


def parse_injection(msg: object) -> tuple[str, dict[str, Any]]:
    """Check one stdin injection (``contracts.md``) and return its fault and arguments.

    Parameters
    ----------
    msg : object
        The decoded JSON line, e.g. ``{"inject": "electrode_error", "ch": 3}``.

    Returns
    -------
    tuple of (str, dict)
        The fault's name and its checked arguments: ``ch`` a channel 1-8, ``n`` 1 to
        :data:`MAX_DROPPED` acks, ``s`` a delay of 0 to :data:`MAX_DELAY_S` s (0: none).

    Raises
    ------
    ValueError
        Not an object, no ``inject``, an argument the fault does not take, or one out of
        range (the device itself rejects a fault it does not know).
    """
    if not isinstance(msg, dict) or not isinstance(msg.get("inject"), str):
        raise ValueError('expected an object {"inject": FAULT, ...}')
    kind = msg["inject"]
    kw = {k: v for k, v in msg.items() if k != "inject"}
    allowed = _INJECTION_ARGS.get(kind)
    if allowed is None:
        return kind, kw  # the device names the faults it knows
    extra = sorted(set(kw) - set(allowed))
    if extra:
        raise ValueError(f"{kind} takes {sorted(allowed) or 'no arguments'}, not {extra}")
    for key, value in kw.items():
        _check_argument(allowed[key], key, value)
    return kind, kw


def _check_argument(what: str, key: str, value: object) -> None:
    number = value if isinstance(value, int | float) and not isinstance(value, bool) else None
    whole = number if isinstance(number, int) else None
    if what == "channel" and not (whole is not None and 1 <= whole <= 8):
        raise ValueError(f"{key} must be a channel 1-8, got {value!r}")
    if what == "count" and not (whole is not None and 1 <= whole <= MAX_DROPPED):
        raise ValueError(f"{key} must be a whole number 1-{MAX_DROPPED}, got {value!r}")
    if what == "delay" and not (number is not None and math.isfinite(number)
                                and 0 <= number <= MAX_DELAY_S):
        raise ValueError(f"{key} must be a delay 0-{MAX_DELAY_S:g} s, got {value!r}")
