"""The platform's one streaming second-order-section filter: explicit state, steady start.

:class:`SosFilter` is the IIR filter of every streaming path (the brain switch's band-pass,
the EOG preprocessing and speed filters). Each signal starts in the steady state of its first
finite sample (as if it had stood at that value for ever; ``scipy.signal.sosfilt_zi``), so
that a recording's or a stream's DC offset does not ring through the filter as a step. With
``hold_nan=True`` a missing (NaN) sample is replaced by the last finite one of its signal,
also across chunks, and a signal starts at its first finite sample, so chunked and one-pass
outputs are equal with gaps too.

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
    hold_nan : bool
        Replace a NaN sample by the last finite sample of its signal instead of letting it
        poison the state; a signal then starts at its first finite sample (its output is 0
        before it), so the rule is causal and the same in any chunking.

    Notes
    -----
    Call it with a 1-D chunk (one signal, returns 1-D) or an (n_signals, n) chunk (returns the
    same shape); the number of signals is fixed by the first non-empty chunk until
    :meth:`reset`.
    """

    def __init__(self, sos: Array, kernel: Kernel | None = None, *,
                 hold_nan: bool = False) -> None:
        self.sos = np.ascontiguousarray(sos, dtype=np.float64).reshape(-1, 6)
        self._kernel = kernel or _KERNEL
        self.hold_nan = hold_nan
        n = self.sos.shape[0]
        self._unit_zi = signal.sosfilt_zi(self.sos) if n else np.zeros((0, 2))
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next sample starts the filter anew."""
        self._zi: Array | None = None
        self._last: Array | None = None  # last finite sample per signal (hold_nan)

    def __call__(self, x: Array) -> Array:
        """Return the filtered samples of ``x`` (1-D or (n_signals, n)); ``x`` is not modified."""
        x = np.asarray(x, dtype=np.float64)
        one = x.ndim == 1
        y = np.array(x, dtype=np.float64, copy=True).reshape(1, -1) if one else \
            np.array(x, dtype=np.float64, copy=True, order="C")
        if y.shape[1] == 0:
            return y[0] if one else y
        if self._zi is not None and self._zi.shape[0] != y.shape[0]:
            raise ValueError(f"chunk of {y.shape[0]} signals after {self._zi.shape[0]}: "
                             "reset() first")
        if self.hold_nan:
            self._hold_and_filter(y)
        elif self.sos.shape[0]:
            if self._zi is None:
                self._zi = self._unit_zi[np.newaxis] * y[:, :1, np.newaxis]
            self._kernel(self.sos, y, self._zi)
        return y[0] if one else y

    def _hold_and_filter(self, y: Array) -> None:
        """Hold NaN samples at the last finite one, then filter (in place).

        A signal starts at its first finite sample, in the steady state of that sample;
        before it, its output is 0. Causal: the same in any chunking.
        """
        if self._zi is None:
            self._zi = np.zeros((y.shape[0], *self._unit_zi.shape))
            self._last = np.full(y.shape[0], np.nan)
        assert self._last is not None
        bad = ~np.isfinite(y)
        if bad.any():
            idx = np.where(~bad, np.arange(y.shape[1]), -1)
            np.maximum.accumulate(idx, axis=1, out=idx)
            held = y[np.arange(y.shape[0])[:, None], np.maximum(idx, 0)]
            y[:] = np.where(idx >= 0, held, self._last[:, None])
        waiting = np.isnan(self._last)
        self._last = np.where(np.isnan(y[:, -1]), self._last, y[:, -1])
        if not waiting.any():
            if self.sos.shape[0]:
                self._kernel(self.sos, y, self._zi)
            return
        for r in range(y.shape[0]):  # a signal's first finite sample: only at the start
            finite = np.flatnonzero(np.isfinite(y[r]))
            begin = 0 if not waiting[r] else (finite[0] if finite.size else y.shape[1])
            if waiting[r] and finite.size:
                self._zi[r] = self._unit_zi * y[r, begin]
            row = np.ascontiguousarray(y[r:r + 1, begin:])
            if self.sos.shape[0] and row.shape[1]:
                zi = self._zi[r:r + 1].copy()
                self._kernel(self.sos, row, zi)
                self._zi[r] = zi[0]
            y[r, :begin] = 0.0
            y[r, begin:] = row[0]
