"""The emulators' stdin injections (contracts.md): checked, and a bad line never ends the reader."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from plant_sim.emulate_cli import parse_injection

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(("msg", "match"), [
    ([], "expected an object"),
    ({"fault": "unplug"}, "expected an object"),
    ({"inject": "electrode_error", "ch": 99}, "ch must be a channel 1-8, got 99"),
    ({"inject": "electrode_error", "ch": float("inf")}, "ch must be a channel 1-8"),
    ({"inject": "electrode_error", "ch": True}, "ch must be a channel 1-8"),
    ({"inject": "drop_acks", "n": -1}, "n must be a whole number 1-1000"),
    ({"inject": "drop_acks", "n": 1e12}, "n must be a whole number 1-1000"),
    ({"inject": "delay_acks", "s": float("nan")}, "s must be a delay 0-10 s"),
    ({"inject": "unplug", "ch": 2}, r"unplug takes no arguments, not \['ch'\]"),
])
def test_a_bad_injection_is_refused_with_what_is_wrong(msg: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_injection(msg)


def test_good_injections_pass_unchanged() -> None:
    assert parse_injection({"inject": "electrode_error", "ch": 3}) == ("electrode_error",
                                                                       {"ch": 3})
    assert parse_injection({"inject": "drop_acks", "n": 3}) == ("drop_acks", {"n": 3})
    assert parse_injection({"inject": "delay_acks", "s": 0}) == ("delay_acks", {"s": 0})
    assert parse_injection({"inject": "heartbeat_stop"}) == ("heartbeat_stop", {})


@pytest.mark.parametrize("device", ["rehastim2", "p24"])
def test_the_reader_outlives_bad_lines(device: str) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "plant_sim", "emulate", "--device", device],
                            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdin is not None and proc.stdout is not None and proc.stderr is not None
    try:
        assert "port" in json.loads(proc.stdout.readline())
        bad = ['not json', '{"inject": "electrode_error", "ch": 1e400}', '',
               '{"inject": "drop_acks", "n": "x"}', '[]']
        proc.stdin.write("\n".join([*bad, '{"inject": "electrode_error", "ch": 3}']) + "\n")
        proc.stdin.flush()
        lines = []
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not any("fault" in x for x in lines):
            lines.append(json.loads(proc.stdout.readline()))
        errors = [x["error"] for x in lines if "error" in x]
        assert len(errors) == 4 and all(e.startswith("bad injection ") for e in errors), lines
        assert lines[-1]["fault"] == "electrode" and lines[-1]["ch"] == 3
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert "Traceback" not in proc.stderr.read()
        for f in (proc.stdin, proc.stdout, proc.stderr):
            f.close()
