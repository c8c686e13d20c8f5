from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from bci.dsp import chain_sos
from bci.sosfilter import SosFilter, _public_kernel, kernel_name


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
