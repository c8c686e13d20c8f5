from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bci.calibrate import BrainSwitchCalibrator
from bci.commands import run_detector
from bci.metrics import Event, score
from bci.online import BrainSwitchDetector, SwitchParams
from bci.synthetic import EEGUser, make_eeg_session

FS = 250.0


def _params(threshold: float = 4.0) -> SwitchParams:
    return SwitchParams(FS, (24.0, 30.0), threshold, 0.5, 3.0, (36.0, 44.0), 50.0)


def _signal(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(int(40 * FS)) / FS
    bursts = 1 + 3 * ((t % 10) > 6)  # strong 27 Hz every 10 s
    x = rng.normal(0, 2, t.size) + bursts * 2.5 * np.sin(2 * np.pi * 27 * t)
    x[int(12 * FS): int(12.2 * FS)] = np.nan  # missing samples
    x[int(25 * FS): int(26 * FS)] = 3.0  # flat line
    return x


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 1000), chunks=st.lists(st.integers(1, 900), min_size=1, max_size=40))
def test_any_chunking_gives_the_same_detections(seed: int, chunks: list[int]) -> None:
    x = _signal(seed)
    whole = BrainSwitchDetector(_params()).update(x, 0.0)
    det = BrainSwitchDetector(_params())
    got, i = [], 0
    sizes = [*chunks, x.size]
    while i < x.size:
        n = sizes.pop(0) if sizes else x.size
        out = det.update(x[i:i + n], i / FS)
        got.append(out)
        i += n
    assert [d for o in got for d in o.detections_s] == whole.detections_s
    power = np.concatenate([o.power for o in got])
    np.testing.assert_allclose(power, whole.power, rtol=1e-9, atol=1e-9, equal_nan=True)
    assert whole.detections_s  # the signal does fire the switch


def test_a_chunk_that_starts_in_a_gap_restarts_the_filters() -> None:
    """A chunk boundary right where a flat line or NaNs begin (found by the test above)."""
    x = _signal(523)
    whole = BrainSwitchDetector(_params()).update(x, 0.0)
    for cut in [*range(int(12 * FS) - 2, int(12 * FS) + 3),
                *range(int(25.25 * FS) - 3, int(25.25 * FS) + 3)]:
        det = BrainSwitchDetector(_params())
        a, b = det.update(x[:cut], 0.0), det.update(x[cut:], cut / FS)
        assert a.detections_s + b.detections_s == whole.detections_s, cut
        np.testing.assert_allclose(np.concatenate([a.power, b.power]), whole.power,
                                   rtol=1e-9, atol=1e-9, equal_nan=True)


def test_gaps_never_detect() -> None:
    t = np.arange(int(30 * FS)) / FS
    x = 20.0 * np.sin(2 * np.pi * 27 * t)  # far above threshold everywhere
    x[int(10 * FS): int(11 * FS)] = np.nan
    x[int(18 * FS): int(20 * FS)] = 7.0
    out = BrainSwitchDetector(SwitchParams(FS, (24.0, 30.0), 1.0, 0.5, 1.0)).update(x, 0.0)
    det = np.array(out.detections_s)
    for lo, hi in ((10.0, 11.0 + 1.5), (18.0 + 0.25, 20.0 + 1.5)):  # gap + settle
        assert not ((det >= lo) & (det < hi)).any(), (lo, hi, det)
    assert not out.valid[int(10.5 * FS)] and not out.valid[int(19 * FS)]
    assert det.size >= 5


def test_an_electrode_offset_at_the_start_or_after_a_gap_never_fires() -> None:
    rng = np.random.default_rng(4)
    x = rng.normal(0, 2, int(20 * FS))
    x[: int(10 * FS)] += 4000.0  # 4 mV offset from the first sample
    x[int(10 * FS):] -= 2500.0  # and another after the gap
    x[int(10 * FS): int(10.1 * FS)] = np.nan
    params = _params(threshold=2.0)  # rest power of this noise in 24-30 Hz: about 0.2 uV^2
    out = BrainSwitchDetector(params).update(x, 0.0)
    assert out.detections_s == []
    settled = out.valid & (out.t_s > 1.0)
    assert np.nanmax(out.power[settled]) < params.threshold


def test_time_gap_between_chunks_is_a_gap() -> None:
    d = BrainSwitchDetector(_params())
    d.update(np.zeros(100) + np.random.default_rng(0).normal(size=100), 0.0)
    out = d.update(np.random.default_rng(1).normal(size=100), 5.0)  # 4.6 s missing
    assert out.t_s[0] == 5.0 and not out.valid.any()


def _idle_fp(cal: BrainSwitchCalibrator, **artefacts: float) -> float:
    rng = np.random.default_rng(7)
    idle = make_eeg_session(rng, EEGUser(), n_trials=0, duration_s=300.0, **artefacts)
    found = run_detector(cal.detector(), idle.derivation("Cz-FCz"), idle.fs_hz)
    return len(found) / 5.0


def test_emg_bursts_do_not_fire_the_switch(fitted: BrainSwitchCalibrator) -> None:
    base = _idle_fp(fitted)
    with_emg = _idle_fp(fitted, emg_per_min=6.0)
    ungated = BrainSwitchCalibrator.from_dict({**fitted.to_dict(), "gate_threshold": None})
    without_gate = _idle_fp(ungated, emg_per_min=6.0)
    assert without_gate > with_emg + 1.0  # EMG would fire an ungated switch
    assert with_emg <= base + 0.4


def test_mains_does_not_fire_the_switch(fitted: BrainSwitchCalibrator) -> None:
    base = _idle_fp(fitted)
    for mains in (50.0, 60.0):
        assert _idle_fp(fitted, mains_hz=mains, mains_uV=300.0) <= base + 0.2


def test_responder_detections(fitted: BrainSwitchCalibrator, responder_test) -> None:  # type: ignore[no-untyped-def]
    found = run_detector(fitted.detector(), responder_test.derivation("Cz-FCz"), FS)
    events = [Event(a.onset_s, a.duration_s or 3.0) for a in responder_test.annotations]
    m = score(found, events, responder_test.duration_s)
    assert m.tpr >= 0.8
    assert m.fp_per_min <= 1.0
    assert m.median_latency_s is not None and m.median_latency_s <= 4.0 + 2.0
