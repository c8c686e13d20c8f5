"""Blink removal by model fitting, so that a saccade hidden under a blink is still seen.

Around a detected blink, the vertical channel is fitted by least squares as

    V(t) = c + a * B(t - t_peak) + b * S(t - s)

with ``B`` the blink template (peak 1), ``S`` the coupling's step response (AC: exp(-t/tau);
DC: a unit step) and the saccade time ``s`` searched on a 20 ms grid (or no saccade); the
horizontal channel the same way without the blink term's freedom in shape. The choice of
``s`` (or none) is made by BIC. Only the blink term is subtracted: the saccade stays, and
the usual excursion features can be measured on the cleaned trace.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["BlinkTemplate", "blink_span_s", "blink_wave", "fit_blink", "remove_blink",
           "subtract_blink"]

Array = NDArray[np.float64]
BEFORE_S = 0.15
AFTER_S = 0.45


@dataclass(frozen=True)
class BlinkTemplate:
    """A blink shape sampled at ``fs_hz`` from -0.15 s to +0.45 s around its peak (peak 1)."""

    fs_hz: float
    values: tuple[float, ...]

    @classmethod
    def default(cls, fs_hz: float) -> BlinkTemplate:
        """Return the published shape: fast rise, slower fall, ~100 ms half-height width.

        Parameters
        ----------
        fs_hz : float
            Sampling rate [Hz].

        Returns
        -------
        BlinkTemplate
            The template.
        """
        t = np.arange(-round(BEFORE_S * fs_hz), round(AFTER_S * fs_hz) + 1) / fs_hz
        sig = np.where(t < 0, 0.035, 0.06)
        return cls(fs_hz, tuple(np.exp(-0.5 * (t / sig) ** 2).tolist()))

    @classmethod
    def from_blinks(cls, v: Array, peaks: list[int], fs_hz: float) -> BlinkTemplate:
        """Median of peak-normalised blinks of the vertical trace ``v`` at ``peaks``.

        Parameters
        ----------
        v : ndarray
            The vertical EOG [uV].
        peaks : list of int
            Samples of the blinks' peaks.
        fs_hz : float
            Sampling rate [Hz].

        Returns
        -------
        BlinkTemplate
            The user's template.
        """
        lo, hi = round(BEFORE_S * fs_hz), round(AFTER_S * fs_hz)
        rows = []
        for p in peaks:
            if p - lo < 0 or p + hi >= v.size:
                continue
            seg = v[p - lo: p + hi + 1] - v[p - lo]
            if abs(seg[lo]) > 0:
                rows.append(seg / seg[lo])
        if len(rows) < 2:
            return cls.default(fs_hz)
        med = np.median(np.array(rows), axis=0)
        return cls(fs_hz, tuple((med - med[0]).tolist()))

    def at(self, t_s: Array) -> Array:
        """Template values at times ``t_s`` relative to the peak (0 outside its span).

        Parameters
        ----------
        t_s : ndarray
            Times relative to the peak [s].

        Returns
        -------
        ndarray
            The template's values (peak 1).
        """
        vals = np.asarray(self.values)
        x = t_s * self.fs_hz + round(BEFORE_S * self.fs_hz)
        return np.interp(x, np.arange(vals.size), vals, left=0.0, right=float(vals[-1]))


def blink_wave(template: BlinkTemplate, t_s: Array, tau_s: float) -> Array:
    """Return the template at ``t_s`` [s from the peak], its AC tail continued past its span.

    An AC-coupled blink ends below the baseline and comes back with the coupling's time
    constant: past the template's last sample (+0.45 s) its value decays as
    ``exp(-t / tau_s)`` for five time constants, then is 0. A template cut at +0.45 s would
    leave that undershoot (about 20 uV for a 250 uV blink at 0.32 s) as a step in the cleaned
    trace: a "look" in the opposite direction. DC coupled (``tau_s`` inf): cut at its span.

    Parameters
    ----------
    template : BlinkTemplate
        The blink's shape (peak 1).
    t_s : ndarray
        Times relative to the peak [s].
    tau_s : float
        Time constant of the AC coupling [s] (inf: DC).

    Returns
    -------
    ndarray
        The blink's values (peak 1).
    """
    w = template.at(t_s)
    end = AFTER_S + 0.5 / template.fs_hz
    past = t_s > end
    if math.isinf(tau_s):
        w[past] = 0.0
    else:
        d = t_s[past] - AFTER_S
        w[past] = template.values[-1] * np.exp(-d / tau_s) * (d <= 5.0 * tau_s)
    w[t_s < -BEFORE_S] = 0.0
    return w


def blink_span_s(tau_s: float) -> float:
    """How long after its peak a removed blink is still subtracted [s] (:func:`blink_wave`).

    Parameters
    ----------
    tau_s : float
        Time constant of the AC coupling [s] (inf: DC).

    Returns
    -------
    float
        The span after the peak [s].
    """
    return AFTER_S if math.isinf(tau_s) else AFTER_S + 5.0 * tau_s


def _step(t_s: Array, s: float, tau_s: float) -> Array:
    d = t_s - s
    out = np.zeros_like(t_s)
    on = d >= 0
    out[on] = 1.0 if math.isinf(tau_s) else np.exp(-d[on] / tau_s)
    return out


def remove_blink(hv: Array, fs_hz: float, peak: int, template: BlinkTemplate,
                 tau_s: float, fit_end: int | None = None) -> tuple[Array, float | None]:
    """Return ``hv`` (2, n) with the blink around sample ``peak`` removed.

    Also returns the fitted saccade's position in the window (``None`` when no saccade fits
    better than the blink alone).

    Parameters
    ----------
    hv : ndarray, shape (2, n)
        Horizontal and vertical EOG [uV].
    fs_hz : float
        Sampling rate [Hz].
    peak : int
        Sample of the blink's peak.
    template : BlinkTemplate
        The blink's shape.
    tau_s : float
        Time constant of the AC coupling [s] (inf: DC).
    fit_end : int, optional
        Fit only samples before this one (a live detector's present); the blink, its tail
        continued (:func:`blink_wave`), is subtracted from all of ``hv``.

    Returns
    -------
    tuple of (ndarray, float or None)
        ``hv`` without the blink, and the fitted saccade's position in the window [s] (None:
        no saccade fits better than the blink alone).
    """
    a_v, a_h, s_best = fit_blink(hv[:, :fit_end], fs_hz, peak, template, tau_s)
    out = hv.copy()
    subtract_blink(out, fs_hz, peak, (a_v, a_h), template, tau_s)
    return out, s_best


def subtract_blink(hv: Array, fs_hz: float, peak: int, amplitudes: tuple[float, float],
                   template: BlinkTemplate, tau_s: float, start: int = 0) -> None:
    """Subtract a fitted blink (:func:`blink_wave`) from ``hv[:, start:]``, in place.

    Parameters
    ----------
    hv : ndarray, shape (2, n)
        Horizontal and vertical EOG [uV]; changed in place.
    fs_hz : float
        Sampling rate [Hz].
    peak : int
        Sample of the blink's peak (may lie before ``hv``: a live buffer moved on).
    amplitudes : (float, float)
        The blink's amplitude on V and on H (:func:`fit_blink`).
    template : BlinkTemplate
        The blink's shape.
    tau_s : float
        Time constant of the AC coupling [s] (inf: DC).
    start : int
        First sample to change (a live detector's newly appended samples).
    """
    lo = max(start, peak - round(BEFORE_S * fs_hz), 0)
    w = blink_wave(template, (np.arange(lo, hv.shape[1]) - peak) / fs_hz, tau_s)
    hv[1, lo:] -= amplitudes[0] * w
    hv[0, lo:] -= amplitudes[1] * w


def fit_blink(hv: Array, fs_hz: float, peak: int, template: BlinkTemplate,
              tau_s: float) -> tuple[float, float, float | None]:
    """Fit the blink at ``peak`` (with a saccade under it if that fits better).

    Parameters
    ----------
    hv : ndarray, shape (2, n)
        Horizontal and vertical EOG [uV].
    fs_hz : float
        Sampling rate [Hz].
    peak : int
        Sample of the blink's peak.
    template : BlinkTemplate
        The blink's shape.
    tau_s : float
        Time constant of the AC coupling [s] (inf: DC).

    Returns
    -------
    tuple of (float, float, float or None)
        The blink's amplitude on V and on H [uV per template unit], and the fitted saccade's
        position in the window (None: no saccade fits better than the blink alone).
    """
    lo = max(0, peak - round(0.3 * fs_hz))
    hi = min(hv.shape[1], peak + round(AFTER_S * fs_hz))
    t = (np.arange(lo, hi) - peak) / fs_hz
    blink = template.at(t)
    v, h = hv[1, lo:hi], hv[0, lo:hi]
    ones = np.ones_like(t)
    best = _fit(np.column_stack([ones, blink]), v, h, None)
    for s in np.arange(-0.25, 0.3, 0.02):
        step = _step(t, float(s), tau_s)
        cand = _fit(np.column_stack([ones, blink, step]), v, h, step)
        if cand[0] < best[0]:
            best = cand
    _, a_v, a_h, s_best = best
    return a_v, a_h, s_best


def _fit(x: Array, v: Array, h: Array, step: Array | None
         ) -> tuple[float, float, float, float | None]:
    """BIC of the joint fit, the blink amplitudes on V and H, and the step's time marker."""
    n = v.size
    cv, *_ = np.linalg.lstsq(x, v, rcond=None)
    ch, *_ = np.linalg.lstsq(x, h, rcond=None)
    rss = float(np.sum((v - x @ cv) ** 2) + np.sum((h - x @ ch) ** 2))
    k = 2 * x.shape[1]
    bic = 2 * n * math.log(max(rss, 1e-12) / (2 * n)) + k * math.log(2 * n)
    marker = None if step is None else float(np.argmax(step > 0))
    return bic, float(cv[1]), float(ch[1]), marker
