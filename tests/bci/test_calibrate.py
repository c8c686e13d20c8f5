from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from sklearn.base import clone

from bci.calibrate import BrainSwitchCalibrator, CalibrationData, rest_needed_min
from bci.commands import run_detector
from bci.metrics import score
from bci.synthetic import EEGUser, make_eeg_session
from gateway.recordings import Recording
from safety.errors import CalibrationError, ConfigError, NotCalibratedError


def test_responder_is_usable(fitted: BrainSwitchCalibrator) -> None:
    assert fitted.usable_
    model = fitted.discriminant_
    if model is None:
        lo, hi = fitted.band_hz_
    else:  # the band the discriminant weighs most (over its lags)
        assert fitted.pipeline_ == "discriminant" and fitted.band_hz_ == model.band_range_hz
        lo, hi = model.bands_hz[int(np.argmax(model.matrix().sum(axis=0)))]
    assert 20.0 <= lo < hi <= 36.0  # the ERS is at 25-30 Hz
    q = fitted.quality_
    assert q["auc"] > 0.75 and q["cv_tpr"] >= 0.5 and q["cv_fp_per_min"] <= 1.0
    assert q["chance_tpr"] < q["cv_tpr"]
    assert q["cv_chance_p"] <= 0.01 and 0 < q["cv_chance_tpr"] < q["cv_tpr"]
    assert fitted.refractory_s_ == pytest.approx(7.0)


def test_non_responder_is_not_usable() -> None:
    rec = make_eeg_session(np.random.default_rng(5), EEGUser(responder=False), n_trials=15)
    cal = BrainSwitchCalibrator().fit(rec)
    assert not cal.usable_
    assert "not usable" in cal.quality_["verdict"]


def test_few_trials_cannot_show_control() -> None:
    cal = BrainSwitchCalibrator()
    # 3 of 5 held-out hits at a chance TPR of 0.32: the contract's rule passes, chance does not
    p = 1.0 - sum(math.comb(5, k) * 0.32**k * 0.68**(5 - k) for k in range(3))
    assert not cal._passes(0.6, 0.0, p)
    assert cal._passes(0.6, 0.0, 0.002)
    assert not cal._passes(0.4, 0.0, 0.001) and not cal._passes(0.9, 1.5, 0.001)
    text = cal._verdict(0.6, 0.0, 0.32, p, False, 1.0, 3.0, 0.6)
    assert "too few trials" in text and f"{p:.2g}" in text


def test_the_chance_level_is_shared_by_the_pipelines_compared() -> None:
    """The choice took the best of four: 0.005 passes for one pipeline, not for the best of 4."""
    four = BrainSwitchCalibrator()
    one = BrainSwitchCalibrator(pipelines=("plain",))
    assert len(four.pipelines) == 4 and four._alpha == pytest.approx(0.0025)
    assert one._passes(0.6, 0.0, 0.005) and not four._passes(0.6, 0.0, 0.005)


def test_the_switch_that_runs_must_find_the_trials_itself() -> None:
    cal = BrainSwitchCalibrator()
    text = cal._verdict(0.62, 0.37, 0.2, 0.0007, False, 2.7, 1.5, 0.31)
    assert "fitted on the whole calibration finds only 0.31" in text


def test_the_rest_needed_is_poissons() -> None:
    assert rest_needed_min(2.0) == pytest.approx(1.5, abs=0.01)  # -ln(0.05) / 2 per min
    assert math.exp(-2.0 * rest_needed_min(2.0)) == pytest.approx(0.05)
    assert rest_needed_min(1.0) > rest_needed_min(2.0) > 0.0
    assert rest_needed_min(math.inf) == 0.0 == rest_needed_min(0.0)


def test_a_calibration_without_rest_cannot_claim_a_false_positive_rate() -> None:
    """Short rests and no rest baseline: too little rest to tell 2 FP/min, so not usable.

    The same user with a rest baseline first (as EEGMMIDB's R01/R02) is usable. Without the
    bound, the short-rest calibration passes the rest of the rule on ~1 min of rest.
    """
    user = EEGUser()
    short = make_eeg_session(np.random.default_rng(31), user, n_trials=20, rest_s=(4.5, 6.0),
                             lead_s=4.0)
    cal = BrainSwitchCalibrator().fit(short)
    q = cal.quality_
    assert q["cv_rest_min"] < q["rest_needed_min"] == pytest.approx(1.5, abs=0.01)
    assert q["cv_tpr"] >= 0.5 and q["cv_fp_per_min"] <= 1.0 and q["cv_chance_p"] <= 0.01
    assert not cal.usable_ and "min of rest outside the trials" in q["verdict"]
    assert "Record a minute of rest" in q["verdict"]
    lenient = BrainSwitchCalibrator(usable_fp_bound_per_min=math.inf).fit(short)
    assert lenient.usable_
    rested = make_eeg_session(np.random.default_rng(31), user, n_trials=20,
                              rest_s=(4.5, 6.0), lead_s=120.0)
    cal = BrainSwitchCalibrator().fit(rested)
    assert cal.usable_ and cal.quality_["cv_rest_min"] >= 1.5


def test_a_lower_false_positive_target_gives_fewer_false_switches() -> None:
    # the demo's stop switch (0.1/min: more than the calibration's rest can count, so the
    # conservative edge of the widest plateau) against the default (0.5/min) on three
    # default users' 10 minutes of idle EEG: fewer false switches, the trials still detected
    counts = {0.5: 0, 0.1: 0}
    hits = {0.5: 0, 0.1: 0}
    for seed in range(3):
        cal = make_eeg_session(np.random.default_rng([seed, 1]), EEGUser(), n_trials=20)
        idle = make_eeg_session(np.random.default_rng([seed, 2]), EEGUser(), n_trials=0,
                                imagery_at_s=[], duration_s=600.0)
        trials = make_eeg_session(np.random.default_rng([seed, 3]), EEGUser(), n_trials=10,
                                  lead_s=10.0)
        for target in counts:
            fitted = BrainSwitchCalibrator(target_fp_per_min=target).fit(cal)
            counts[target] += len(run_detector(fitted.detector(idle.fs_hz),
                                               idle.derivation("Cz-FCz"), idle.fs_hz, 10.0))
            found = run_detector(fitted.detector(trials.fs_hz), trials.derivation("Cz-FCz"),
                                 trials.fs_hz, 10.0)
            events = CalibrationData.from_recording(trials).events
            hits[target] += score(found, events, trials.duration_s).hits
    assert counts[0.1] < counts[0.5], counts
    assert counts[0.1] <= 0.25 * 30, counts  # at most 0.25/min over the 30 idle minutes
    assert hits[0.1] >= 0.8 * 30, hits


def test_json_round_trip(fitted: BrainSwitchCalibrator, tmp_path: Path) -> None:
    path = fitted.save(tmp_path / "cal.json")
    data = json.loads(path.read_text())
    assert data["format"] == "fesgate.bci.calibration/1"
    back = BrainSwitchCalibrator.load(path)
    assert back.params() == fitted.params()
    assert back.quality_ == fitted.quality_
    assert back.get_params() == fitted.get_params()


def test_bad_calibration_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        BrainSwitchCalibrator.load(tmp_path / "none.json")
    (tmp_path / "x.json").write_text('{"format": "other"}')
    with pytest.raises(ConfigError, match="not a brain-switch calibration"):
        BrainSwitchCalibrator.load(tmp_path / "x.json")


def test_estimator_conventions() -> None:
    cal = BrainSwitchCalibrator(target_fp_per_min=0.3)
    assert clone(cal).get_params()["target_fp_per_min"] == 0.3
    with pytest.raises(NotCalibratedError, match="not calibrated"):
        cal.params()


def test_too_few_events() -> None:
    rec = make_eeg_session(np.random.default_rng(1), EEGUser(), n_trials=2, lead_s=10.0)
    with pytest.raises(CalibrationError, match="at least 3 'feet' events, found 2"):
        BrainSwitchCalibrator().fit(rec)


def test_nan_calibration_signal() -> None:
    x = np.zeros(5000)
    x[10] = np.nan
    data = CalibrationData(x, 250.0, ())
    with pytest.raises(CalibrationError):
        BrainSwitchCalibrator(min_events=0).fit(data)


def test_excluding_a_block(responder_cal: Recording) -> None:
    data = CalibrationData.from_recording(responder_cal)
    held = data.excluding(100.0, 140.0)
    assert held.used_spans == [(0.0, 100.0), (140.0, data.stop_s)]
    cal = BrainSwitchCalibrator().fit(held)
    n_inside = sum(1 for e in data.events if 100.0 <= e.onset_s < 140.0)
    assert cal.quality_["n_events"] <= len(data.events) - n_inside


def test_a_calibration_whose_own_switch_misses_its_trials_is_not_usable() -> None:
    """Dev user 74: cross-validation 10 of 16 held-out trials, the discriminant fitted on
    all of them finds 5 (out of fold); on new data it found 2 of 20 (it was called usable)."""
    from bci.population import draw_user, make_session

    rng = np.random.default_rng(74)
    user = draw_user(rng)
    fitted = BrainSwitchCalibrator().fit(make_session(rng, user, kind="calibration"))
    q = fitted.quality_
    assert user.responder and q["cv_tpr"] >= 0.5 and q["cv_chance_p"] <= fitted._alpha
    assert q["calibration_tpr"] < 0.5 and not fitted.usable_
    assert "fitted on the whole calibration finds only" in q["verdict"]
