"""``python -m plant_sim emulate --device rehastim2`` (contracts.md): a device on a new pty."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from typing import Any

from plant_sim.emulators.canopen_node import CanopenStimEmulator
from plant_sim.emulators.rehastim2 import RehaStim2Emulator
from plant_sim.emulators.slcan_pty import SlcanPtyAdapter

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
    p.add_argument("--device", choices=("rehastim2", "canopen"), default="rehastim2",
                   help="emulated stimulator")
    p.set_defaults(func=emulate)


def emulate(args: argparse.Namespace) -> int:
    """Run the emulator until SIGTERM/SIGINT or end of stdin... (stdin carries injections)."""
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    if args.device == "canopen":
        channel = f"fesgate-emulate-{os.getpid()}"
        with CanopenStimEmulator(channel=channel, on_event=_print) as node, \
                SlcanPtyAdapter(channel) as adapter:
            _print({"port": adapter.port, "interface": "slcan", "node": node.node_id})
            _serve(node, done)
        return 0
    with RehaStim2Emulator(on_event=_print) as emu:
        _print({"port": emu.port})
        _serve(emu, done)
    return 0


def _serve(device: Any, done: threading.Event) -> None:
    reader = threading.Thread(target=_read_injections, args=(device, done), daemon=True)
    reader.start()
    try:
        while not done.wait(0.1):
            pass
    except KeyboardInterrupt:
        pass


def _read_injections(emu: Any, done: threading.Event) -> None:
    for line in sys.stdin:
        try:
            msg = json.loads(line)
            kind = msg.pop("inject")
            emu.inject(str(kind), **msg)
        except (ValueError, KeyError, TypeError) as err:
            _print({"error": f"bad injection {line.strip()!r}: {err}"})
