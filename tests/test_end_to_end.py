"""The README's main command: the patient session end to end, as processes, and its report.

Runs ``python -m plant_sim demo`` (about 90 s: the session plays at real time) with each
stimulator link, both at once, and checks the scenario from the outside: the brain switch
starts (with the gaze confirmation) and, in EEG that carries the live pulse artefacts of the
stimulation (issue 23), stops the session; the gaze raises the cadence target, the blink
storm changes nothing, the injected link fault ends in zero output and
estop, every phase change the gateway published is in the journal, and the report opens in
headless Chromium with every plot.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from bci.metrics import HIT_AFTER_S
from plant_sim.demo_replay import replay_gaze
from plant_sim.e2e import FAULT_AT_S, STOP_IMAGERY_S
from safety.journal import read_journal
from tests.browser import Browser, chromium_path

ROOT = Path(__file__).resolve().parents[1]


DEVICES = ("rehastim2", "canopen")
"""The two demos run side by side (each mostly waits on real time). ``--device p24`` is the
same scenario on the P24 link: its session through the gateway is tested as processes in
``tests/test_p24_session.py`` (a third demo beside these on 2 cores starved the simulated
ergometer, and one after them took the suite past 10 minutes)."""
SIDE_BY_SIDE = 2


def _start(device: str, out: Path) -> tuple[Any, Path]:
    return (subprocess.Popen(
        [sys.executable, "-m", "plant_sim", "demo", "--out", str(out), "--device", device],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ}), out)


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[Any, Path]]]:
    """The first devices' demos, started together; the others started on demand."""
    running: dict[str, tuple[Any, Path]] = {}
    for device in DEVICES[:SIDE_BY_SIDE]:
        running[device] = _start(device, tmp_path_factory.mktemp(f"demo-{device}"))
    for device in DEVICES[SIDE_BY_SIDE:]:
        running[device] = (None, tmp_path_factory.mktemp(f"demo-{device}"))
    yield running
    for proc, _ in running.values():
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.communicate()


def _what_the_nodes_saw(out: Path, log: dict[str, Any]) -> str:
    """The commands, the refusals and the detector nodes' summaries: why a session went wrong
    (a failed run on a CI machine leaves only this message)."""
    nodes = [line.split(" INFO ", 1)[-1] for name in ("bci-run", "eog-run")
             for line in (out / "logs" / f"{name}.log").read_text().splitlines()
             if "pulses: {" in line]
    reasons = [(s["t"], s["phase"], s["reason"]) for k, s in enumerate(log["state"])
               if k == 0 or log["state"][k - 1]["reason"] != s["reason"]]
    return (f"cmd/bci {[round(m['t_s'], 2) for m in log['cmd/bci']]}; cmd/eog "
            f"{[(round(m['t_s'], 2), m['direction'], m['size']) for m in log['cmd/eog']]}; "
            f"states {reasons}; {nodes}")


@pytest.mark.timeout(400)
@pytest.mark.parametrize("device", DEVICES)
def test_demo_session_end_to_end(demos: dict[str, tuple[Any, Path]], device: str) -> None:
    proc, tmp_path = demos[device]
    if proc is None:
        demos[device] = proc, _ = _start(device, tmp_path)
    stdout, stderr = proc.communicate(timeout=380)
    assert proc.returncode == 0, stdout[-2000:] + stderr[-2000:]
    lines = stdout.strip().splitlines()
    page = Path(lines[-1])
    assert page == tmp_path.resolve() / "report" / "index.html" and page.is_file()
    log = json.loads((tmp_path / "session-log.json").read_text())
    phases = [s["phase"] for s in log["state"]]
    changes = [p for k, p in enumerate(phases) if k == 0 or phases[k - 1] != p]
    why = _what_the_nodes_saw(tmp_path, log)
    assert changes == ["idle", "armed", "running", "armed", "estop"], (changes, why)
    targets = [s["mode"]["cadence_target_rpm"] for s in log["state"]]
    assert targets[0] == 35.0 and targets[-1] == 40.0, why  # the gaze raised the target once
    assert not log["stim"][-1]["channels"]  # zero output at the end
    assert max(c["amplitude_mA"] for m in log["stim"] for c in m["channels"]) <= 60.0
    fault = "heartbeat lost" if device == "canopen" else "port lost"
    assert fault in log["state"][-1]["reason"]
    # nine deliberate blinks while stimulated change nothing (a stray gaze command in them is
    # measured, not excluded: docs/results/demo_artifacts.md, H24)
    before = [s for s in log["state"] if s["t"] <= 39.0][-1]
    during = [s for s in log["state"] if 39.0 < s["t"] <= 50.0]
    assert before["phase"] == "running" and before["mode"]["cadence_target_rpm"] == 40.0
    assert all(s["phase"] == "running" and s["mode"] == before["mode"] for s in during), during
    stray = [(m["t_s"], m["direction"]) for m in log["cmd/eog"] if 39.0 <= m["t_s"] <= 50.0]
    assert len(stray) <= 1, stray
    again = replay_gaze(tmp_path)  # offline, the recorded EOG with the pulses of `stim`
    late = re.findall(r"'late_pulses': (\d+)", (tmp_path / "logs" / "eog-run.log").read_text())
    assert late and (again["replayed"] == again["live"] or int(late[-1]) > 0), again
    stop = next(s for s in log["state"] if s["phase"] == "armed" and s["t"] > 0)
    # by the patient's stop imagery (in its hit window, contracts.md), while stimulated
    assert "patient switch" in stop["reason"], why
    assert STOP_IMAGERY_S + HIT_AFTER_S < stop["t"] < FAULT_AT_S, why
    assert any(m["channels"] for m in log["stim"] if 45.0 < m["t"] < 50.0)
    journal = read_journal(tmp_path / "journal" / "demo.jsonl")
    recorded = [r["after"] for r in journal if r["kind"] == "phase"]
    assert recorded[-len(changes) + 1:] == changes[1:]  # nothing published before journaled
    assert list((tmp_path / "recordings").glob("demo-*-eeg.bdf"))
    ts = [m["t"] for m in log["plant/state"]]
    assert all(b >= a for a, b in itertools.pairwise(ts))  # one time base, no jump
    assert any(t > 0 for t in ts)
    if chromium_path() is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: ./run test installs it with apt")
        pytest.skip("chromium not installed")
    with Browser(page.as_uri()) as b:
        n = b.evaluate("document.images.length")
        ok = b.evaluate("Array.from(document.images).every(i => i.complete && i.naturalWidth)")
        sections = b.evaluate("document.querySelectorAll('section h2').length")
        decisions = b.evaluate("document.querySelectorAll('#decisions tr').length")
        grouped = b.evaluate("document.querySelectorAll('#decision-summary tr').length")
        head = b.evaluate("document.getElementById('header').textContent")
        text = b.evaluate("document.getElementById('summary').textContent")
    assert n == 5 and ok and sections == 7 and decisions >= grouped - 1 >= 1
    assert "session" in head and "brain switch calibration" in head
    assert "estop" in text
