"""CANopen across processes: the emulator behind an emulated slcan adapter on a pty."""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from gateway.links.base import open_link
from safety.guard import zero
from tests.gateway.links.test_sciencemode2_link import FAST, safe

ROOT = Path(__file__).resolve().parents[2]


def test_link_drives_the_emulator_in_another_process() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "plant_sim", "emulate", "--device",
                             "canopen"], cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdin is not None
    lines: queue.Queue[dict[str, Any]] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(json.loads(line))

    try:
        first = json.loads(proc.stdout.readline())
        assert first["interface"] == "slcan"
        threading.Thread(target=pump, daemon=True).start()
        link = open_link(f"canopen+slcan://{first['port']}?node=16", FAST, bitrate=1_000_000,
                         sleep_after_open=0.0)
        try:
            link.send(safe((1, 20.0, 300.0)))
            outputs = _collect(lines, lambda x: x.get("output") == [
                {"ch": 1, "amplitude_mA": 20, "pulse_width_us": 300, "mode": 0}])
            assert outputs
            link.send(zero(0))
            assert _collect(lines, lambda x: x.get("output") == [])
        finally:
            link.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        proc.stdout.close()
        proc.stdin.close()


def _collect(lines: queue.Queue[dict[str, Any]], pred: Any, timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if pred(lines.get(timeout=0.1)):
                return True
        except queue.Empty:
            continue
    return False
