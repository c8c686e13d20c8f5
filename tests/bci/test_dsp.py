from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from bci.dsp import band_power, chain_sos, design_notches, moving_average
from bci.online import StreamingBandPower


def test_band_power_against_brute_force_oracle() -> None:
    rng = np.random.default_rng(3)
    fs, x = 160.0, rng.normal(0, 10, 800)
    sos = chain_sos(fs, (20.0, 30.0))
    y, level = x.copy(), x[0]
    for sec in sos:  # cascade, one section at a time, direct form, each in steady state
        b, a = sec[:3], sec[3:]
        y, _ = signal.lfilter(b, a, y, zi=signal.lfilter_zi(b, a) * level)
        level *= b.sum() / a.sum()  # the next section's steady input
    sq = y * y
    n = 160
    want = np.array([sq[max(0, k - n + 1): k + 1].mean() for k in range(sq.size)])
    np.testing.assert_allclose(band_power(x, fs, (20.0, 30.0)), want, rtol=1e-8, atol=1e-10)


def test_a_dc_offset_does_not_ring_through_the_band_pass() -> None:
    fs = 250.0
    x = 5000.0 + np.random.default_rng(1).normal(0, 10, int(10 * fs))  # 5 mV electrode offset
    p = band_power(x, fs, (20.0, 30.0))
    settled = np.median(p[int(3 * fs):])
    assert p.max() < 3 * settled  # from the first second on: the noise's power, no step


def test_sinusoid_in_band_has_half_its_squared_amplitude() -> None:
    fs = 250.0
    t = np.arange(int(20 * fs)) / fs
    p_in = band_power(4.0 * np.sin(2 * np.pi * 25 * t), fs, (20.0, 30.0))
    p_out = band_power(4.0 * np.sin(2 * np.pi * 10 * t), fs, (20.0, 30.0))
    assert abs(np.median(p_in[-1000:]) - 8.0) < 0.5
    assert np.median(p_out[-1000:]) < 0.01


def test_notches_remove_mains() -> None:
    fs = 250.0
    t = np.arange(int(20 * fs)) / fs
    for mains in (50.0, 60.0):
        hum = 200.0 * np.sin(2 * np.pi * mains * t)
        with_notch = np.median(band_power(hum, fs, (24.0, 34.0))[-2000:])
        without = np.median(band_power(hum, fs, (24.0, 34.0), mains_hz=())[-2000:])
        assert with_notch < without / 100
        assert with_notch < 0.05
    assert design_notches(100.0).shape[0] == 0  # nothing below 0.95 Nyquist


def test_kernels_do_not_modify_their_input() -> None:
    x = np.random.default_rng(0).normal(size=500)
    keep = x.copy()
    band_power(x, 250.0, (20.0, 30.0))
    moving_average(x, 10)
    np.testing.assert_array_equal(x, keep)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), fs=st.sampled_from([100.0, 160.0, 250.0, 512.0, 1000.0]),
       chunks=st.lists(st.integers(1, 700), min_size=1, max_size=30))
def test_streaming_equals_one_pass(seed: int, fs: float, chunks: list[int]) -> None:
    x = np.random.default_rng(seed).normal(0, 20, sum(chunks))
    want = band_power(x, fs, (18.0, 26.0))
    sb = StreamingBandPower(fs, (18.0, 26.0))
    got, i = [], 0
    for n in chunks:
        got.append(sb.update(x[i:i + n]))
        i += n
    np.testing.assert_allclose(np.concatenate(got), want, rtol=1e-9, atol=1e-9)
    sb.reset()
    np.testing.assert_allclose(sb.update(x), want, rtol=1e-9, atol=1e-9)
