"""Pure DSP kernels of the brain switch (vectorised; inputs are never modified).

The chain of the seed (Kanoh et al. 2006): causal band-pass, square, 1 s moving average.
fesgate adds 50 and 60 Hz notches in front (mains must not fire the switch) and a reference
band above beta whose power flags EMG bursts. Every kernel here has a streaming twin in
:mod:`bci.online` whose chunked output equals the one-pass output.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from gateway.filters import design_notches
from safety.errors import SignalError

__all__ = [
    "band_power",
    "chain_sos",
    "design_bandpass",
    "design_notches",
    "moving_average",
    "reference_band",
]

Array = NDArray[np.float64]


def design_bandpass(fs_hz: float, band_hz: tuple[float, float], order: int = 4) -> Array:
    """Return a Butterworth band-pass as second-order sections.

    Parameters
    ----------
    fs_hz : float
        Sampling rate [Hz].
    band_hz : (float, float)
        Pass band [Hz]; the upper edge must lie below Nyquist.
    order : int
        Butterworth order of each edge (the band-pass has ``2 * order`` poles).

    Returns
    -------
    ndarray, shape (n_sections, 6)
    """
    lo, hi = float(band_hz[0]), float(band_hz[1])
    if not 0 < lo < hi < fs_hz / 2:
        raise SignalError(f"band {band_hz} Hz must satisfy 0 < lo < hi < fs/2 = {fs_hz / 2} Hz")
    return np.asarray(signal.butter(order, [lo, hi], btype="bandpass", fs=fs_hz, output="sos"))


def reference_band(fs_hz: float, band_hz: tuple[float, float]) -> tuple[float, float] | None:
    """Return the EMG reference band above ``band_hz``: 8 Hz wide, starting 6 Hz above it.

    Returns ``None`` when no such band fits below ``0.45 * fs``.

    Parameters
    ----------
    fs_hz : float
        Sampling rate [Hz].
    band_hz : tuple of float
        The switch's band (low, high) [Hz].

    Returns
    -------
    tuple of float or None
        The reference band (low, high) [Hz], from max(high + 6, 36) Hz and at most 8 Hz wide
        below 0.45 fs; None when less than 3 Hz fits.
    """
    lo = max(band_hz[1] + 6.0, 36.0)
    hi = min(lo + 8.0, 0.45 * fs_hz)
    if hi - lo < 3.0:
        return None
    return (lo, hi)


def moving_average(x: Array, n: int) -> Array:
    """Causal moving average over the last ``n`` samples (fewer at the start).

    ``y[k] = mean(x[max(0, k - n + 1) : k + 1])``, computed from a cumulative sum.

    Parameters
    ----------
    x : ndarray
        Samples (1-D).
    n : int
        Window length [samples], >= 1.

    Returns
    -------
    ndarray
        The average, same length as ``x``.
    """
    if n < 1:
        raise SignalError(f"moving average needs n >= 1, got {n}")
    c = np.zeros(x.size + 1)
    np.cumsum(x, dtype=np.float64, out=c[1:])
    head = min(n - 1, x.size)
    out = np.empty(x.size)
    out[:head] = c[1:head + 1] / np.arange(1, head + 1)
    if x.size > head:
        out[head:] = (c[n:] - c[:x.size - n + 1]) / n
    return out


def band_power(x: Array, fs_hz: float, band_hz: tuple[float, float], *,
               average_s: float = 1.0, mains_hz: Sequence[float] = (50.0, 60.0),
               order: int = 4) -> Array:
    """Band power of the seed: notch, band-pass, square, causal moving average.

    Parameters
    ----------
    x : ndarray, shape (n_samples,)
        The signal [uV].
    fs_hz : float
        Sampling rate [Hz].
    band_hz : (float, float)
        Pass band [Hz].
    average_s : float
        Moving-average window [s] (the seed: 1 s).
    mains_hz : sequence of float
        Mains frequencies to notch [Hz] (empty: none).
    order : int
        Butterworth order.

    Returns
    -------
    ndarray, shape (n_samples,)
        Band power [uV^2], causal: sample ``k`` depends on samples ``<= k`` only.

    Notes
    -----
    The filters start in the steady state of the first sample (``scipy.signal.sosfilt_zi``),
    as the streaming filters do: a DC offset does not ring through the band-pass as a step.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise SignalError(f"band_power expects a 1-D signal, got shape {x.shape}")
    if x.size == 0:
        return np.zeros(0)
    sos = chain_sos(fs_hz, band_hz, mains_hz, order)
    y, _ = signal.sosfilt(sos, x, zi=signal.sosfilt_zi(sos) * x[0])
    return moving_average(y * y, max(1, round(average_s * fs_hz)))


def chain_sos(fs_hz: float, band_hz: tuple[float, float],
              mains_hz: Sequence[float] = (50.0, 60.0), order: int = 4) -> Array:
    """Return the notches followed by the band-pass as one cascade of sections.

    Parameters
    ----------
    fs_hz : float
        Sampling rate [Hz].
    band_hz : tuple of float
        Pass band (low, high) [Hz].
    mains_hz : sequence of float
        Mains frequencies to notch [Hz].
    order : int
        Butterworth band-pass order.

    Returns
    -------
    ndarray, shape (n_sections, 6)
        Second-order sections for :class:`gateway.sosfilter.SosFilter`.
    """
    return np.vstack([design_notches(fs_hz, mains_hz), design_bandpass(fs_hz, band_hz, order)])
