"""The gaze calibration's ``lowpass_hz`` (issue 23): filter, file round trip, older files."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from eog.classify import GazeCalibrator
from eog.dsp import SEED_LOWPASS_HZ, EOGFilter, design_eog_filter
from eog.online import GazeDetector
from gateway.recordings import Recording
from safety.errors import SignalError


def _gain(sos: np.ndarray, f_hz: float, fs_hz: float) -> float:
    _, h = signal.sosfreqz(sos, worN=[f_hz], fs=fs_hz)
    return float(abs(h[0]))


@pytest.mark.parametrize("fs_hz", [128.0, 250.0, 500.0])
def test_a_low_pass_keeps_eye_movements_and_takes_the_pulse_rate_out(fs_hz: float) -> None:
    seed = design_eog_filter(fs_hz)
    low = design_eog_filter(fs_hz, lowpass_hz=15.0)
    assert _gain(low, 2.0, fs_hz) > 0.99 and _gain(seed, 2.0, fs_hz) > 0.99
    assert _gain(low, 40.0, fs_hz) < 0.03 < 0.3 < _gain(seed, 40.0, fs_hz)
    assert np.array_equal(design_eog_filter(fs_hz, lowpass_hz=SEED_LOWPASS_HZ), seed)
    with pytest.raises(SignalError, match="at least 5 Hz"):
        design_eog_filter(fs_hz, lowpass_hz=2.0)


def test_the_detector_filters_as_its_calibration_did(calibrated: GazeCalibrator) -> None:
    cal = GazeCalibrator(lowpass_hz=15.0)
    cal.__dict__.update({k: v for k, v in calibrated.__dict__.items() if k.endswith("_")})
    det = GazeDetector(cal)
    x = np.random.default_rng(0).normal(size=(2, 500))
    want = EOGFilter(cal.fs_hz_, lowpass_hz=15.0).update(x)
    assert np.allclose(det._filter.update(x), want)
    assert not np.allclose(GazeDetector(calibrated)._filter.update(x), want)


def test_the_low_pass_is_kept_in_the_file_and_older_files_get_the_seeds(
        sessions: tuple[Recording, Recording], tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        cal = GazeCalibrator(lowpass_hz=15.0).fit(sessions[0])
    back = GazeCalibrator.load(cal.save(tmp_path / "low.json"))
    assert back.lowpass_hz == 15.0
    assert [r.as_dict() for r in back.classify(sessions[1])] == \
        [r.as_dict() for r in cal.classify(sessions[1])]
    d = json.loads((tmp_path / "low.json").read_text())
    del d["settings"]["lowpass_hz"]  # a file written before the setting existed
    (tmp_path / "old.json").write_text(json.dumps(d))
    assert GazeCalibrator.load(tmp_path / "old.json").lowpass_hz == SEED_LOWPASS_HZ
