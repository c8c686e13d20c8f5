"""The synthetic EOG population and the seed's plain method (issue 17)."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

from eog.classify import GazeCalibrator
from eog.directions import GazeClass, parse_trial_label
from eog.dsp import design_eog_filter, detect_mains
from eog.plain import PlainGazeClassifier, trial_centroid, trial_features
from eog.population import GazeUser, draw_user, make_session


def test_users_are_seeded_and_span_the_ranges() -> None:
    users = [draw_user(np.random.default_rng(s)) for s in range(300)]
    assert draw_user(np.random.default_rng(3)) == users[3]
    gh = np.array([u.gain_h_uV_per_deg for u in users])
    gv = np.array([u.gain_v_uV_per_deg for u in users])
    assert gh.min() < 9 and gh.max() > 24 and gv.min() < 9 and gv.max() > 24
    assert abs(np.corrcoef(gh, gv)[0, 1]) < 0.2  # drawn apart per axis
    assert any(u.ac_tau_s is None for u in users) and any(u.ac_tau_s for u in users)
    assert any(u.band_limit_hz for u in users) and any(u.baseline_corrected for u in users)
    assert min(u.trial_s for u in users) < 1.1 and max(u.trial_s for u in users) > 3.9
    assert max(abs(u.crosstalk_h_to_v) for u in users) > 0.18


def test_sessions_have_every_class_and_the_null_trials() -> None:
    rec = make_session(np.random.default_rng(1), GazeUser(), n_per_class=2, n_null=3)
    kinds = [parse_trial_label(a.text) for a in rec.annotations]
    assert len({k.label for k in kinds if isinstance(k, GazeClass)}) == 16
    assert kinds.count("blink") == 3 and kinds.count("rest") == 3


def test_the_plain_centroid_is_the_seeds() -> None:
    fs = 100.0
    hv = np.zeros((2, 300))
    hv[0, 120:200] = np.linspace(0, 100, 80)  # a ramp to 100 uV on H
    hv[1, 120:200] = 10.0
    c = trial_centroid(hv, fs, 1.0, 1.5)
    # samples with a norm >= 80 % of the maximum: the last fifth of the ramp
    assert c[0] == pytest.approx(np.mean(np.linspace(0, 100, 80)[np.hypot(
        np.linspace(0, 100, 80), 10.0) >= 0.8 * np.hypot(100, 10)]), rel=1e-6)
    assert c[1] == pytest.approx(10.0)


def test_mains_is_notched_where_the_calibration_finds_it() -> None:
    from scipy import signal

    sos = design_eog_filter(128.0, mains_hz=(50.0, 60.0))
    _, h = signal.sosfreqz(sos, worN=[5.0, 50.0, 60.0], fs=128.0)
    gain = np.abs(h)
    assert gain[0] > 0.95 and gain[1] < 0.05 and gain[2] < 0.05
    assert design_eog_filter(128.0).shape == design_eog_filter(128.0, mains_hz=()).shape
    quiet = GazeUser(fs_hz=250.0, mains_uV=0.0)
    hum = dataclasses.replace(quiet, mains_hz=60.0, mains_uV=40.0)
    for user, want in ((quiet, ()), (hum, (60.0,))):
        rec = make_session(np.random.default_rng(5), user, n_per_class=1, n_null=1)
        assert detect_mains(rec.data, rec.fs_hz) == want
        assert GazeCalibrator().fit(make_session(np.random.default_rng(6), user,
                                                 n_per_class=2)).mains_hz_ == want


def test_ours_is_not_below_the_plain_method_with_mains_and_dc_coupling() -> None:
    """A DC-coupled 500 Hz user with 60 Hz mains of 67 uV: the case that failed calibration
    before the notch (no detectable saccade in the whole calibration)."""
    warnings.simplefilter("ignore")
    user = dataclasses.replace(draw_user(np.random.default_rng(4)), ac_tau_s=None,
                               mains_hz=60.0, mains_uV=67.0)
    rng = np.random.default_rng(99)
    cal, test = make_session(rng, user), make_session(rng, user)
    kinds = [parse_trial_label(a.text) for a in test.annotations]
    ours = [r.gaze for r in GazeCalibrator().fit(cal).classify(test)]
    plain = PlainGazeClassifier().fit(cal).classify(test)

    def acc(got: list[GazeClass | None]) -> float:
        return float(np.mean([g == k for g, k in zip(got, kinds, strict=True)
                              if isinstance(k, GazeClass)]))

    assert acc(ours) >= 0.9 and acc(ours) >= acc(plain)


def test_calibration_chooses_between_the_pipelines(tmp_path: Path) -> None:
    warnings.simplefilter("ignore", UserWarning)
    user = GazeUser(baseline_corrected=True)  # steps between epochs: where the seed's wins
    rng = np.random.default_rng(8)
    cal_rec, test = make_session(rng, user, n_per_class=4), make_session(rng, user,
                                                                         n_per_class=2)
    cal = GazeCalibrator().fit(cal_rec)
    q = cal.quality_
    exc, cen = q["cv_accuracy_excursion"], q["cv_accuracy_trial_centroid"]
    assert 0.0 <= exc <= 1.0 and 0.0 <= cen <= 1.0
    want = "trial-centroid" if cen > exc + 1.0 / q["cv_trials"] else "excursion"
    assert cal.pipeline_ == q["pipeline"] == want
    back = GazeCalibrator.load(cal.save(tmp_path / "cal.json"))
    assert back.pipeline_ == cal.pipeline_
    assert [r.gaze for r in back.classify(test)] == [r.gaze for r in cal.classify(test)]
    # the seed's pipeline with blink and rest learned as classes gives them no command
    cal.pipeline_ = "trial-centroid"
    kinds = [parse_trial_label(a.text) for a in test.annotations]
    got = [r.gaze for r in cal.classify(test)]
    assert len(got) == len(kinds)
    null = [g for g, k in zip(got, kinds, strict=True) if isinstance(k, str)]
    assert any(g is None for g in null)  # learned as classes; the CV weighs how well
    x, _ = trial_features(test, "EOG H", "EOG V")
    assert got == cal.trial_model_.predict(x)


def test_a_calibration_file_with_an_unknown_pipeline(tmp_path: Path,
                                                     calibrated: GazeCalibrator) -> None:
    import json

    from safety.errors import ConfigError

    d = calibrated.to_dict()
    d["pipeline"] = "deep-net"
    (tmp_path / "cal.json").write_text(json.dumps(d))
    with pytest.raises(ConfigError, match="unknown gaze pipeline 'deep-net'"):
        GazeCalibrator.load(tmp_path / "cal.json")
