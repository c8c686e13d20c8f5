"""The chosen stimulation frequency keeps the pulse artefacts out of the switch's band."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from bci.__main__ import main
from bci.calibrate import BrainSwitchCalibrator
from bci.stim_artifacts import ArtifactPatient, StimPeriod, pulse_artifacts, pulses_of
from gateway.recordings import Recording
from gateway.stim_frequency import choose_frequency


def _band_power(frequency_hz: float, band: tuple[float, float], fs_hz: float) -> float:
    patient = ArtifactPatient.draw(np.random.default_rng(3), peak_ratio=50.0, beta_uV=1.0)
    n = int(40 * fs_hz)
    x = pulse_artifacts(n, fs_hz, 0.0, pulses_of([StimPeriod(0.0, 40.0,
                                                             frequency_hz=frequency_hz)]),
                        patient)
    f, p = signal.welch(x[0] - x[1], fs_hz, nperseg=int(4 * fs_hz))
    inside = (f >= band[0]) & (f < band[1])
    return float(np.sum(p[inside]) * (f[1] - f[0]))


@pytest.mark.parametrize("fs_hz", [250.0, 1000.0])
def test_the_chosen_frequency_takes_the_artefact_out_of_the_band(fs_hz: float) -> None:
    band = (20.0, 30.0)
    choice = choose_frequency(band, fs_hz, (20.0, 50.0), 25.0)
    assert choice.clear and choice.changed
    inside, chosen = _band_power(25.0, band, fs_hz), _band_power(choice.frequency_hz, band,
                                                                   fs_hz)
    assert chosen < inside / 20  # the lines are gone; the spikes' broadband floor remains


def test_cli_advises_from_a_calibration(fitted: BrainSwitchCalibrator, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    path = fitted.save(tmp_path / "cal.json")
    lo, hi = fitted.band_hz_
    inside = round((lo + hi) / 2)
    code = main(["stim-frequency", "--calibration", str(path), "--allowed-hz", "10:50",
                 "--current-hz", str(inside), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["changed"] and out["clear"]
    assert out["band_hz"] == [lo, hi] and out["current_hz"] == inside
    f = out["frequency_hz"]
    assert all(k * f <= lo - 3 or k * f >= hi + 3 for k in range(1, 20) if k * f < 125)
    code = main(["stim-frequency", "--calibration", str(path), "--allowed-hz",
                 f"{inside}:{inside}", "--current-hz", str(inside)])
    assert code == 3 and "no allowed frequency" in capsys.readouterr().out
    code = main(["stim-frequency", "--calibration", str(path), "--allowed-hz", "5:80"])
    err = capsys.readouterr().err
    assert code == 1 and "10-50 Hz" in err and len(err.strip().splitlines()) == 1


def test_cli_keeps_the_profiles_frequency_when_clear(responder_cal: Recording, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    root = Path(__file__).resolve().parents[2]
    cal = BrainSwitchCalibrator(band_range_hz=(14.0, 30.0),  # a band that leaves 40 Hz clear
                                pipelines=("band-search+gate", "band-search")).fit(responder_cal)
    path = cal.save(tmp_path / "cal.json")
    code = main(["stim-frequency", "--calibration", str(path), "--allowed-hz", "20:50",
                 "--profile", str(root / "examples" / "profile.toml"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["current_hz"] == 40.0
    assert out["frequency_hz"] == 40.0 and not out["changed"]
