"""Streaming second-order-section filter with explicit state, started in steady state.

:class:`SosFilter` is the one IIR filter of the brain switch's streaming path. It starts in
the steady state of its first input sample (as if the signal had stood at that value for
ever; ``scipy.signal.sosfilt_zi``), so that a recording's or a stream's DC offset does not
ring through the band-pass as a step: band power at the start of a stream and after a gap
is the signal's, not the filter's. :func:`bci.dsp.band_power` starts the same way, so
chunked and one-pass outputs are equal.

Speed: ``scipy.signal.sosfilt`` validates and reshapes its arguments on every call (about
30 us, four times the filtering of a 1 s chunk at 1 kHz). The streaming filter calls
scipy's compiled cascade directly when the installed scipy provides it and it agrees with
``sosfilt`` on a probe at import; otherwise it falls back to ``sosfilt``. Both paths are
tested to give the same output.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy import signal

__all__ = ["SosFilter", "kernel_name"]

Array = NDArray[np.float64]
Kernel = Callable[[Array, Array, Array], None]
"""``kernel(sos, x, zi)``: filter ``x`` (n_signals, n) and update ``zi`` in place."""


def _public_kernel(sos: Array, x: Array, zi: Array) -> None:
    for row in range(x.shape[0]):
        x[row], zi[row] = signal.sosfilt(sos, x[row], zi=zi[row])


def _compiled_kernel() -> Kernel | None:
    """Return scipy's compiled cascade, if present and equal to ``sosfilt`` on a probe."""
    try:
        fn = importlib.import_module("scipy.signal._sosfilt")._sosfilt
    except (ImportError, AttributeError):
        return None
    sos = np.ascontiguousarray(signal.butter(2, [0.2, 0.4], btype="bandpass", output="sos"))
    probe = np.random.default_rng(0).normal(size=(1, 64))
    got, zi = probe.copy(), np.full((1, sos.shape[0], 2), 0.5)
    want, zf = signal.sosfilt(sos, probe[0], zi=zi[0].copy())
    try:
        fn(sos, got, zi)
    except Exception:  # any signature change: use the public path
        return None
    if not (np.array_equal(got[0], want) and np.array_equal(zi[0], zf)):
        return None
    kernel: Kernel = fn
    return kernel


_KERNEL: Kernel = _compiled_kernel() or _public_kernel


def kernel_name() -> str:
    """Which cascade the streaming filters use: ``"compiled"`` or ``"sosfilt"``."""
    return "sosfilt" if _KERNEL is _public_kernel else "compiled"


class SosFilter:
    """Causal SOS cascade, one chunk at a time, started in the steady state of its first sample.

    Parameters
    ----------
    sos : ndarray, shape (n_sections, 6)
        Second-order sections (may be empty: the identity).
    kernel : callable, optional
        The cascade to run (default: the fastest that agrees with ``scipy.signal.sosfilt``).
    """

    def __init__(self, sos: Array, kernel: Kernel | None = None) -> None:
        self.sos = np.ascontiguousarray(sos, dtype=np.float64).reshape(-1, 6)
        self._kernel = kernel or _KERNEL
        n = self.sos.shape[0]
        self._unit_zi = signal.sosfilt_zi(self.sos) if n else np.zeros((0, 2))
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next sample starts the filter anew."""
        self._zi: Array | None = None

    def __call__(self, x: Array) -> Array:
        """Return the filtered samples of ``x`` (1-D); ``x`` is not modified."""
        y = np.array(x, dtype=np.float64, copy=True).reshape(1, -1)
        if y.size == 0 or self.sos.shape[0] == 0:
            return y[0]
        if self._zi is None:
            self._zi = (self._unit_zi * y[0, 0])[np.newaxis]
        self._kernel(self.sos, y, self._zi)
        return y[0]
