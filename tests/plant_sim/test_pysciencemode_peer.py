"""A third-party RehaStim2 client (pysciencemode 1.1.5) drives the emulator over its pty.

pysciencemode waits for acks without a timeout and starts non-daemon threads, so it runs in a
subprocess with a hard timeout; ordinary frames only (no body byte it stuffs differently).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time
from typing import Any

import pytest

from plant_sim.emulators.rehastim2 import RehaStim2Emulator

CLIENT = textwrap.dedent("""
    import os, sys, time
    from pysciencemode import Channel, Device, Modes, Rehastim2
    stim = Rehastim2(sys.argv[1], show_log=False)
    chans = [Channel(mode=Modes.SINGLE, no_channel=1, amplitude=20, pulse_width=300,
                     device_type=Device.Rehastim2),
             Channel(mode=Modes.SINGLE, no_channel=2, amplitude=30, pulse_width=200,
                     device_type=Device.Rehastim2)]
    stim.init_channel(stimulation_interval=25, list_channels=chans)
    stim.start_stimulation(upd_list_channels=chans)
    time.sleep(0.3)
    chans[0].set_amplitude(24)
    stim.start_stimulation(upd_list_channels=chans)
    time.sleep(0.3)
    stim.end_stimulation()
    print("done", flush=True)
    os._exit(0)
""")


def test_pysciencemode_drives_the_emulator() -> None:
    pytest.importorskip("pysciencemode")
    events: list[dict[str, Any]] = []
    with RehaStim2Emulator(on_event=events.append) as emu:
        proc = subprocess.run([sys.executable, "-c", CLIENT, emu.port], capture_output=True,
                              text=True, timeout=60)
        time.sleep(0.1)
    assert proc.returncode == 0 and "done" in proc.stdout, proc.stderr[-2000:]
    names = [e["command"] for e in events if "command" in e]
    for want in ("InitAck", "InitChannelListMode", "StartChannelListMode",
                 "StopChannelListMode"):
        assert want in names
    assert names.count("StartChannelListMode") >= 2  # start and update
    outputs = [e["output"] for e in events if "output" in e]
    assert [{"ch": 1, "amplitude_mA": 20, "pulse_width_us": 300, "mode": 0},
            {"ch": 2, "amplitude_mA": 30, "pulse_width_us": 200, "mode": 0}] in outputs
    assert any(o and o[0]["amplitude_mA"] == 24 for o in outputs)  # the update arrived
    assert outputs[-1] == []  # stopped
