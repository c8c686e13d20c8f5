from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from bci.dsp import chain_sos  # the brain switch's own band-pass, as a realistic cascade
from gateway.sosfilter import SosFilter, _public_kernel, kernel_name


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), chunks=st.lists(st.integers(1, 400), min_size=1,
                                                       max_size=12))
def test_both_kernels_equal_one_pass_sosfilt(seed: int, chunks: list[int]) -> None:
    sos = chain_sos(500.0, (18.0, 26.0))
    x = 300.0 + np.random.default_rng(seed).normal(0, 20, sum(chunks))
    want, _ = signal.sosfilt(sos, x, zi=signal.sosfilt_zi(sos) * x[0])
    for f in (SosFilter(sos), SosFilter(sos, kernel=_public_kernel)):
        got, i = [], 0
        for n in chunks:
            got.append(f(x[i:i + n]))
            i += n
        np.testing.assert_allclose(np.concatenate(got), want, rtol=1e-12, atol=1e-9)


def test_filter_does_not_modify_input_and_reset_restarts() -> None:
    f = SosFilter(chain_sos(250.0, (20.0, 30.0)))
    x = np.random.default_rng(2).normal(size=300)
    keep = x.copy()
    first = f(x)
    np.testing.assert_array_equal(x, keep)
    assert not np.array_equal(f(x), first)  # continues from the state
    f.reset()
    np.testing.assert_array_equal(f(x), first)


def test_steady_start_and_identity() -> None:
    f = SosFilter(chain_sos(250.0, (20.0, 30.0)))
    np.testing.assert_allclose(f(np.full(100, 123.0)), 0.0, atol=1e-9)  # DC: no step
    ident = SosFilter(np.zeros((0, 6)))
    np.testing.assert_array_equal(ident(np.arange(5.0)), np.arange(5.0))
    assert ident(np.zeros(0)).size == 0
    assert kernel_name() in {"compiled", "sosfilt"}


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), chunks=st.lists(st.integers(1, 300), min_size=1,
                                                       max_size=10),
       gaps=st.lists(st.tuples(st.integers(0, 2000), st.integers(1, 40)), max_size=4))
def test_signals_with_gaps_filter_alike_in_any_chunking(seed: int, chunks: list[int],
                                                        gaps: list[tuple[int, int]]) -> None:
    # (2, n) with NaN gaps, possibly at the start and across chunk edges: each row as if alone
    sos = signal.butter(4, [0.5, 40.0], btype="bandpass", fs=250.0, output="sos")
    n = sum(chunks)
    x = np.random.default_rng(seed).normal(0, 30, (2, n)) + np.array([[200.0], [-80.0]])
    for at, length in gaps:
        x[at % 2, at % n:at % n + length] = np.nan
    whole = SosFilter(sos, hold_nan=True)(x)
    f, got, i = SosFilter(sos, hold_nan=True), [], 0
    for k in chunks:
        got.append(f(x[:, i:i + k]))
        i += k
    np.testing.assert_allclose(np.hstack(got), whole, rtol=1e-12, atol=1e-9)
    assert np.isfinite(whole).all()
    for row in range(2):
        alone = SosFilter(sos, hold_nan=True)(x[row])
        np.testing.assert_allclose(whole[row], alone, rtol=1e-12, atol=1e-9)


def test_a_held_gap_is_the_last_finite_sample() -> None:
    sos = signal.butter(2, 10.0, fs=250.0, output="sos")
    x = np.array([np.nan, np.nan, 5.0, 6.0, np.nan, np.nan, 7.0])
    got = SosFilter(sos, hold_nan=True)(x)
    np.testing.assert_array_equal(got[:2], 0.0)  # not started before its first sample
    np.testing.assert_allclose(got[2:], SosFilter(sos)(np.array([5.0, 6.0, 6.0, 6.0, 7.0])))
    f = SosFilter(sos, hold_nan=True)
    f(np.array([1.0, 2.0]))
    np.testing.assert_allclose(f(np.array([np.nan, 3.0])),
                               SosFilter(sos)(np.array([1.0, 2.0, 2.0, 3.0]))[2:])


def test_a_stream_that_begins_with_gaps_starts_at_its_first_sample_in_any_chunking() -> None:
    sos = signal.butter(2, [1.0, 30.0], btype="bandpass", fs=250.0, output="sos")
    x = np.vstack([np.r_[np.full(7, np.nan), np.linspace(100, 120, 50)],
                   np.r_[np.linspace(-5, 5, 20), np.full(37, np.nan)]])
    whole = SosFilter(sos, hold_nan=True)(x)
    f = SosFilter(sos, hold_nan=True)
    parts = np.hstack([f(x[:, i:i + 3]) for i in range(0, x.shape[1], 3)])
    np.testing.assert_allclose(parts, whole, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(whole[0, 7], 0.0, atol=1e-9)  # steady start: no step


def test_the_number_of_signals_is_fixed_until_reset() -> None:
    f = SosFilter(signal.butter(2, 10.0, fs=250.0, output="sos"))
    f(np.zeros((2, 10)))
    with pytest.raises(ValueError, match="reset"):
        f(np.zeros((3, 10)))
    f.reset()
    assert f(np.zeros((3, 10))).shape == (3, 10)
