"""The emulated stimulators by name, for ``plant_sim emulate`` and ``plant_sim serve``."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from plant_sim.emulators.canopen_node import CanopenStimEmulator
from plant_sim.emulators.p24 import P24Emulator
from plant_sim.emulators.rehastim2 import RehaStim2Emulator
from plant_sim.emulators.slcan_pty import SlcanPtyAdapter

__all__ = ["DEVICES", "emulated_device", "link_url"]

DEVICES = ("rehastim2", "p24", "canopen")
"""RehaStim2 (ScienceMode2), HasomedScience P24 (ScienceMode4), a CANopen node over slcan."""


@contextmanager
def emulated_device(name: str, on_event: Callable[[dict[str, Any]], None]
                    ) -> Iterator[tuple[Any, dict[str, Any]]]:
    """Run one emulated stimulator; yield (device, its first stdout line).

    Parameters
    ----------
    name : str
        One of :data:`DEVICES`.
    on_event : callable
        Called with each event of the device (output, command, fault).

    Yields
    ------
    tuple
        The device (``output()``, ``inject()``) and the ``port`` line (``contracts.md``).
    """
    if name == "canopen":
        channel = f"fesgate-emulate-{os.getpid()}"
        with CanopenStimEmulator(channel=channel, on_event=on_event) as node, \
                SlcanPtyAdapter(channel) as adapter:
            yield node, {"port": adapter.port, "interface": "slcan", "node": node.node_id}
    elif name == "p24":
        with P24Emulator(on_event=on_event) as emu:
            yield emu, {"port": emu.port}
    elif name == "rehastim2":
        with RehaStim2Emulator(on_event=on_event) as emu:
            yield emu, {"port": emu.port}
    else:
        raise ValueError(f"unknown device {name!r}: {', '.join(DEVICES)}")


def link_url(name: str, first: dict[str, Any]) -> str:
    """Return the gateway's link URL for an emulated device's first line.

    Parameters
    ----------
    name : str
        One of :data:`DEVICES`.
    first : dict
        The device's first stdout line (``port``, for CANopen ``node``).

    Returns
    -------
    str
        ``sciencemode2://PORT``, ``sciencemode4://PORT`` or ``canopen+slcan://PORT?node=N``.
    """
    port = first["port"]
    if name == "canopen":
        return f"canopen+slcan://{port}?node={first['node']}"
    return f"{'sciencemode4' if name == 'p24' else 'sciencemode2'}://{port}"
