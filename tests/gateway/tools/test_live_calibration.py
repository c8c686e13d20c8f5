"""Live calibration sessions (``bci|eog calibrate --session``): cues in stream time, recording,
fit, verdict; the platform's session with each detector's own fit."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from bci.calibrate import BrainSwitchCalibrator
from bci.synthetic import EEGUser, make_eeg_session
from eog.classify import GazeCalibrator
from eog.directions import Direction, Size
from eog.synthetic import Trial, make_eog_session
from gateway import keys
from gateway.node import Node, zenoh_config
from gateway.recordings import Recording, read_recording, write_recording
from gateway.tools.calibrate import CalibrationSession, bci_schedule, eog_schedule
from gateway.tools.replay import Stream, replay
from tests.gateway.helpers import ROOT, free_port


def _patient_eeg(schedule: list[Any], responder: bool, seed: int) -> Recording:
    """A synthetic patient who imagines foot movement at every ``feet`` cue."""
    onsets = [c.onset_s for c in schedule if c.kind == "feet"]
    return make_eeg_session(np.random.default_rng(seed), EEGUser(responder=responder),
                            n_trials=0, imagery_at_s=onsets, duration_s=schedule[-1].onset_s + 2)


def _run(kind: str, schedule: list[Any], rec: Recording) -> tuple[Recording, list[dict[str, Any]]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cues: list[dict[str, Any]] = []
    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as zc, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as za:
        sub = router.declare_subscriber(keys.cue("c"), lambda s: cues.append(
            json.loads(bytes(s.payload.to_bytes()))))
        with Node(zc, "c", "calib") as cn, Node(za, "c", "amp") as amp:
            session = CalibrationSession(cn, kind, schedule)
            key = keys.signal_eeg("c") if kind == "bci" else keys.signal_eog("c")
            replay(amp, [Stream(key, rec)], wait_s=30)
            assert session.done.wait(60)
            out = session.recording()
            session.close()
            assert cn.wait_matching(keys.cue("c"), 5)
        sub.undeclare()
    return out, cues


def test_schedules_follow_the_protocols() -> None:
    b = bci_schedule(20, seed=1)
    feet = [c for c in b if c.kind == "feet"]
    assert len(feet) == 20 and all(c.duration_s == 4.0 for c in feet)
    gaps = np.diff([c.onset_s for c in feet])
    assert np.all(gaps >= 12.0) and np.all(gaps <= 16.0) and b[-1].kind == "done"
    e = eog_schedule(2, seed=1)
    gaze = [c for c in e if c.kind == "gaze"]
    assert len(gaze) == 32 and {(c.direction, c.size) for c in gaze} == {
        (d, s) for d in ("R", "UR", "U", "UL", "L", "DL", "D", "DR") for s in ("short", "long")}
    assert all(e[i + 1].kind == "rest" for i, c in enumerate(e) if c.kind == "gaze")


def test_bci_calibration_of_a_responder_and_a_non_responder(tmp_path: Path) -> None:
    schedule = bci_schedule(12, seed=3)
    rec = _patient_eeg(schedule, True, 5)
    got, cues = _run("bci", schedule, rec)
    assert [a.onset_s for a in got.annotations if a.text == "feet"] == \
        [c.onset_s for c in schedule if c.kind == "feet"]
    assert got.duration_s >= schedule[-1].onset_s  # the whole schedule was recorded
    assert np.allclose(got.data, rec.data[:, :got.n_samples])  # as streamed
    assert [c["kind"] for c in cues] == [c.kind for c in schedule]  # every cue, in order
    cal = BrainSwitchCalibrator(target_label="feet").fit(got)
    assert cal.usable_, cal.quality_["verdict"]
    path = write_recording(tmp_path / "cal.edf", got)
    assert len(read_recording(path).events("feet")) == 12
    schedule = bci_schedule(12, seed=4)
    got, _ = _run("bci", schedule, _patient_eeg(schedule, False, 6))
    cal = BrainSwitchCalibrator(target_label="feet").fit(got)
    assert not cal.usable_ and cal.quality_["verdict"]  # the therapist is told plainly


def test_eog_calibration_from_cues() -> None:
    schedule = eog_schedule(2, seed=2, n_blink=4, n_rest=3)
    trials = [Trial(c.onset_s, c.kind, Direction(c.direction) if c.direction else None,
                    Size(c.size) if c.size else None)
              for c in schedule if c.kind in ("gaze", "blink") and c.trial > 0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        rec = make_eog_session(np.random.default_rng(7), trials=trials,
                               duration_s=schedule[-1].onset_s + 2)
        got, _ = _run("eog", schedule, rec)
        cal = GazeCalibrator().fit(got)
    assert len(cal.classes_) == 16 and cal.usable_, cal.quality_["verdict"]


def _calibrate_live(kind: str, session: str, calibrate_args: list[str], stream: str,
                    recording: Path) -> dict[str, Any]:
    """Run ``python -m KIND calibrate --session`` against a replay of ``recording`` at max
    speed through a router; return its JSON summary."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])):
        cal = subprocess.Popen([sys.executable, "-m", kind, "calibrate", "--session", session,
                                *calibrate_args, "--connect", endpoint, "--json",
                                "--timeout-s", "120"],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
        rp = subprocess.run([sys.executable, "-m", "gateway", "replay", "--session", session,
                             stream, str(recording), "--speed", "max", "--connect", endpoint],
                            cwd=ROOT, capture_output=True, text=True, timeout=120)
        out, err = cal.communicate(timeout=180)
    assert rp.returncode == 0, rp.stderr
    assert cal.returncode == 0, err
    summary: dict[str, Any] = json.loads(out)
    return summary


def test_calibrate_cli_with_replay(tmp_path: Path) -> None:
    # a rehearsal without an amplifier: synth at calibrate's own cues (issue 18)
    subprocess.run([sys.executable, "-m", "bci", "synth", "--out", str(tmp_path / "patient.edf"),
                    "--schedule", "calibrate", "--n-trials", "10", "--seed", "9"], cwd=ROOT,
                   check=True, capture_output=True)
    summary = _calibrate_live("bci", "p", ["--trials", "10", "--out", str(tmp_path)], "--eeg",
                              tmp_path / "patient.edf")
    assert summary["usable"] is True and Path(summary["calibration"]).is_file()
    assert len(read_recording(summary["recording"]).events("feet")) == 10
    live = sorted(tmp_path.glob("p-bci-calibration-*-eeg.bdf"))  # written as it arrived
    assert len(live) == 1 and read_recording(live[0]).duration_s >= 100.0


def test_the_old_gateway_commands_say_where_they_moved() -> None:
    for old, new in (("calibrate", "python -m bci calibrate --session"),
                     ("demo", "python -m plant_sim demo")):
        p = subprocess.run([sys.executable, "-m", "gateway", old, "--session", "s", "--kind",
                            "bci"], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert p.returncode != 0 and p.stdout == ""
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and new in lines[0], p.stderr


def test_eog_calibrate_cli_with_replay(tmp_path: Path) -> None:
    subprocess.run([sys.executable, "-m", "eog", "synth", "--out", str(tmp_path / "eyes.edf"),
                    "--schedule", "calibrate", "--n-per-class", "2", "--schedule-seed", "4"],
                   cwd=ROOT, check=True, capture_output=True)
    summary = _calibrate_live("eog", "e", ["--trials", "2", "--seed", "4", "--out",
                                           str(tmp_path / "cal")], "--eog", tmp_path / "eyes.edf")
    back = GazeCalibrator.load(summary["calibration"])
    assert len(back.classes_) == 16 and summary["usable"] is True
    assert len(read_recording(summary["recording"]).events("gaze:R:short")) == 2
