"""XDF recordings (issue 21, item 4): stream choice, clock, units, markers, the CLIs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gateway.recordings import read_recording
from safety.errors import RecordingError
from tests.xdf_writer import XdfStream, write_xdf

FS = 250.0


def _eeg(seconds: float = 20.0, t0: float = 1000.0, units: str = "microvolts") -> XdfStream:
    n = int(seconds * FS)
    rng = np.random.default_rng(0)
    t = t0 + np.arange(n) / FS
    x = rng.normal(0, 10, (n, 2))
    x[:, 0] += 50 * np.sin(2 * np.pi * 10 * (t - t0))
    return XdfStream("amp", "EEG", FS, ["Cz", "FCz"], t, x.tolist(), [units, units])


def _markers(times: list[float], texts: list[str]) -> XdfStream:
    return XdfStream("cues", "Markers", 0.0, ["cue"], np.asarray(times), [[s] for s in texts])


def test_the_eeg_stream_on_its_own_clock_with_markers_as_annotations(tmp_path: Path) -> None:
    eeg = _eeg()
    other = XdfStream("ergo", "Ergometer", 100.0, ["cadence"], 1000.0 + np.arange(2000) / 100,
                      [[1.0]] * 2000)
    path = write_xdf(tmp_path / "s.xdf", [eeg, _markers([1003.0, 1010.5, 999.0],
                                                        ["feet", "rest", "before"]), other])
    rec = read_recording(path)
    assert rec.labels == ("Cz", "FCz") and rec.fs_hz == FS and rec.units == ("uV", "uV")
    assert rec.data.shape == (2, int(20 * FS))
    np.testing.assert_allclose(rec.data[0], np.asarray(eeg.values)[:, 0], atol=1e-3)  # float32
    got = [(round(a.onset_s, 6), a.text) for a in rec.annotations]
    assert got == [(3.0, "feet"), (10.5, "rest")]  # a marker before the first sample is left out
    assert read_recording(path, stream="ergo").labels == ("cadence",)
    misnamed = tmp_path / "s.edf"  # known by content, not by name
    misnamed.write_bytes(path.read_bytes())
    assert read_recording(misnamed).labels == ("Cz", "FCz")
    assert read_recording(path, stream="eeg", channels=["Cz"]).labels == ("Cz",)


def test_volts_become_microvolts_and_bad_choices_say_what_is_there(tmp_path: Path) -> None:
    eeg = _eeg(units="V")
    eeg.values = (np.asarray(eeg.values) * 1e-6).tolist()
    second = _eeg()
    second.name = "amp2"
    path = write_xdf(tmp_path / "two.xdf", [eeg, second])
    with pytest.raises(RecordingError, match="2 signal streams, choose one with --stream"):
        read_recording(path)
    with pytest.raises(RecordingError, match=r"no signal stream named or typed 'emg'.*'amp'"):
        read_recording(path, stream="emg")
    rec = read_recording(path, stream="amp")
    assert np.abs(rec.data).max() > 20  # uV, not V
    broken = tmp_path / "broken.xdf"
    broken.write_bytes(path.read_bytes()[:300])
    with pytest.raises(RecordingError, match="XDF"):
        read_recording(broken)


def test_a_stream_with_lost_samples_is_refused(tmp_path: Path) -> None:
    eeg = _eeg()
    keep = np.r_[0:1000, 1100:len(eeg.times)]
    eeg.times, eeg.values = eeg.times[keep], [eeg.values[k] for k in keep]
    with pytest.raises(RecordingError, match=r"gap of 0\.40"):
        read_recording(write_xdf(tmp_path / "gap.xdf", [eeg]))


def test_bci_detect_reads_xdf(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The offline CLI on an XDF of synthetic EEG with its cues as a marker stream."""
    from bci.__main__ import main
    from bci.synthetic import EEGUser, make_eeg_session

    rec = make_eeg_session(np.random.default_rng(3), EEGUser(), n_trials=12, lead_s=30.0)
    t0 = 5000.0
    t = t0 + np.arange(rec.data.shape[1]) / rec.fs_hz
    eeg = XdfStream("amp", "EEG", rec.fs_hz, list(rec.labels), t, rec.data.T.tolist())
    cues = _markers([t0 + a.onset_s for a in rec.annotations], [a.text for a in rec.annotations])
    path = write_xdf(tmp_path / "cal.xdf", [cues, eeg])
    assert main(["evaluate", "--calibration", str(path), "--input", str(path), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["metrics"]["n_events"] == 12  # the cues came through as annotations
    assert shown["metrics"]["tpr"] >= 0.5  # on the EEG stream's clock: detections at the cues


def test_a_nan_in_a_channel_not_read_does_not_refuse_the_stream(tmp_path: Path) -> None:
    from gateway.recordings import derivation_labels

    eeg = _eeg()
    values = np.asarray(eeg.values)
    eeg.values = np.c_[values, np.full(len(values), np.nan)].tolist()
    eeg.labels = [*eeg.labels, "Resp"]
    eeg.units = [*eeg.units, "microvolts"]
    path = write_xdf(tmp_path / "nan.xdf", [eeg])
    with pytest.raises(RecordingError, match="NaN"):
        read_recording(path)
    rec = read_recording(path, channels=lambda labels: derivation_labels("Cz-FCz", labels))
    assert rec.labels == ("Cz", "FCz") and np.isfinite(rec.data).all()
    assert read_recording(path, channels=["fcz"]).labels == ("FCz",)
    with pytest.raises(RecordingError, match=r"nan.xdf: no channel 'Pz'; channels present: "
                                             r"Cz, FCz, Resp"):
        read_recording(path, channels=lambda labels: derivation_labels("Cz-Pz", labels))
