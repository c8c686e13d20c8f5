"""The saccade threshold chosen per user by cross-validation (issue 17)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from eog.classify import SACCADE_LAMBDAS, GazeCalibrator
from eog.dsp import SPEED_CUTOFF_HZ, SPEED_CUTOFFS_HZ
from eog.features import LAMBDA
from eog.online import GazeDetector, run_detector
from eog.population import GazeUser, make_session
from eog.scoring import score_commands
from safety.errors import ConfigError


def _fit(rec: object) -> GazeCalibrator:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return GazeCalibrator().fit(rec)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def weak() -> GazeCalibrator:
    """Small gains, short saccades, noisy electrodes: the default threshold misses saccades."""
    user = GazeUser(fs_hz=250.0, gain_h_uV_per_deg=9.0, gain_v_uV_per_deg=8.0,
                             noise_uV=9.0, short_deg=4.0, long_deg=9.0, trial_s=1.8)
    return _fit(make_session(np.random.default_rng(5), user))


def test_a_lower_threshold_only_when_it_gets_more_trials_right(weak: GazeCalibrator) -> None:
    q = weak.quality_
    by = q["cv_accuracy_by_saccade_threshold"]
    keys = [f"{lam:g} x noise, {hz:g} Hz" for hz in SPEED_CUTOFFS_HZ for lam in SACCADE_LAMBDAS]
    assert list(by) == keys
    assert q["saccade_lambda"] == weak.saccade_lambda_ in SACCADE_LAMBDAS
    assert q["speed_cutoff_hz"] == weak.speed_cutoff_hz_ in SPEED_CUTOFFS_HZ
    margin = 1.0 / q["cv_trials"]
    chosen = f"{weak.saccade_lambda_:g} x noise, {weak.speed_cutoff_hz_:g} Hz"
    best = by[keys[0]]  # each later candidate replaces the kept one only if better by a trial
    for k in keys[1:]:
        if by[k] > best + margin:
            best = by[k]
    assert by[chosen] == best
    assert chosen != keys[0]  # this user: the default misses saccades
    assert weak.noise_ * weak.saccade_lambda_ > 0


def test_the_cue_free_detector_runs_at_the_users_threshold(weak: GazeCalibrator) -> None:
    # until 2026-12-23 late it kept the default 6: this user's short looks went unseen
    user = GazeUser(fs_hz=250.0, gain_h_uV_per_deg=9.0, gain_v_uV_per_deg=8.0,
                    noise_uV=9.0, short_deg=4.0, long_deg=9.0, trial_s=1.8)
    rec = make_session(np.random.default_rng(50), user)
    ours = GazeDetector(weak)
    default = GazeDetector(weak)
    default._lambda = LAMBDA
    assert ours._lambda == weak.saccade_lambda_ < LAMBDA
    got = {name: score_commands(run_detector(det, rec, "EOG H", "EOG V"), rec.annotations,
                                rec.duration_s) for name, det in (("ours", ours),
                                                                  ("default", default))}
    assert got["ours"].correct > got["default"].correct, got
    assert got["ours"].false <= got["default"].false + 2, got


def test_a_clear_user_keeps_the_default() -> None:
    user = GazeUser(fs_hz=250.0, gain_h_uV_per_deg=20.0, gain_v_uV_per_deg=18.0,
                             noise_uV=2.0)
    cal = _fit(make_session(np.random.default_rng(6), user))
    assert cal.saccade_lambda_ == LAMBDA
    assert cal.speed_cutoff_hz_ == SPEED_CUTOFF_HZ


def test_the_file_keeps_the_threshold(weak: GazeCalibrator, tmp_path: Path) -> None:
    path = weak.save(tmp_path / "eog.json")
    assert GazeCalibrator.load(path).saccade_lambda_ == weak.saccade_lambda_
    d = json.loads(path.read_text())
    del d["saccade_lambda"]  # a file written before the choice: the old constant
    (tmp_path / "old.json").write_text(json.dumps(d))
    assert GazeCalibrator.load(tmp_path / "old.json").saccade_lambda_ == LAMBDA
    (tmp_path / "bad.json").write_text(json.dumps(d | {"saccade_lambda": 0.5}))
    with pytest.raises(ConfigError, match="saccade_lambda"):
        GazeCalibrator.load(tmp_path / "bad.json")


def test_the_file_keeps_the_speed_low_pass(weak: GazeCalibrator, tmp_path: Path) -> None:
    path = weak.save(tmp_path / "eog.json")
    loaded = GazeCalibrator.load(path)
    assert loaded.speed_cutoff_hz_ == weak.speed_cutoff_hz_
    assert GazeDetector(loaded)._cutoff_hz == weak.speed_cutoff_hz_
    d = json.loads(path.read_text())
    del d["speed_cutoff_hz"]  # a file written before the choice: the old 25 Hz
    (tmp_path / "old.json").write_text(json.dumps(d))
    assert GazeCalibrator.load(tmp_path / "old.json").speed_cutoff_hz_ == SPEED_CUTOFF_HZ
    (tmp_path / "bad.json").write_text(json.dumps(d | {"speed_cutoff_hz": 500.0}))
    with pytest.raises(ConfigError, match="speed_cutoff_hz"):
        GazeCalibrator.load(tmp_path / "bad.json")
