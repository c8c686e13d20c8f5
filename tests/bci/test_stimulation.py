"""The brain switch under stimulation (issue 23): the artefact model, the template, streaming."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from bci.calibrate import BrainSwitchCalibrator, plain_calibrator
from bci.commands import run_detector
from bci.online import BrainSwitchDetector
from bci.stim_artifacts import (
    EXAMPLE_CHANNELS,
    ArtifactPatient,
    StimPeriod,
    artifact_signals,
    pulse_artifacts,
    pulses_of,
    with_stimulation,
)
from bci.synthetic import EEGUser, make_eeg_session
from gateway.recordings import read_recording, write_recording
from gateway.stim_template import (
    ArtifactSubtractor,
    ArtifactTemplate,
    Pulses,
    pulses_from_annotations,
    trains_to_annotations,
)

FS = 250.0


def _patient(seed: int = 1, ratio: float = 50.0) -> ArtifactPatient:
    return ArtifactPatient.draw(np.random.default_rng(seed), peak_ratio=ratio, beta_uV=1.2)


def _band_power(x: np.ndarray, band: tuple[float, float]) -> float:
    f, p = signal.welch(x, FS, nperseg=int(2 * FS))
    sel = (f >= band[0]) & (f < band[1])
    return float(p[sel].sum() * (f[1] - f[0]))


def _pulses_as_annotated(periods: list[StimPeriod]) -> Pulses:
    ann = [(o, d, t) for p in periods for o, d, t in
           trains_to_annotations(pulses_of([p]), p.frequency_hz)]
    return pulses_from_annotations(ann)


def test_pulses_come_only_inside_each_channels_arc_at_the_frequency() -> None:
    period = StimPeriod(0.0, 60.0, cadence_rpm=35.0, frequency_hz=40.0, angle0_rad=0.3)
    p = pulses_of([period])
    for ch, c in EXAMPLE_CHANNELS.items():
        mine = p.ch == ch
        # the channel list fires channel j 1.5 ms after the period's start
        assert c.active(period.crank_angle(p.t_s[mine])).all()
        width = ((c.off_deg - c.on_deg) % 360) / 360
        assert mine.sum() == pytest.approx(40.0 * 60.0 * width, rel=0.03)
        gaps = np.diff(p.t_s[mine])
        assert np.isclose(gaps.min(), 1 / 40.0)
    assert np.all(np.diff(p.t_s) >= 0)


def test_a_single_pulse_of_the_strongest_channel_peaks_at_the_asked_ratio() -> None:
    pat = _patient(ratio=50.0)
    strongest = max(EXAMPLE_CHANNELS, key=lambda ch: pat.gain_uV_per_mA[ch])
    one = {strongest: EXAMPLE_CHANNELS[strongest]}
    arc = EXAMPLE_CHANNELS[strongest]
    mid = math.radians(arc.on_deg + ((arc.off_deg - arc.on_deg) % 360) / 2)
    period = StimPeriod(10.0, 10.001, channels=one, angle0_rad=mid, cadence_rpm=1e-6)
    art = artifact_signals(int(20 * FS), FS, [period], replace(pat, motion_uV=0.0),
                           np.random.default_rng(0))
    peak = np.abs(art[0]).max()  # the sampled peak: at most the spike's, less off its top
    assert 0.7 * 50.0 * 1.2 <= peak <= 50.0 * 1.2 * 1.0001
    assert np.abs(art[1]).max() == pytest.approx(peak * pat.fcz_ratio[strongest], rel=1e-9)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(1, 400), min_size=1, max_size=12))
def test_live_pulse_artifacts_over_any_chunks_equal_one_pass(chunks: list[int]) -> None:
    """What ``plant_sim serve`` adds chunk by chunk is the offline model's artefact."""
    pat = _patient(3)
    pulses = pulses_of([StimPeriod(0.5, 6.0)])
    n = int(7 * FS)
    whole = pulse_artifacts(n, FS, 0.0, pulses, pat)
    kern = pat.kernel(FS)
    parts, i, k = [], 0, 0
    while i < n:
        m = min(chunks[k % len(chunks)], n - i)
        parts.append(pulse_artifacts(m, FS, i / FS, pulses, pat, kern))
        i, k = i + m, k + 1
    assert np.allclose(np.hstack(parts), whole, atol=1e-9)
    assert np.abs(whole).max() > 10.0


def test_an_artifact_patient_survives_json() -> None:
    pat = _patient(4)
    back = ArtifactPatient.from_dict(json.loads(json.dumps(pat.to_dict())))
    assert back == pat


def test_trains_survive_an_edf_round_trip(tmp_path: Path) -> None:
    rec = make_eeg_session(np.random.default_rng(0), EEGUser(), n_trials=0, duration_s=40.0)
    periods = [StimPeriod(5.0, 35.0, angle0_rad=1.0)]
    stim = with_stimulation(rec, periods, _patient(), np.random.default_rng(1))
    back = read_recording(write_recording(tmp_path / "s.edf", stim))
    want = pulses_of(periods)
    got = pulses_from_annotations([(a.onset_s, a.duration_s or 0.0, a.text)
                                   for a in back.annotations])
    assert got.t_s.size == want.t_s.size
    np.testing.assert_allclose(got.t_s, want.t_s, atol=2e-4)  # EDF+ keeps 100 us
    np.testing.assert_array_equal(got.ch, want.ch)
    assert not np.allclose(stim.data, rec.data)


def _stimulated_eeg(seed: int, level: float = 1.0,
                    patient: int = 1) -> tuple[np.ndarray, Pulses, np.ndarray]:
    """One patient's EEG (seed) with ``patient``'s artefacts at ``level``: (x, pulses, clean)."""
    rng = np.random.default_rng(seed)
    rec = make_eeg_session(rng, EEGUser(), n_trials=0, duration_s=120.0, mains_hz=50.0,
                           mains_uV=30.0)
    periods = [StimPeriod(20.0, 100.0, angle0_rad=0.7, level=level)]
    art = artifact_signals(rec.data.shape[1], FS, periods, _patient(patient), rng)
    clean = rec.derivation("Cz-FCz")
    return clean + art[0] - art[1], _pulses_as_annotated(periods), clean


def test_the_template_removes_what_the_pulses_add_to_the_band() -> None:
    """Learned at 30 % of the level: most of it; learned on the session itself: nearly all."""
    x, pulses, _ = _stimulated_eeg(3, level=0.3)
    template = ArtifactTemplate.fit(x, FS, pulses)
    y, p4, clean = _stimulated_eeg(4)
    t = np.arange(y.size) / FS
    from_calibration = template.subtract(y, t, p4)
    online = ArtifactSubtractor(FS, None)  # no calibration template: learned online
    online.add_pulses(p4)
    refined = np.concatenate([online.update(y[i:i + 250], t[i])
                              for i in range(0, y.size, 250)])
    late = slice(int(70 * FS), int(99 * FS))  # after the online estimate took over
    added = _band_power(y[late] - clean[late], (20.0, 30.0))
    beta = EEGUser().upper_beta_uV ** 2  # the rhythm the switch follows [uV^2]
    assert added > 0.1 * beta  # the artefact matters against the imagery's rhythm
    left_cal = _band_power(from_calibration[late] - clean[late], (20.0, 30.0))
    left_online = _band_power(refined[late] - clean[late], (20.0, 30.0))
    assert left_cal < added / 4
    assert left_online < added / 20
    assert online.template is not None  # the session's own estimate took over
    assert _band_power(refined[late], (41.0, 49.0)) < 2 * _band_power(clean[late], (41.0, 49.0))


def test_a_calibration_template_refined_on_the_session_leaves_less() -> None:
    """``refine``: the low-level calibration's template first, the session's own once learned."""
    x, pulses, _ = _stimulated_eeg(3, level=0.3)
    template = ArtifactTemplate.fit(x, FS, pulses)
    y, p4, clean = _stimulated_eeg(4)
    t = np.arange(y.size) / FS
    left = {}
    for refine in (False, True, None):  # None: no calibration template, learned online only
        sub = ArtifactSubtractor(FS, template if refine is not None else None,
                                 refine=bool(refine))
        sub.add_pulses(p4)
        out = np.concatenate([sub.update(y[i:i + 250], t[i]) for i in range(0, y.size, 250)])
        early, late = slice(int(21 * FS), int(35 * FS)), slice(int(70 * FS), int(99 * FS))
        left[refine] = [_band_power(out[s] - clean[s], (20.0, 30.0)) for s in (early, late)]
        assert (sub.template is template) is (refine is False)
    assert left[True][0] == pytest.approx(left[False][0], rel=1e-9)  # before it takes over
    assert left[True][1] == pytest.approx(left[None][1], rel=1e-6)  # then the session's own
    assert left[True][1] < 0.8 * left[False][1]


def _chunked(sub: ArtifactSubtractor, x: np.ndarray, pulses: Pulses,
             sizes: list[int]) -> np.ndarray:
    got, i, left = [], 0, list(sizes)
    while i < x.size:
        n = left.pop(0) if left else 997
        sub.add_pulses(pulses.between(i / FS if i else -np.inf, (i + n) / FS))
        got.append(sub.update(x[i:i + n], i / FS))
        i += n
    return np.concatenate(got)


@settings(max_examples=6, deadline=None)
@given(chunks=st.lists(st.integers(16, 700), min_size=1, max_size=20))
def test_subtraction_over_any_chunks_equals_one_pass(chunks: list[int]) -> None:
    x, pulses, _ = _stimulated_eeg(5)
    x = x[: int(40 * FS)]
    x6, p6, _ = _stimulated_eeg(6, level=0.3)
    template = ArtifactTemplate.fit(x6, FS, p6)
    whole = ArtifactSubtractor(FS, template)
    whole.add_pulses(pulses)
    want = whole.update(x, 0.0)
    got = _chunked(ArtifactSubtractor(FS, template), x, pulses, chunks)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_the_online_estimate_is_chunk_invariant_and_takes_over() -> None:
    """Without a calibration template: learned from the session, the same for any chunks."""
    x, pulses, _ = _stimulated_eeg(5)
    x = x[: int(70 * FS)]
    whole = ArtifactSubtractor(FS, None)
    whole.add_pulses(pulses)
    want = whole.update(x, 0.0)
    sub = ArtifactSubtractor(FS, None)
    got = _chunked(sub, x, pulses, [5, 31, 250, 7, 1000, 13] * 40)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    assert sub.template is not None and whole.template is not None
    late = slice(int(60 * FS), None)  # the estimate took over at about 50 s
    assert not np.allclose(want[late], x[late])  # and subtracts


def test_the_detector_with_pulses_over_chunks_equals_one_pass() -> None:
    rng = np.random.default_rng(8)
    cal = make_eeg_session(rng, EEGUser(), n_trials=12, lead_s=30.0)
    end = cal.duration_s
    pat = _patient(8)
    cal = with_stimulation(cal, [StimPeriod(end - 40.0, end, level=0.3)], pat, rng)
    fitted = BrainSwitchCalibrator().fit(cal)
    assert fitted.template_ is not None
    test = make_eeg_session(rng, EEGUser(), n_trials=0, imagery_at_s=[20.0, 50.0],
                            duration_s=70.0)
    test = with_stimulation(test, [StimPeriod(5.0, 65.0)], pat, rng)
    pulses = pulses_from_annotations([(a.onset_s, a.duration_s or 0.0, a.text)
                                      for a in test.annotations])
    x = test.derivation("Cz-FCz")
    whole = BrainSwitchDetector(fitted.params(FS)).update(x, 0.0, pulses)
    chunked = run_detector(fitted.detector(FS), x, FS, 0.032, pulses=pulses)
    assert chunked == whole.detections_s
    assert any(20.0 < d < 30.0 for d in chunked)  # the switch still sees the imagery


def test_calibration_files_keep_the_template_and_the_plain_switch_ignores_pulses(
        tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    cal = make_eeg_session(rng, EEGUser(), n_trials=10, lead_s=30.0)
    cal = with_stimulation(cal, [StimPeriod(cal.duration_s - 40.0, cal.duration_s,
                                            level=0.3)], _patient(9), rng)
    fitted = BrainSwitchCalibrator().fit(cal)
    back = BrainSwitchCalibrator.load(fitted.save(tmp_path / "c.json"))
    assert back.template_ is not None and fitted.template_ is not None
    np.testing.assert_allclose(back.template_.kernels, fitted.template_.kernels, atol=1e-5)
    assert back.params(FS).refine_stimulation  # refined on the session's own stimulation
    plain = plain_calibrator().fit(cal)
    assert plain.template_ is None and not plain.params(FS).refine_stimulation
    x, pulses, _ = _stimulated_eeg(10)
    with_p = BrainSwitchDetector(plain.params(FS)).update(x, 0.0, pulses)
    without = BrainSwitchDetector(plain.params(FS)).update(x, 0.0)
    np.testing.assert_array_equal(with_p.power, without.power)


def test_bci_synth_writes_a_stimulated_recording_and_refuses_a_bad_period(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from bci.__main__ import main

    out = tmp_path / "stim.edf"
    assert main(["synth", "--out", str(out), "--imagery-at", "10,30", "--duration-s", "50",
                 "--stimulation", "5:45@0.5", "--artifact-ratio", "50", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    rec = read_recording(out)
    trains = [a for a in rec.annotations if a.text.startswith("stim ch")]
    assert shown["pulse_trains"] == len(trains) > 20 and shown["stimulated_s"] == 40.0
    assert len(rec.events("feet")) == 2 and {"20mA" in a.text for a in trains} == {True}
    assert main(["synth", "--out", str(tmp_path / "bad.edf"), "--stimulation", "9:3"]) == 1
    assert "--stimulation '9:3': needs 0 <= START < STOP" in capsys.readouterr().err


def test_the_model_stimulates_the_example_profiles_arcs() -> None:
    """``EXAMPLE_CHANNELS`` is a copy of ``examples/profile.toml``'s arcs: they must not drift."""
    from gateway.profile import StimProfile
    from safety.limits import StimLimits

    root = Path(__file__).resolve().parents[2]
    arcs = StimProfile.from_toml(root / "examples" / "profile.toml", StimLimits()).pattern.arcs
    assert {ch: (a.on_deg, a.off_deg) for ch, a in arcs.items()} == \
        {ch: (c.on_deg, c.off_deg) for ch, c in EXAMPLE_CHANNELS.items()}
