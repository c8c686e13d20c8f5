"""A session on the P24 (ScienceMode4) as processes over real zenoh (issue 21): the gateway
drives ``plant_sim emulate --device p24`` through ``sciencemode4://``; the emulator's output
lines (with this machine's monotonic clock) are the ground truth."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
import zenoh

from gateway import keys
from gateway.messages import BciCommand, ClinicianCommand
from gateway.node import Node, zenoh_config
from gateway.tools.console import query_status
from tests.gateway.helpers import Ergometer, free_port
from tests.gateway.service.test_processes import _alive, _crank_fresh, _phase, emulator, gateway
from tests.waiting import wait_until

pytest.importorskip("science_mode_4", reason="science-mode-4 (extra 'devices')")


def test_a_p24_session_starts_stops_and_latches_estop_when_unplugged(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with emulator("p24") as emu, gateway(tmp_path, endpoint, f"sciencemode4://{emu.port}",
                                         "start_policy=switch"), \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z, \
            Ergometer(z, "p"), Node(z, "p", "bci") as bci, Node(z, "p", "console") as con:
        assert wait_until(lambda: "gateway" in _alive(z), 60)
        assert query_status(z, "p")["link"]["link"].startswith("sciencemode4:")
        assert wait_until(lambda: _crank_fresh(z), 30)
        assert con.wait_matching(keys.cmd_clinician("p")) and bci.wait_matching(keys.cmd_bci("p"))
        con.put(keys.cmd_clinician("p"), ClinicianCommand, action="arm", user="dr")
        assert wait_until(lambda: _phase(z) == "armed", 30)
        bci.put(keys.cmd_bci("p"), BciCommand, t_s=1.0, kind="switch")
        assert wait_until(emu.stimulating, 30)
        assert wait_until(lambda: any(o["amplitude_mA"] >= 5 for _, out in emu.outputs()
                                      for o in out), 30)  # the start-up ramp came through
        assert all(o["period_ms"] == 25.0 for _, out in emu.outputs() for o in out)  # 40 Hz
        t0 = time.monotonic()
        bci.put(keys.cmd_bci("p"), BciCommand, t_s=2.0, kind="switch")  # the patient's stop
        assert wait_until(lambda: emu.zero_since(t0) is not None, 10)
        stop_s = (emu.zero_since(t0) or 0.0) - t0
        assert wait_until(lambda: _phase(z) == "armed", 10)
        time.sleep(0.3)
        bci.put(keys.cmd_bci("p"), BciCommand, t_s=4.0, kind="switch")
        assert wait_until(emu.stimulating, 30)
        emu.inject("unplug")
        assert wait_until(lambda: _phase(z) == "estop", 10)
        reason = str(query_status(z, "p")["reason"])
    assert stop_s < 0.1, stop_s  # one period is 25 ms; a loaded machine gets slack
    assert "port lost" in reason


def test_kill_9_of_the_gateway_the_p24_stops_by_itself(tmp_path: Path) -> None:
    """The mid level's own timeout: 2 s after the last update the device stops."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with emulator("p24") as emu, gateway(tmp_path, endpoint, f"sciencemode4://{emu.port}",
                                         "start_policy=switch") as gw, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z, \
            Ergometer(z, "p"), Node(z, "p", "bci") as bci, Node(z, "p", "console") as con:
        assert wait_until(lambda: "gateway" in _alive(z), 60)
        assert wait_until(lambda: _crank_fresh(z), 30)
        assert con.wait_matching(keys.cmd_clinician("p")) and bci.wait_matching(keys.cmd_bci("p"))
        con.put(keys.cmd_clinician("p"), ClinicianCommand, action="arm", user="dr")
        assert wait_until(lambda: _phase(z) == "armed", 30)
        bci.put(keys.cmd_bci("p"), BciCommand, t_s=1.0, kind="switch")
        assert wait_until(emu.stimulating, 30)
        t_kill = time.monotonic()
        os.kill(gw.pid, signal.SIGKILL)
        assert wait_until(lambda: emu.zero_since(t_kill) is not None, 10)
        stopped_after_s = (emu.zero_since(t_kill) or 0.0) - t_kill
        watchdog = [m for _, m in list(emu.lines) if m.get("fault") == "watchdog"]
    assert 1.5 <= stopped_after_s <= 3.5, stopped_after_s
    assert watchdog
