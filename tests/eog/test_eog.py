from __future__ import annotations

import json
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from eog import online
from eog.__main__ import main
from eog.blinks import find_blinks
from eog.classify import GazeCalibrator
from eog.deblink import BlinkTemplate, remove_blink
from eog.directions import Direction, GazeClass, Size, parse_trial_label
from eog.dsp import EOGFilter, SpeedFilter, design_eog_filter, speed
from eog.online import GazeDetector, run_detector
from eog.population import GazeUser, make_session
from eog.synthetic import EOGUser, Trial, _blink, make_eog_session, saccade_profile
from gateway.recordings import Recording, write_recording
from safety.errors import CalibrationError, RecordingError, SignalError


def _hv(rec: Recording) -> np.ndarray:
    return np.vstack([rec.channel("EOG H"), rec.channel("EOG V")])


def test_labels() -> None:
    assert parse_trial_label("gaze:UR:long") == GazeClass(Direction.UR, Size.LONG)
    assert parse_trial_label("gaze:L") == GazeClass(Direction.L, None)
    assert parse_trial_label("blink") == "blink" and parse_trial_label("T0") is None
    with pytest.raises(RecordingError, match="bad EOG annotation"):
        parse_trial_label("gaze:XX")
    assert Direction.UR.opposite is Direction.DL


@pytest.mark.parametrize("fs", [100.0, 120.0, 176.0, 250.0, 1000.0, 2000.0])
def test_filter_capped_below_nyquist(fs: float) -> None:
    sos = design_eog_filter(fs)
    assert np.all(np.isfinite(sos))
    with pytest.raises(SignalError):
        design_eog_filter(50.0)


@settings(max_examples=20, deadline=None)
@given(chunks=st.lists(st.integers(1, 400), min_size=1, max_size=20), seed=st.integers(0, 99))
def test_streaming_filters_equal_one_pass(chunks: list[int], seed: int) -> None:
    x = np.random.default_rng(seed).normal(0, 50, (2, sum(chunks)))
    whole_f = EOGFilter(250.0).update(x)
    whole_s = speed(whole_f, 250.0)
    f, sp, outs, spds, i = EOGFilter(250.0), SpeedFilter(250.0), [], [], 0
    for n in chunks:
        y = f.update(x[:, i:i + n])
        outs.append(y)
        spds.append(sp.update(y))
        i += n
    np.testing.assert_allclose(np.concatenate(outs, axis=1), whole_f, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.concatenate(spds), whole_s, rtol=1e-9, atol=1e-7)


def test_saccade_main_sequence_profile() -> None:
    p = saccade_profile(50)
    assert p[0] == 0.0 and p[-1] == pytest.approx(1.0)
    assert np.all(np.diff(p) >= 0)


def _score_cue_based(cal: GazeCalibrator, rec: Recording) -> tuple[float, float, float]:
    res = cal.classify(rec)
    gaze = [(r, parse_trial_label(a.text)) for r, a in zip(res, rec.annotations, strict=True)]
    trials = [(r, k) for r, k in gaze if isinstance(k, GazeClass)]
    nulls = [(r, k) for r, k in gaze if isinstance(k, str)]
    acc = np.mean([r.gaze == k for r, k in trials])
    acc8 = np.mean([r.gaze is not None and r.gaze.direction == k.direction for r, k in trials])
    null = np.mean([r.gaze is None for r, _ in nulls])
    return float(acc), float(acc8), float(null)


def test_cue_based_accuracy_with_blinks(calibrated: GazeCalibrator,
                                        sessions: tuple[Recording, Recording]) -> None:
    acc, acc8, null = _score_cue_based(calibrated, sessions[1])
    assert acc >= 0.9 and acc8 >= 0.9
    assert null >= 0.95  # blink and rest trials give no command
    assert len(calibrated.classes_) == 16


def test_blinks_never_become_up_commands(calibrated: GazeCalibrator) -> None:
    rng = np.random.default_rng(5)
    trials = [Trial(3.0 + 2.0 * k, "blink") for k in range(12)]
    rec = make_eog_session(rng, trials=trials, blinks_per_min=0.0)
    assert all(r.gaze is None for r in calibrated.classify(rec))
    det = GazeDetector(calibrated)
    cmds = det.update(_hv(rec), 0.0)
    assert cmds == []


def test_cue_free_one_command_per_look_and_return(calibrated: GazeCalibrator) -> None:
    rng = np.random.default_rng(6)
    plan = [(Direction.UR, Size.LONG), (Direction.L, Size.SHORT), (Direction.D, Size.LONG),
            (Direction.R, Size.SHORT), (Direction.UL, Size.LONG)]
    trials = [Trial(3.0 + 4.0 * k, "gaze", d, s) for k, (d, s) in enumerate(plan)]
    rec = make_eog_session(rng, trials=trials)
    cmds = GazeDetector(calibrated).update(_hv(rec), 0.0)
    assert [(c.direction, c.size) for c in cmds] == plan
    for c, tr in zip(cmds, trials, strict=True):
        assert 0.1 < c.onset_s - tr.onset_s < 0.4  # saccade latency ~0.19 s
        assert c.t_s - c.onset_s <= 0.5  # decision floor


@settings(max_examples=8, deadline=None)
@given(chunk=st.integers(1, 97))
def test_cue_free_is_chunk_size_invariant(calibrated: GazeCalibrator,
                                          sessions: tuple[Recording, Recording],
                                          chunk: int) -> None:
    rec = sessions[1].crop(0.0, 60.0)
    hv = _hv(rec)
    whole = GazeDetector(calibrated).update(hv, 0.0)
    det = GazeDetector(calibrated)
    parts = []
    for i in range(0, hv.shape[1], chunk):
        parts += det.update(hv[:, i:i + chunk], i / rec.fs_hz)
    assert parts == whole
    assert len(whole) >= 5


def test_other_rates_and_units() -> None:
    """120 Hz in raw ADC units (x 3.7 counts/uV): calibration and test in the same units."""
    rng = np.random.default_rng(8)
    recs = [make_eog_session(rng, fs_hz=120.0, n_per_class=3, blinks_per_min=10.0)
            for _ in range(2)]
    adc = [Recording(r.data * 3.7, r.fs_hz, r.labels, ("", ""), r.annotations) for r in recs]
    cal = GazeCalibrator().fit(adc[0])
    acc, _, null = _score_cue_based(cal, adc[1])
    assert acc >= 0.85 and null >= 0.9


def test_json_round_trip(calibrated: GazeCalibrator, sessions: tuple[Recording, Recording],
                         tmp_path: Path) -> None:
    back = GazeCalibrator.load(calibrated.save(tmp_path / "eog.json"))
    a = [r.as_dict() for r in calibrated.classify(sessions[1])]
    b = [r.as_dict() for r in back.classify(sessions[1])]
    assert a == b


def test_too_few_trials() -> None:
    rec = make_eog_session(np.random.default_rng(1), trials=[Trial(3.0, "gaze", Direction.R,
                                                                   Size.LONG)])
    with pytest.raises(CalibrationError, match="at least 2 classes"):
        GazeCalibrator().fit(rec)


def test_fewer_classes_four_directions_one_size() -> None:
    rng = np.random.default_rng(9)
    dirs = (Direction.R, Direction.U, Direction.L, Direction.D)
    recs = [make_eog_session(rng, directions=dirs, sizes=(Size.LONG,), n_per_class=5)
            for _ in range(2)]
    cal = GazeCalibrator().fit(recs[0])
    assert cal.classes_ == ["D", "L", "R", "U"]
    res = cal.classify(recs[1])
    assert all(r.gaze is None or r.gaze.size is None for r in res)


def test_cli_contracts(sessions: tuple[Recording, Recording], tmp_path: Path,
                       capsys: pytest.CaptureFixture[str]) -> None:
    cal = write_recording(tmp_path / "cal.edf", sessions[0])
    rec = write_recording(tmp_path / "rec.edf", sessions[1].crop(0, 90))
    assert main(["classify", "--calibration", str(cal), "--input", str(rec), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    n_trials = sum(1 for a in sessions[1].crop(0, 90).annotations
                   if parse_trial_label(a.text) is not None)
    assert len(out["trials"]) == n_trials
    assert set(out["trials"][0]) == {"onset_s", "direction", "size"}
    assert main(["detect", "--calibration", str(cal), "--input", str(rec), "--json"]) == 0
    cmds = json.loads(capsys.readouterr().out)["commands"]
    assert cmds and set(cmds[0]) == {"t_s", "onset_s", "direction", "size"}
    assert all(c["t_s"] >= c["onset_s"] for c in cmds)
    assert main(["detect", "--calibration", str(cal), "--input", str(rec), "--vertical", "X",
                 "--json"]) == 1
    assert "no channel 'X'" in capsys.readouterr().err
    assert main(["plot", "--calibration", str(cal), "--input", str(rec), "--out",
                 str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"


def test_real_recordings_blinks_against_mne(data_dir: Path) -> None:
    mne = pytest.importorskip("mne")
    import warnings

    from gateway.recordings import read_recording

    path = data_dir / "eog" / "eogert_test001.edf"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        raw = mne.io.read_raw_edf(path, preload=True, verbose="error")
        ev = mne.preprocessing.find_eog_events(raw, ch_name="EOG V", verbose="error")
    theirs = (ev[:, 0] - raw.first_samp) / raw.info["sfreq"]
    ours = find_blinks(read_recording(path))
    matched = sum(np.min(np.abs(theirs - t)) <= 0.2 for t in ours)
    assert matched / len(theirs) >= 0.9  # recall against MNE
    assert matched / len(ours) >= 0.8  # precision against MNE


def test_user_gain_changes_amplitude() -> None:
    a = make_eog_session(np.random.default_rng(3), EOGUser(gain_h_uV_per_deg=12.0),
                         n_per_class=1, n_blink=0, n_rest=0)
    b = make_eog_session(np.random.default_rng(3), EOGUser(gain_h_uV_per_deg=24.0),
                         n_per_class=1, n_blink=0, n_rest=0)
    assert np.ptp(b.channel("EOG H")) > 1.6 * np.ptp(a.channel("EOG H"))


def test_the_fall_of_a_removed_blink_is_no_command() -> None:
    """A brief blink whose template leaves its fall behind: the residue is not a "down" look."""
    user = GazeUser(fs_hz=250.0, gain_h_uV_per_deg=8.1, gain_v_uV_per_deg=17.4,
                    crosstalk_h_to_v=0.19, crosstalk_v_to_h=-0.04, ac_tau_s=None,
                    drift_uV_per_sqrt_s=3.7, noise_uV=7.7, blinks_per_min=18.0,
                    blink_uV=(186.0, 314.0), blink_rise_s=0.028, blink_fall_s=0.044,
                    blink_h_leak=0.1, speed_factor=1.04, short_deg=4.2, long_deg=11.0,
                    trial_s=3.6, mains_hz=60.0, mains_uV=41.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = GazeCalibrator().fit(make_session(np.random.default_rng(52), user))
    blinking = replace(user, blinks_per_min=30.0)  # rest and blink trials only, 5.7 min
    rec = make_session(np.random.default_rng(1052), blinking, n_per_class=0, n_null=30)
    cmds = run_detector(GazeDetector(cal, rec.fs_hz), rec, "EOG H", "EOG V")
    assert len(cmds) <= 3, cmds  # without the rule: 14 (each a "D" just after a blink)


def _bumps(rec: Recording, times_s: list[float], width_s: float, hv_uV: tuple[float, float]
           ) -> Recording:
    """``rec`` with a raised-cosine transient of ``width_s`` at each time (not an eye)."""
    t = np.arange(rec.n_samples) / rec.fs_hz
    data = rec.data.copy()
    for t0 in times_s:
        inside = (t >= t0) & (t < t0 + width_s)
        w = 0.5 - 0.5 * np.cos(2 * np.pi * (t[inside] - t0) / width_s)
        data[0, inside] += hv_uV[0] * w
        data[1, inside] += hv_uV[1] * w
    return replace(rec, data=data)


def test_a_transient_narrower_than_any_look_is_no_command(calibrated: GazeCalibrator,
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    """A 24-40 ms bump of a look's size (the residue of a pulse artefact) issues nothing;
    looks held 0.2-0.6 s give the same commands as without the rule."""
    rest = make_eog_session(np.random.default_rng(7), trials=[], duration_s=40.0)
    times = [3.0 + 2.5 * k for k in range(14)]
    for width_s in (0.024, 0.04):
        for hv in ((180.0, 0.0), (0.0, -120.0), (-150.0, 90.0), (110.0, 110.0)):
            rec = _bumps(rest, times, width_s, hv)
            assert GazeDetector(calibrated).update(_hv(rec), 0.0) == [], (width_s, hv)
    plan = [(d, s) for d in Direction for s in Size]
    brief = make_eog_session(np.random.default_rng(8), EOGUser(hold_s=0.3),
                             trials=[Trial(3.0 + 4.0 * k, "gaze", d, s)
                                     for k, (d, s) in enumerate(plan)])
    with_rule = GazeDetector(calibrated).update(_hv(brief), 0.0)
    monkeypatch.setattr(online, "MIN_LOOK_S", 0.0)
    assert with_rule == GazeDetector(calibrated).update(_hv(brief), 0.0)
    assert len(with_rule) >= len(plan) // 2


def test_a_removed_blink_takes_its_ac_undershoot_along() -> None:
    """An AC-coupled blink ends below the baseline and comes back with the coupling's tau:
    removed with the template cut at +0.45 s, that undershoot stayed behind as a step (issued
    in the demo's blink storm as "down"); now it goes with the blink, also in the samples
    that come after the fit (a live detector's future)."""
    fs, tau = 250.0, 0.32
    t = np.arange(round(12.0 * fs)) / fs
    peaks_s = [2.0, 4.5, 7.0, 9.5]
    dc = sum(_blink(t, p - 0.1, 300.0) for p in peaks_s)
    b, a = signal.butter(1, 1.0 / (2 * np.pi * tau), "highpass", fs=fs)
    v = signal.lfilter(b, a, dc)
    template = BlinkTemplate.from_blinks(v, [round(p * fs) for p in peaks_s], fs)
    assert template.values[-1] < -0.05  # a cut there would leave > 5 % of the blink
    hv = np.vstack([np.zeros_like(v), v])
    peak = round(peaks_s[0] * fs)
    cleaned, _ = remove_blink(hv, fs, peak, template, tau, fit_end=peak + round(0.46 * fs))
    after = cleaned[1, peak - round(0.15 * fs):round(peaks_s[1] * fs) - round(0.3 * fs)]
    assert np.abs(after).max() < 0.05 * 300.0, np.abs(after).max()


def test_a_cue_past_the_recordings_end_is_left_out_of_the_calibration(
        caplog: pytest.LogCaptureFixture) -> None:
    from eog.synthetic import EOGUser
    from gateway.recording import Annotation, Recording

    # a noisier user than the default: the calibration fits every candidate threshold
    rec = make_eog_session(np.random.default_rng(12), EOGUser(noise_uV=8.0), n_per_class=2)
    late = Recording(rec.data, rec.fs_hz, rec.labels, rec.units,
                     (*rec.annotations, Annotation(rec.duration_s + 50.0, 2.0, "gaze:UR:long")))
    want = GazeCalibrator().fit(rec).quality_
    with caplog.at_level("WARNING", logger="eog.classify"):
        got = GazeCalibrator().fit(late).quality_
    assert all(v is not None for v in got["cv_accuracy_by_saccade_threshold"].values())
    assert caplog.text.count("1 trial annotation(s) outside the recording") == 1  # not 4
    keys = [k for k in want if k.startswith("cv_")]
    assert keys and json.dumps({k: got[k] for k in keys}) == json.dumps({k: want[k] for k in keys})
