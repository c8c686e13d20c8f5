"""Features of one eye-movement excursion, shared by cue-based and cue-free detection.

An excursion starts at a saccade onset (speed above an adaptive threshold). Over the next
``window_s`` the seed's feature is computed: the centroid of the samples whose norm is at
least 80 % of the window's maximum, relative to the baseline just before the onset. Shape
features tell blinks from gazes: the half-height width of the peak, the fraction of the peak
left 0.35 s after it, the vertical dominance and the rise time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["WINDOW_S", "Excursion", "excursion", "noise_level", "saccade_onsets"]

Array = NDArray[np.float64]
WINDOW_S = 0.45
"""Excursion window after the saccade onset [s]: the decision floor of domain.md (0.3-0.5)."""
BASELINE_S = 0.1
"""Baseline window before the onset [s]."""
LAMBDA = 6.0
"""Saccade threshold in units of the robust speed noise (Engbert & Kliegl 2003 use 5-6)."""


@dataclass(frozen=True)
class Excursion:
    """What one excursion looks like (units of the input: uV or ADC units)."""

    onset_index: int
    centroid_h: float
    centroid_v: float
    peak_norm: float
    fwhm_s: float
    return_fraction: float
    vertical_dominance: float
    rise_s: float
    peak_h: float = 0.0
    peak_v: float = 0.0
    end_h: float = 0.0
    end_v: float = 0.0
    peak_index: int = 0
    v_peak: float = 0.0
    norm_fwhm_s: float = math.inf
    """Half-height width of the (H, V) norm around its peak [s]: how long the eye stays
    near where it went (a look holds; a transient of the recording does not)."""

    @property
    def centroid(self) -> tuple[float, float]:
        """The seed's feature: centroid of the >= 80 % samples (H, V)."""
        return (self.centroid_h, self.centroid_v)

    def extended(self) -> list[float]:
        """Features of the stronger model: centroid, peak and end-of-window vectors."""
        return [self.centroid_h, self.centroid_v, self.peak_h, self.peak_v, self.end_h,
                self.end_v]

    def shape(self) -> list[float]:
        """Shape features for the blink model: half-height width, return, rise time."""
        return [self.fwhm_s, self.return_fraction, self.rise_s]


def noise_level(spd: Array) -> float:
    """Robust scale of the speed (median-based, as Engbert & Kliegl): ``sqrt(med(s^2))``.

    Parameters
    ----------
    spd : ndarray
        Eye speed [uV/s].

    Returns
    -------
    float
        Its robust scale [uV/s].
    """
    return float(np.sqrt(np.median(spd**2))) + 1e-12


def saccade_onsets(spd: Array, threshold: float, refractory_n: int) -> NDArray[np.int64]:
    """Return where the speed first rises above ``threshold`` (one per ``refractory_n``).

    Parameters
    ----------
    spd : ndarray
        Eye speed [uV/s].
    threshold : float
        Speed threshold [uV/s].
    refractory_n : int
        Fewest samples between two onsets.

    Returns
    -------
    ndarray of int
        Onset samples.
    """
    above = spd > threshold
    rises = np.flatnonzero(above & ~np.concatenate(([False], above[:-1])))
    kept: list[int] = []
    for r in rises.tolist():
        if not kept or r - kept[-1] >= refractory_n:
            kept.append(r)
    return np.asarray(kept, dtype=np.int64)


def excursion(hv: Array, fs_hz: float, onset: int, window_s: float = WINDOW_S) -> Excursion:
    """Compute the excursion features of ``hv`` (2, n) from sample ``onset``.

    The centroid and peak describe the (H, V) vector (the seed's feature); the shape
    features (half-height width, return fraction, rise time, vertical dominance) describe
    the vertical channel alone, where a blink lives, so that a horizontal saccade during a
    blink does not hide it.

    Parameters
    ----------
    hv : ndarray, shape (2, n)
        Horizontal and vertical EOG [uV].
    fs_hz : float
        Sampling rate [Hz].
    onset : int
        The saccade's onset sample.
    window_s : float
        Length of the excursion looked at [s].

    Returns
    -------
    Excursion
        Its centroid, peak and shape features.
    """
    b0 = max(0, onset - round(BASELINE_S * fs_hz))
    base = np.median(hv[:, b0:onset + 1], axis=1)
    seg = hv[:, onset:onset + round(window_s * fs_hz) + 1] - base[:, None]
    norm = np.hypot(seg[0], seg[1])
    peak = int(np.argmax(norm))
    top = norm >= 0.8 * norm[peak]
    ch, cv = float(seg[0, top].mean()), float(seg[1, top].mean())
    v = seg[1]
    vp = int(np.argmax(np.abs(v)))
    fwhm, ret, rise = _shape(np.abs(v) * (np.sign(v[vp]) * v > 0), vp, fs_hz)
    dom = abs(v[vp]) / (abs(v[vp]) + abs(seg[0, vp]) + 1e-12)
    tail = seg[:, -max(1, round(0.1 * fs_hz)):].mean(axis=1)
    return Excursion(onset, ch, cv, float(norm[peak]), fwhm, ret, float(dom), rise,
                     float(seg[0, peak]), float(seg[1, peak]), float(tail[0]), float(tail[1]),
                     onset + peak, float(v[vp]), _shape(norm, peak, fs_hz)[0])


def _shape(a: Array, peak: int, fs_hz: float) -> tuple[float, float, float]:
    """Half-height width, fraction left 0.35 s after the peak, rise time of a positive trace."""
    half = a < 0.5 * a[peak]
    after = np.flatnonzero(half[peak:])
    before = np.flatnonzero(half[:peak])
    fall = (after[0] if after.size else a.size - peak) / fs_hz
    rise = (peak - before[-1]) / fs_hz if before.size else peak / fs_hz
    k = min(peak + round(0.35 * fs_hz), a.size - 1)
    d = (k - peak) / fs_hz
    if d < 0.15:
        return rise + fall, 1.0, rise  # too little seen after the peak to call it a return
    ret = float(max(a[k], 0.0) / (a[peak] + 1e-12))
    return rise + fall, ret ** (0.35 / d), rise  # as if seen 0.35 s after (exponential decay)
