"""The clinician's terminal view against a running gateway."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import zenoh

from gateway import keys
from gateway.messages import BciCommand
from gateway.node import Node, zenoh_config
from gateway.service.config import build_config
from gateway.service.runtime import Gateway, gateway_zenoh_config
from gateway.tools.console import console
from tests.gateway.helpers import EXAMPLES, ROOT, Ergometer, free_port


def test_monitor_shows_phase_mode_cadence_and_commands(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = build_config({"session": "m", "link": "sciencemode2+emulator://",
                        "listen": [endpoint], "profile": str(EXAMPLES / "profile.toml"),
                        "start_policy": "switch", "journal_dir": str(tmp_path / "j")})
    with zenoh.open(gateway_zenoh_config(cfg)) as router, Gateway(cfg, router), \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        console(z, "m", "arm", "dr")
        with Ergometer(z, "m", cadence_rpm=30.0), Node(z, "m", "bci") as bci:
            mon = subprocess.Popen([sys.executable, "-m", "gateway", "monitor", "--session",
                                    "m", "--connect", endpoint, "--once", "--after-s", "4"],
                                   cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True)
            assert bci.wait_matching(keys.cmd_bci("m"), 10)
            time.sleep(2.0)
            bci.put(keys.cmd_bci("m"), BciCommand, t_s=1.0, kind="switch")
            out, err = mon.communicate(timeout=60)
    assert mon.returncode == 0, err
    assert "phase   running" in out and "patient switch" in out
    assert "cadence  30.0 rpm" in out
    assert "bci: switch" in out and "ch1" in out and "sciencemode2" in out
