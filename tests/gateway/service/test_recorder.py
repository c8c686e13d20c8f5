"""Session recording: BDF+ per stream with the session's events, replayable, kill-safe."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import zenoh

from bci.calibrate import BrainSwitchCalibrator
from bci.commands import run_detector
from bci.synthetic import EEGUser, make_eeg_session
from gateway import keys
from gateway.messages import BciCommand
from gateway.node import Node, zenoh_config
from gateway.recordings import read_recording
from gateway.service.config import build_config
from gateway.service.recorder import SessionRecorder
from gateway.service.runtime import Gateway, gateway_zenoh_config
from gateway.tools.console import console
from gateway.tools.replay import Stream, replay
from tests.gateway.helpers import EXAMPLES, ROOT, free_port
from tests.waiting import wait_until


def _gateway_cfg(tmp_path: Path, endpoint: str) -> object:
    return build_config({"session": "r", "link": "sciencemode2+emulator://",
                         "listen": [endpoint], "profile": str(EXAMPLES / "profile.toml"),
                         "start_policy": "switch", "journal_dir": str(tmp_path / "journal")})


def test_a_session_is_recorded_with_its_events_and_replays_to_the_same_decisions(
        tmp_path: Path) -> None:
    rng = np.random.default_rng(12)
    cal = BrainSwitchCalibrator().fit(make_eeg_session(rng, EEGUser(), n_trials=12))
    rec = make_eeg_session(rng, EEGUser(), n_trials=0, imagery_at_s=[10.0, 25.0],
                           duration_s=35.0, lead_s=5.0)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = _gateway_cfg(tmp_path, endpoint)
    with zenoh.open(gateway_zenoh_config(cfg)) as router, Gateway(cfg, router) as gw, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        console(z, "r", "arm", "therapist")
        with Node(z, "r", "replay") as rp, Node(z, "r", "bci") as bci:
            counts = replay(rp, [Stream(keys.signal_eeg("r"), rec)], wait_s=30)
            assert bci.wait_matching(keys.cmd_bci("r"), 10)
            bci.put(keys.cmd_bci("r"), BciCommand, t_s=12.5, kind="switch")
            rt = gw.runtime("r")
            assert rt.recorder is not None
            assert wait_until(lambda: rt.recorder is not None and "eeg" in rt.recorder.files
                              and rt.recorder.position_s() >= rec.duration_s - 0.05, 30)
            assert wait_until(lambda: rt.intake.accepted["cmd/bci"] == 1, 10)
    assert counts[keys.signal_eeg("r")] > 0
    files = sorted((tmp_path / "recordings").glob("r-*-eeg.bdf"))
    assert len(files) == 1
    back = read_recording(files[0])
    assert back.labels == rec.labels and back.fs_hz == rec.fs_hz
    n = rec.n_samples
    assert np.allclose(back.data[:, :n], rec.data, atol=0.001)  # 24 bit over +/- 5 mV
    texts = [a.text for a in back.annotations]
    assert any(t.startswith("cmd/clinician arm") for t in texts)
    assert any(t.startswith("cmd/bci switch") for t in texts)
    switch = next(a for a in back.annotations if a.text.startswith("cmd/bci"))
    assert abs(switch.onset_s - 12.5) < 1e-3  # the command's own stream time
    # the recorded session gives the brain switch the same decisions as the original
    det = cal.detector(rec.fs_hz)
    original = run_detector(det, rec.derivation("Cz-FCz"), rec.fs_hz)
    again = run_detector(cal.detector(rec.fs_hz), back.crop(0, rec.duration_s)
                         .derivation("Cz-FCz"), rec.fs_hz)
    assert len(original) >= 1 and np.allclose(original, again, atol=1e-6)
    events = [json.loads(x) for x in
              Path(str(files[0]).replace("-eeg.bdf", "-events.jsonl")).read_text().splitlines()]
    # the same events, durable in the sidecar; BDF+ keeps 40 characters of each (edflib)
    assert sorted(e["text"][:40] for e in events) == sorted(t[:40] for t in texts)
    assert any(t.startswith("phase armed -> idle: gateway shutdown") for t in texts)


KILL_SCRIPT = """
import sys, time
import numpy as np
from pathlib import Path
from gateway.messages import SignalChunk
from gateway.service.recorder import SessionRecorder
rec = SessionRecorder(Path(sys.argv[1]), "k")
for k in range(40):  # 40 chunks of 100 samples at 250 Hz = 16 s
    data = [[float(k * 100 + i) for i in range(100)], [0.0] * 100]
    rec.chunk("eeg", SignalChunk("amp", 1, k + 1, k * 0.4, 250.0, ["Cz", "FCz"], data))
rec.on_journal("phase", {"before": "idle", "after": "armed", "reason": "arm"})
print("ready", flush=True)
time.sleep(60)
"""


def test_a_killed_recorder_leaves_every_complete_record_and_every_event(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(tmp_path)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    proc.stdout.close()
    path = next(tmp_path.glob("k-*-eeg.bdf"))
    back = read_recording(path, allow_truncated=True)
    assert back.n_samples == 16 * 250  # every complete 1-s record
    assert np.allclose(back.data[0], np.clip(np.arange(4000), None, 5000.0), atol=0.001)
    events = next(tmp_path.glob("k-*-events.jsonl")).read_text()
    assert "phase idle -> armed" in events


def test_recorder_holds_a_missing_sample(tmp_path: Path) -> None:
    from gateway.messages import SignalChunk

    r = SessionRecorder(tmp_path, "c")
    r.chunk("eeg", SignalChunk("a", 1, 1, 0.0, 250.0, ["Cz"], [[1.0, None, 3.0]]))
    files = r.close()
    back = read_recording(files[0])
    assert np.allclose(back.data[0, :3], [1.0, 1.0, 3.0], atol=0.001)  # the gap held
    assert any("missing samples" in a.text for a in back.annotations)


def test_a_rate_change_starts_a_new_segment_and_loses_nothing(tmp_path: Path) -> None:
    from gateway.messages import SignalChunk

    rec = SessionRecorder(tmp_path, "seg")

    def feed(fs: float, seconds: float, t0: float) -> None:
        n = round(fs * seconds)
        x = np.sin(np.arange(n) / fs)[None, :].repeat(2, axis=0)
        for i in range(0, n, 16):
            rec.chunk("eeg", SignalChunk("replay", 1, i + 1, t0 + i / fs, fs, ["Cz", "FCz"],
                                         x[:, i:i + 16].tolist()))

    feed(250.0, 4.0, 0.0)
    feed(160.0, 3.0, 0.0)  # S001R14 replayed into the same session
    files = [p for p in rec.close() if p.suffix == ".bdf"]
    assert len(files) == 2 and files[1].name.endswith("-eeg-2.bdf")
    first, second = (read_recording(p) for p in files)
    assert first.fs_hz == 250.0 and first.duration_s >= 4.0
    assert second.fs_hz == 160.0 and second.duration_s >= 3.0
