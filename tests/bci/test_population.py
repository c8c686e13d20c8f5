"""The synthetic population (issue 17): seeded, wide, with the physiology where it is drawn."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from bci.calibrate import BrainSwitchCalibrator, plain_calibrator
from bci.population import RATES_HZ, BrainUser, draw_user, make_session
from safety.errors import ConfigError


def test_users_are_seeded_and_span_the_ranges() -> None:
    users = [draw_user(np.random.default_rng(s)) for s in range(300)]
    assert draw_user(np.random.default_rng(7)) == users[7]
    reb = np.array([u.rebound_hz for u in users])
    assert reb.min() < 16 and reb.max() > 30
    gains = np.array([u.rebound_gain for u in users])
    assert gains.min() < 0.6 and gains.max() > 3.5
    assert {u.fs_hz for u in users} == set(RATES_HZ)
    trials = [u.n_calibration_trials for u in users]
    assert min(trials) == 5 and max(trials) == 30
    assert any(u.rest_baseline for u in users) and not all(u.rest_baseline for u in users)
    assert 0.2 < np.mean([u.responder for u in users]) < 0.8
    assert any(u.non_responder for u in users)
    assert {u.mains_hz for u in users} == {50.0, 60.0}


def _band_power(x: np.ndarray, fs: float, band: tuple[float, float]) -> np.ndarray:
    sos = signal.butter(4, band, btype="bandpass", fs=fs, output="sos")
    return np.asarray(signal.sosfiltfilt(sos, x) ** 2)


@pytest.mark.parametrize("gain", [0.5, 3.0])
def test_the_rebound_is_where_and_as_strong_as_drawn(gain: float) -> None:
    user = BrainUser(fs_hz=250.0, rebound_hz=18.0, rebound_width_hz=4.0, rebound_gain=gain,
                     rebound_delay_s=0.5, rebound_length_s=1.5, ers_gain=1.0,
                     trial_variability=0.05, lateral_leak=0.0, n_calibration_trials=30)
    rec = make_session(np.random.default_rng(3), user)
    x = rec.derivation("Cz-FCz")
    p = _band_power(x, rec.fs_hz, (16.0, 20.0))
    after, before = [], []
    for a in rec.annotations:
        end = a.onset_s + a.duration_s
        i, j = round((end + 0.7) * rec.fs_hz), round((end + 1.8) * rec.fs_hz)
        k, m = round((a.onset_s - 3.0) * rec.fs_hz), round((a.onset_s - 0.5) * rec.fs_hz)
        after.append(p[i:j].mean())
        before.append(p[k:m].mean())
    ratio = float(np.median(after) / np.median(before))
    if gain > 1:
        assert ratio > 1.5  # the rhythm's 3x on about half of the band's power
    else:
        assert ratio < 0.9


def test_sessions_carry_feet_and_hand_trials_and_artefacts() -> None:
    user = BrainUser(fs_hz=500.0, distractor_fraction=0.4, n_calibration_trials=12,
                     offset_uV=3000.0, drift_uV_per_min=150.0, mains_uV=200.0, mains_hz=60.0)
    rec = make_session(np.random.default_rng(1), user, kind="calibration")
    labels = [a.text for a in rec.annotations]
    assert labels.count("feet") == 12 and labels.count("hand") == 8
    assert rec.annotations[0].onset_s == pytest.approx(60.0)  # a minute of rest first
    assert abs(np.median(rec.data[0]) - 3000.0) < 600
    test = make_session(np.random.default_rng(1), user, kind="test", idle_s=120.0)
    assert [a.text for a in test.annotations].count("feet") == 20
    assert test.duration_s > test.annotations[-1].onset_s + 120


def test_the_plain_method_is_the_seeds_switch() -> None:
    user = BrainUser(fs_hz=250.0, rebound_hz=25.0, rebound_gain=3.5, n_calibration_trials=20)
    rec = make_session(np.random.default_rng(2), user)
    plain = plain_calibrator().fit(rec)
    assert plain.band_hz_ == (20.0, 30.0)
    assert plain.reference_band_hz_ is None and plain.gate_threshold_ == float("inf")
    assert plain.pipeline_ == "plain" and set(plain.quality_["candidates"]) == {"plain"}


def test_calibration_chooses_the_pipeline_by_cross_validation(tmp_path: Path) -> None:
    user = BrainUser(fs_hz=250.0, rebound_hz=16.0, rebound_gain=3.5, ers_gain=0.8,
                     n_calibration_trials=15, emg_per_min=2.0)
    rec = make_session(np.random.default_rng(3), user)
    ours = BrainSwitchCalibrator().fit(rec)
    cands = ours.quality_["candidates"]
    assert set(cands) == {"plain", "band-search", "band-search+gate", "discriminant"}
    best = max(c["cv_score"] for c in cands.values())
    assert cands[ours.pipeline_]["cv_score"] == best
    assert ours.quality_["cv_tpr"] == cands[ours.pipeline_]["cv_tpr"]
    gated = ours.pipeline_ in ("band-search+gate", "discriminant")  # the latter at 38-45 Hz
    assert (ours.reference_band_hz_ is not None) == gated
    if ours.pipeline_ == "plain":
        assert ours.band_hz_ == (20.0, 30.0)
    back = BrainSwitchCalibrator.load(ours.save(tmp_path / "cal.json"))
    assert back.pipeline_ == ours.pipeline_ and back.params() == ours.params()


def test_unknown_pipeline_and_old_files(tmp_path: Path) -> None:
    user = BrainUser(fs_hz=160.0, n_calibration_trials=8)
    rec = make_session(np.random.default_rng(4), user)
    with pytest.raises(ConfigError, match="unknown brain-switch pipelines"):
        BrainSwitchCalibrator(pipelines=("csp",)).fit(rec)
    d = plain_calibrator().fit(rec).to_dict()
    del d["pipeline"]
    d["settings"]["emg_gate"] = False  # written by the single-pipeline calibrator
    del d["settings"]["pipelines"]
    back = BrainSwitchCalibrator.from_dict(d)
    assert back.pipeline_ == "band-search+gate" and back.band_hz_ == (20.0, 30.0)


@pytest.mark.parametrize("threads", [1, 3])
def test_many_traces_at_once_equal_one_trace_per_band(threads: int,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import bci.threads
    from bci.selection import candidate_bands, trace, traces

    monkeypatch.setattr(bci.threads, "FILTER_THREADS", threads)

    rec = make_session(np.random.default_rng(4), BrainUser(fs_hz=500.0, n_calibration_trials=6,
                                                           emg_per_min=3.0))
    x = rec.derivation("Cz-FCz").copy()
    x[5000:5100] = np.nan  # a gap: the filters restart after it
    x[9000:9400] = x[9000]  # a flat line
    bands = candidate_bands(14.0, 35.0, (4.0, 10.0), 3.0, rec.fs_hz)
    many = traces(x, rec.fs_hz, bands, average_s=1.0, mains_hz=(50.0, 60.0), t0_s=2.0)
    for b, got in zip(bands, many, strict=True):
        one = trace(x, rec.fs_hz, b, average_s=1.0, mains_hz=(50.0, 60.0), t0_s=2.0)
        assert got.band_hz == one.band_hz and got.reference_band_hz == one.reference_band_hz
        np.testing.assert_array_equal(got.t_s, one.t_s)
        np.testing.assert_array_equal(got.usable, one.usable)
        np.testing.assert_allclose(got.power, one.power, rtol=0, atol=0, equal_nan=True)
        np.testing.assert_allclose(got.reference_power, one.reference_power, rtol=0, atol=0,
                                   equal_nan=True)


def test_span_scorer_counts_as_score_spans() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from bci.metrics import Event
    from bci.selection import SpanScorer, score_spans

    @settings(max_examples=200, deadline=None)
    @given(st.lists(st.floats(0, 30), max_size=12), st.lists(st.floats(0, 200), max_size=40),
           st.lists(st.floats(1, 8), min_size=1, max_size=4))
    def check(onset_gaps: list[float], found: list[float], cuts: list[float]) -> None:
        onsets = np.cumsum([5.0 + g for g in onset_gaps])  # windows may overlap (gap < 5.5 s)
        events = [Event(float(o), 3.0) for o in onsets]
        edges = np.cumsum([0.0, *[c * 25 for c in cuts]])
        spans = [(float(a), float(b)) for a, b in itertools.pairwise(edges)]
        spans = spans[::2]  # with gaps between them, as cross-validation's blocks leave
        want = score_spans(found, events, spans)
        got = SpanScorer(events, spans).metrics(found)
        assert (got.hits, got.false_positives, got.n_events) == \
            (want.hits, want.false_positives, want.n_events)
        assert got.minutes_outside == want.minutes_outside

    check()


def test_a_failing_band_raises_and_leaves_no_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    import threading
    import time

    import bci.threads

    monkeypatch.setattr(bci.threads, "FILTER_THREADS", 2)
    done: list[int] = []

    def work(k: int) -> int:
        if k == 3:
            raise ValueError("band 3 failed")
        time.sleep(0.002)  # a band's filtering takes a while
        done.append(k)
        return k

    assert bci.threads.parallel_map(work, range(3)) == [0, 1, 2]
    with pytest.raises(ValueError, match="band 3"):
        bci.threads.parallel_map(work, range(3, 400))
    assert len(done) < 3 + 396  # the bands not started were dropped
    assert not [t for t in threading.enumerate() if t.name.startswith("bci-filter")]


@pytest.mark.parametrize("n", [16, 20, 27, 28, 40])
def test_an_emg_burst_cut_short_by_the_recordings_end_is_still_drawn(n: int) -> None:
    from bci.synthetic import _emg

    x = _emg(np.random.default_rng(n), n, 250.0, 20.0)  # fewer samples than the filter's pad
    assert x.shape == (n,) and np.isfinite(x).all() and x.std() > 0
