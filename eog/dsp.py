"""EOG preprocessing: the seed's 0.5-100 Hz band (capped below Nyquist), causal, streaming.

The seed's 0.5-100 Hz is its amplifier's band: the 0.5 Hz edge *is* the AC coupling (tau
0.32 s). AC-coupled input therefore gets only the low-pass (a second 0.5 Hz high-pass would
make every gaze cross zero after 0.32 s and look like a blink). DC-coupled input gets a
0.05 Hz high-pass against drift, which keeps the fixation plateaus, and the low-pass. The
filters are causal with explicit state, so cue-based classification and cue-free online
detection see the same samples. Mains (50 and 60 Hz with their first harmonics) is notched
first where the calibration recording shows it (:func:`detect_mains`). Any rate from 100 Hz to
2 kHz, in uV or raw ADC units.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from gateway.filters import design_notches
from gateway.sosfilter import SosFilter
from safety.errors import SignalError

__all__ = ["EOGFilter", "SpeedFilter", "design_eog_filter", "detect_mains", "speed"]

Array = NDArray[np.float64]
DRIFT_HZ = 0.05
"""High-pass of DC-coupled input against electrode drift [Hz]."""
SEED_LOWPASS_HZ = 100.0
"""The seed's upper band edge [Hz] (its amplifier's)."""
SPEED_CUTOFF_HZ = 25.0
"""Default low-pass of the eye speed [Hz] (older calibration files: this one)."""
SPEED_CUTOFFS_HZ = (SPEED_CUTOFF_HZ, 15.0)
"""The speed low-passes a calibration tries, in order of preference [Hz]: 15 Hz halves the
noise speed (white noise differentiated grows with the band) and keeps most of a saccade's
peak, which finds the small looks of a noisy recording, but lets slow events (drift, blink
tails) cross the threshold more often: a later one is kept only when it is better in
cross-validation (:class:`eog.classify.GazeCalibrator`)."""
MAINS_Q = 30.0
MAINS_RATIO = 10.0
"""Power at a mains frequency over its neighbourhood that counts as mains present."""


def design_eog_filter(fs_hz: float, *, band_hz: tuple[float, float] = (0.5, SEED_LOWPASS_HZ),
                      dc_coupled: bool = False, mains_hz: tuple[float, ...] = (),
                      lowpass_hz: float = SEED_LOWPASS_HZ) -> Array:
    """Return the preprocessing filter as second-order sections.

    The upper edge is capped at 0.4 fs (the seed's 100 Hz is above Nyquist at 120 and
    176 Hz). AC-coupled input (the amplifier already high-passed it at ``band_hz[0]``) gets
    the low-pass only; DC-coupled input also gets a first-order 0.05 Hz drift high-pass.

    Parameters
    ----------
    fs_hz : float
        Sampling rate [Hz].
    band_hz : tuple of float
        The seed's band (low, high) [Hz]; the low edge is the AC coupling's.
    dc_coupled : bool
        The amplifier is DC coupled.
    mains_hz : tuple of float
        Mains frequencies to notch [Hz] (with their first harmonics).
    lowpass_hz : float
        Below the seed's band edge: a 4th-order Butterworth low-pass at this frequency as well
        [Hz] (eye movements lie below it; stimulation pulses at 20-50 Hz and their harmonics
        above it, issue 23). At or above the band edge: the seed's filter alone.

    Returns
    -------
    ndarray, shape (n_sections, 6)
        Second-order sections for :class:`gateway.sosfilter.SosFilter`.
    """
    if not 100.0 <= fs_hz <= 2000.0:
        raise SignalError(f"EOG sampling rate must be 100 Hz to 2 kHz, got {fs_hz} Hz")
    hi = min(band_hz[1], 0.4 * fs_hz)
    lp = signal.butter(2, hi, btype="lowpass", fs=fs_hz, output="sos")
    parts = [_mains_notches(fs_hz, mains_hz), lp]
    if not lowpass_hz >= 5.0:
        raise SignalError(f"EOG low-pass must be at least 5 Hz, got {lowpass_hz} Hz")
    if lowpass_hz < hi:
        parts.append(signal.butter(4, lowpass_hz, btype="lowpass", fs=fs_hz, output="sos"))
    if dc_coupled:
        parts.insert(0, signal.butter(1, DRIFT_HZ, btype="highpass", fs=fs_hz, output="sos"))
    return np.vstack([p for p in parts if len(p)])


def _mains_notches(fs_hz: float, mains_hz: tuple[float, ...]) -> Array:
    """IIR notches (Q = 30) at ``mains_hz`` (and their first harmonics) below 0.48 fs.

    Mains reaches the EOG at tens of uV (a 5 deg saccade at 8 uV/deg is 40 uV); a 2 Hz wide
    notch takes nothing from the eye movements, which lie below 30 Hz.
    """
    freqs = sorted({g for f in mains_hz for g in (f, 2 * f)})
    return design_notches(fs_hz, freqs, MAINS_Q, below=0.96)


def detect_mains(hv: Array, fs_hz: float, *, ratio: float = MAINS_RATIO) -> tuple[float, ...]:
    """Return the mains frequencies (50, 60 Hz) present in a recording's (H, V).

    A frequency is present when the power within 0.5 Hz of it, on either channel, exceeds
    ``ratio`` times the median power 2-8 Hz either side (Welch, 2 s segments). Calibration
    decides once per user; the online filter notches what it found (nothing, when the
    amplifier already removed mains: then the filter is the seed's).

    Parameters
    ----------
    hv : ndarray, shape (2, n)
        H and V samples [uV or ADC units].
    fs_hz : float
        Sampling rate [Hz].
    ratio : float
        Power ratio above which a mains line counts as present.

    Returns
    -------
    tuple of float
        The mains frequencies found [Hz] (empty: none).
    """
    x = np.nan_to_num(np.asarray(hv, dtype=np.float64))
    if x.shape[1] < round(4 * fs_hz):
        return ()
    f, p = signal.welch(x, fs=fs_hz, nperseg=round(2 * fs_hz), axis=1)
    found = []
    for m in (50.0, 60.0):
        if m >= 0.48 * fs_hz:
            continue
        at = np.abs(f - m) <= 0.5
        side = (np.abs(f - m) >= 2.0) & (np.abs(f - m) <= 8.0) & (f < 0.5 * fs_hz)
        if at.any() and side.any() and np.any(p[:, at].mean(axis=1) >
                                               ratio * np.median(p[:, side], axis=1)):
            found.append(m)
    return tuple(found)


class EOGFilter:
    """Streaming preprocessing of (H, V): ``update(chunk) -> filtered`` with ``reset()``.

    The platform's :class:`gateway.sosfilter.SosFilter`: each channel starts from its first
    finite sample's level (no step response at start-up); a NaN sample is held at the last
    finite one of its channel, across chunks.
    """

    def __init__(self, fs_hz: float, *, dc_coupled: bool = False,
                 mains_hz: tuple[float, ...] = (), lowpass_hz: float = SEED_LOWPASS_HZ) -> None:
        self.fs_hz = fs_hz
        self._filter = SosFilter(design_eog_filter(fs_hz, dc_coupled=dc_coupled,
                                                   mains_hz=mains_hz, lowpass_hz=lowpass_hz),
                                 hold_nan=True)

    @property
    def sos(self) -> Array:
        """The filter's second-order sections, shape (n_sections, 6)."""
        return self._filter.sos

    def reset(self) -> None:
        """Forget the filter state."""
        self._filter.reset()

    def update(self, hv: Array) -> Array:
        """Filter a chunk of shape (2, n) [uV or ADC units]; NaN samples are held.

        Parameters
        ----------
        hv : ndarray, shape (2, n)
            H and V samples [uV or ADC units].

        Returns
        -------
        ndarray, shape (2, n)
            The filtered samples, same units.
        """
        x = np.asarray(hv, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] != 2:
            raise SignalError(f"EOG chunk must have shape (2, n), got {x.shape}")
        return self._filter(x)


class SpeedFilter:
    """Speed of the (H, V) trace [units/s], streaming with explicit state.

    A causal low-pass (25 Hz by default; 0.2 fs at low rates), then the first difference.

    Saccades carry their energy below about 30 Hz; differentiating white noise does not, so
    the low-pass keeps the saccade peaks and removes most of the noise speed. A noisier user's
    calibration may choose a lower cut-off (:data:`SPEED_CUTOFFS_HZ`).

    Parameters
    ----------
    fs_hz : float
        Sampling rate [Hz].
    cutoff_hz : float
        The low-pass's cut-off [Hz].
    """

    def __init__(self, fs_hz: float, cutoff_hz: float = SPEED_CUTOFF_HZ) -> None:
        self.fs_hz = fs_hz
        self._lowpass = SosFilter(signal.butter(2, min(cutoff_hz, 0.2 * fs_hz), btype="lowpass",
                                                fs=fs_hz, output="sos"))
        self.reset()

    def reset(self) -> None:
        """Forget the state."""
        self._lowpass.reset()
        self._last: Array | None = None

    def update(self, hv: Array) -> Array:
        """Return the speed of each sample of the (2, n) chunk.

        Parameters
        ----------
        hv : ndarray, shape (2, n)
            H and V samples [uV or ADC units].

        Returns
        -------
        ndarray, shape (n,)
            Speed of the (H, V) trace [units/s].
        """
        if hv.shape[1] == 0:
            return np.zeros(0)
        if self._last is None:
            self._last = np.array(hv[:, 0], dtype=np.float64)
        y = self._lowpass(hv)
        d = np.diff(y, axis=1, prepend=self._last[:, None]) * self.fs_hz
        self._last = y[:, -1].copy()
        return np.hypot(d[0], d[1])


def speed(hv: Array, fs_hz: float, cutoff_hz: float = SPEED_CUTOFF_HZ) -> Array:
    """One-pass :class:`SpeedFilter` over a whole (2, n) trace [units/s].

    Parameters
    ----------
    hv : ndarray, shape (2, n)
        A whole H, V trace [uV or ADC units].
    fs_hz : float
        Sampling rate [Hz].
    cutoff_hz : float
        The speed's low-pass cut-off [Hz].

    Returns
    -------
    ndarray, shape (n,)
        Speed of the trace [units/s].
    """
    return SpeedFilter(fs_hz, cutoff_hz).update(np.asarray(hv, dtype=np.float64))
