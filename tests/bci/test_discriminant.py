"""The ``discriminant`` pipeline: same score online and in selection, honest choice, files."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bci.calibrate import BrainSwitchCalibrator, CalibrationData
from bci.commands import run_detector
from bci.metrics import score
from bci.online import BrainSwitchDetector
from bci.population import BrainUser, make_session
from bci.streaming import Discriminant
from gateway.recordings import Recording
from safety.errors import ConfigError

ONLY = ("discriminant",)


@pytest.fixture(scope="module")
def ers_user() -> BrainUser:
    """A responder whose change lies outside the seed's 20-30 Hz: ERS at 16 Hz, mu ERD."""
    return BrainUser(fs_hz=250.0, beta_uV=3.0, rebound_hz=15.0, rebound_gain=3.0,
                     ers_hz=16.0, ers_gain=3.5, erd_power=0.4, n_calibration_trials=15,
                     distractor_fraction=0.25, lateral_hz=26.0, emg_per_min=2.0,
                     mains_uV=50.0)


@pytest.fixture(scope="module")
def fitted(ers_user: BrainUser) -> BrainSwitchCalibrator:
    return BrainSwitchCalibrator(pipelines=ONLY).fit(
        make_session(np.random.default_rng(21), ers_user))


def _with_gaps(rec: Recording) -> np.ndarray:
    x = rec.derivation("Cz-FCz").copy()
    x[8000:8050] = np.nan  # a gap: filters and lags restart after it
    x[20000:20300] = x[20000]  # a flat line
    return x


def test_the_online_score_is_the_selections_score(fitted: BrainSwitchCalibrator,
                                                  ers_user: BrainUser) -> None:
    rec = make_session(np.random.default_rng(22), ers_user, n_trials=6)
    x = _with_gaps(rec)
    model = fitted.discriminant_
    assert model is not None
    _, base = BrainSwitchCalibrator(pipelines=ONLY)._candidates(
        CalibrationData(x, rec.fs_hz, ()))
    assert base is not None
    offline = base.trace(model)
    det = fitted.detector(rec.fs_hz)
    rng = np.random.default_rng(0)
    powers, usable, pos = [], [], 0
    while pos < x.size:  # random chunks, as a live stream
        n = int(rng.integers(1, 700))
        out = det.update(x[pos:pos + n])
        powers.append(out.power)
        usable.append(out.valid)
        pos += n
    online, ok_online = np.concatenate(powers), np.concatenate(usable)
    idx = np.round(offline.t_s * rec.fs_hz).astype(int)
    ok = offline.usable & ~offline.gated(fitted.threshold_)  # the EMG gate, with its hold
    assert ok.sum() > 0.8 * ok.size and offline.gated(fitted.threshold_).any()
    np.testing.assert_array_equal(ok, ok_online[idx])  # held after each restart, both
    np.testing.assert_allclose(np.log(online[idx][ok]), np.log(offline.power[ok]), atol=1e-9)


def test_chunking_does_not_change_detections(fitted: BrainSwitchCalibrator,
                                             ers_user: BrainUser) -> None:
    rec = make_session(np.random.default_rng(23), ers_user, n_trials=8)
    x = _with_gaps(rec)
    one = fitted.detector(rec.fs_hz).update(x).detections_s
    det = fitted.detector(rec.fs_hz)
    chunked: list[float] = []
    for a in range(0, x.size, 37):
        chunked += det.update(x[a:a + 37]).detections_s
    assert one and chunked == one


def test_a_responder_outside_the_seeds_band_is_found_on_new_data(
        fitted: BrainSwitchCalibrator, ers_user: BrainUser) -> None:
    test = make_session(np.random.default_rng(24), ers_user, kind="test", idle_s=120.0)
    events = list(CalibrationData.from_recording(test).events)
    m = score(run_detector(fitted.detector(test.fs_hz), test.derivation("Cz-FCz"),
                           test.fs_hz), events, test.duration_s)
    model = fitted.discriminant_
    assert fitted.pipeline_ == "discriminant" and model is not None
    used = [b for b, w in zip(model.bands_hz, np.abs(model.matrix()).sum(axis=0), strict=True)
            if w > 0]
    assert fitted.band_hz_ == (used[0][0], used[-1][1])  # the span it weighs
    assert fitted.usable_
    assert m.tpr >= 0.7 and m.fp_per_min <= 1.0, m


def test_a_non_responder_is_not_usable() -> None:
    user = BrainUser(fs_hz=160.0, rebound_gain=1.0, ers_gain=1.0, erd_power=1.0,
                     n_calibration_trials=20, emg_per_min=3.0, blinks_per_min=10.0)
    cal = BrainSwitchCalibrator(pipelines=ONLY).fit(
        make_session(np.random.default_rng(25), user))
    assert not cal.usable_
    assert cal.quality_["cv_tpr"] < 0.5 or cal.quality_["cv_chance_p"] > 0.01


def test_an_erd_alone_does_not_make_a_usable_switch() -> None:
    """Mu and beta power falling during imagery, no ERS, no rebound: not the beta switch.

    The free discriminant detects such a user on new sessions (TPR 0.75-0.9 before the ERS
    check); the calibrator says not usable because the sign-fixed one does not.
    """
    from bci.synthetic import EEGUser, make_eeg_session

    rec = make_eeg_session(np.random.default_rng(5), EEGUser(responder=False), n_trials=15)
    cal = BrainSwitchCalibrator(pipelines=ONLY).fit(rec)
    assert not cal.usable_
    assert cal.quality_["ers_check"]["passes"] is False
    assert "not as a beta-ERS switch" in cal.quality_["verdict"]
    data = CalibrationData.from_recording(rec)
    _, base = BrainSwitchCalibrator(pipelines=ONLY)._candidates(data)
    assert base is not None
    signed = base.fit(list(data.events), data.used_spans, ers_only=True)
    free = base.fit(list(data.events), data.used_spans)
    assert signed is not None and free is not None
    w = signed.matrix()
    assert (w[:, :-1] >= 0).all() and (w[:, -1] <= 0).all()
    assert (free.matrix()[:, 0] < 0).any()  # the free one leans on the mu ERD


def test_a_responder_whose_rise_is_a_weak_switch_alone_is_not_turned_away() -> None:
    """The ERS check asks for a beta rise above chance, not for a switch of its own.

    Dev population user 22 (beta gain 2.85): its sign-fixed discriminant detects the held-out
    trials far above chance but at more than 1 FP/min. Until 2026-12-24 the check was the
    whole usable rule and this responder was not usable; its claim holds on new data.
    """
    from bci.population import draw_user

    rng = np.random.default_rng(22)
    user = draw_user(rng)
    cal = make_session(rng, user, kind="calibration")
    test = make_session(rng, user, kind="test", idle_s=120.0)
    fitted = BrainSwitchCalibrator(pipelines=ONLY).fit(cal)
    ers = fitted.quality_["ers_check"]
    assert user.responder and fitted.usable_ and ers["passes"]
    assert ers["cv_fp_per_min"] > fitted.usable_fp_per_min  # the case: a weak switch alone
    events = list(CalibrationData.from_recording(test, "Cz-FCz", "feet").events)
    m = score(run_detector(fitted.detector(test.fs_hz), test.derivation("Cz-FCz"), test.fs_hz),
              events, test.duration_s)
    assert m.tpr >= 0.5 and m.fp_per_min <= 2.0, m  # the usable claim holds


def test_labels_at_random_times_give_no_usable_switch(ers_user: BrainUser) -> None:
    """The threshold is set on out-of-fold scores: a fit to noise does not pass as control."""
    rec = make_session(np.random.default_rng(26), ers_user)
    rng = np.random.default_rng(5)
    fake = tuple(type(e)(float(o), e.duration_s) for e, o in zip(
        CalibrationData.from_recording(rec).events,
        np.sort(rng.uniform(70.0, rec.duration_s - 10.0, 15)), strict=True))
    data = CalibrationData(rec.derivation("Cz-FCz"), rec.fs_hz, fake)
    cal = BrainSwitchCalibrator(pipelines=ONLY).fit(data)
    assert not cal.usable_


def test_the_calibration_file_carries_the_discriminant(fitted: BrainSwitchCalibrator,
                                                       tmp_path: Path) -> None:
    back = BrainSwitchCalibrator.load(fitted.save(tmp_path / "cal.json"))
    assert back.discriminant_ == fitted.discriminant_
    assert back.params() == fitted.params()
    d = fitted.to_dict()
    broken = dict(d, discriminant=dict(d["discriminant"], weights=[1.0]))
    with pytest.raises(ConfigError, match="discriminant"):
        BrainSwitchCalibrator.from_dict(broken)
    nan = dict(d, discriminant=dict(d["discriminant"],
                                    weights=[float("nan")] * len(d["discriminant"]["weights"])))
    with pytest.raises(ConfigError, match="out of range"):
        BrainSwitchCalibrator.from_dict(nan)
    with pytest.raises(ConfigError, match="needs its 'discriminant'"):
        BrainSwitchCalibrator.from_dict(dict(d, discriminant=None))


def test_a_rate_without_room_for_the_bands_leaves_the_discriminant_out() -> None:
    user = BrainUser(fs_hz=100.0, n_calibration_trials=8)  # 0.45 fs = 45 Hz: 38-45 does not fit
    cal = BrainSwitchCalibrator().fit(make_session(np.random.default_rng(27), user))
    assert "discriminant" not in cal.quality_["candidates"]
    assert isinstance(Discriminant.from_dict({"bands_hz": [[8, 12]], "lags_s": [0],
                                              "weights": [1], "bias": 0}), Discriminant)


def test_the_emg_gate_reads_the_same_power_when_the_model_weighs_that_band(
        fitted: BrainSwitchCalibrator, ers_user: BrainUser) -> None:
    """A weighed 38-45 Hz band is filtered once: the gate reads the model's own power."""
    model = fitted.discriminant_
    params = fitted.params(ers_user.fs_hz)
    assert model is not None and params.reference_band_hz is not None
    k = [tuple(b) for b in model.bands_hz].index(tuple(params.reference_band_hz))
    n_bands = len(model.bands_hz)
    weights = [0.0 if j % n_bands == k else w for j, w in enumerate(model.weights)]
    without = replace(model, weights=tuple(weights))
    weighed = replace(model, weights=tuple(-0.05 if j == k else w
                                           for j, w in enumerate(weights)))
    x = _with_gaps(make_session(np.random.default_rng(24), ers_user, n_trials=4))
    traces = []
    for m in (without, weighed):
        det = BrainSwitchDetector(replace(params, discriminant=m))
        assert det._ref_in_main == (m is weighed)
        outs = [det.update(x[a:a + 301]) for a in range(0, x.size, 301)]
        traces.append((np.concatenate([o.reference_power for o in outs]),
                       np.concatenate([o.gated for o in outs])))
    np.testing.assert_array_equal(traces[0][0], traces[1][0])
    np.testing.assert_array_equal(traces[0][1], traces[1][1])
    assert traces[0][1].any()


@pytest.mark.parametrize("d", [1, 2, 12, 32])
def test_the_direction_is_scikit_learns_shrinkage_lda(d: int) -> None:
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

    from bci.discriminant import lsqr_lda_direction

    rng = np.random.default_rng(d)
    mix = rng.normal(size=(d, d))
    target = rng.normal(size=(150, d)) @ mix * rng.uniform(0.1, 10, d) + rng.uniform(-5, 5, d)
    rest = rng.normal(size=(2000, d)) @ mix
    rest[:, 0] = 3.0 if d > 1 else rest[:, 0]  # a constant column: its SD counts as 1
    want = LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto").fit(
        np.vstack((target, rest)), np.r_[np.ones(150), np.zeros(2000)]).coef_[0]
    np.testing.assert_allclose(lsqr_lda_direction(target, rest), want, rtol=1e-9,
                               atol=1e-12 * np.abs(want).max())
