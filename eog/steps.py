"""Steps of the recording against eye movements: a likelihood ratio on the excursion's edge.

An epoch seam of a baseline-corrected set or an electrode pop moves the trace from one level to
another between two samples; an eye cannot: a saccade takes 20 ms and more (main sequence:
2.2 ms/deg + 21 ms, faster users about 1.4 x), a blink 25 ms and more. Both pass through the
detector's own filter, so the question is asked of the filtered trace, projected on the
edge's own direction: does the filter's response to an ideal step explain the edge better than
its response to any transition of :data:`MIN_SACCADE_S` or longer? The answer is an F-like
statistic, the drop of the residual sum of squares from the best transition to the step over
the step's residual variance, so that noise (which makes every edge look steep sample by sample)
does not make a saccade a step. The threshold :data:`STEP_F` (10; 20 until 2026-12-23) was set
on the dev population: at 20 the seams that passed it gave most of the false commands of
baseline-corrected epochs end to end (1.13/min median); at 10 0.69/min, with the continuous
recordings' correct and false figures unchanged (``docs/results/eog_population.md``). On the
filter's own responses in white noise (``tests/eog/test_steps.py``) a step of a short look's
size in 8 uV noise is found 0.78 -> 1.00 of the time at 250 and 500 Hz (0.55 and 1.00 at 20);
saccades of 20-50 ms are taken for steps 0-2.5 % of the time (0-0.8 % at 20): a saccade taken
for a step is a missed command, and live recordings have no seams.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import signal

__all__ = ["MIN_SACCADE_S", "STEP_F", "StepTest"]

Array = NDArray[np.float64]
MIN_SACCADE_S = 0.015
"""Shortest transition fitted as an eye movement [s]: below any saccade of a command's size
(4 deg and more: 30 ms by the main sequence, about 20 ms for the fastest people) and a blink's
rise, and two samples at 128 Hz, where a step of the recording is one."""
TRANSITIONS_S = (0.0, MIN_SACCADE_S, 0.02, 0.03, 0.045, 0.065)
"""Transition lengths fitted: 0 is the step, the rest the eye's hypotheses [s]."""
STEP_F = 10.0
"""Drop of the residual sum of squares (step against the best eye transition), in units of the
step fit's residual variance, above which an edge is a step of the recording (see above)."""
PRE_S = 0.02
POST_S = 0.08
SHIFT_S = 0.012


class StepTest:
    """Filtered transition templates for one sampling rate and filter; ``f(...)`` per edge.

    Parameters
    ----------
    fs_hz : float
        Sampling rate [Hz].
    sos : ndarray, shape (n_sections, 6)
        The detector's filter (its response to each transition is the template).
    """

    def __init__(self, fs_hz: float, sos: Array) -> None:
        self.fs_hz = fs_hz
        self._pre = round(PRE_S * fs_hz)
        self._n = self._pre + round(POST_S * fs_hz) + 1
        self._shifts = np.arange(-round(SHIFT_S * fs_hz), round(SHIFT_S * fs_hz) + 1)
        lead = round(0.3 * fs_hz)
        rows, steepest = [], []
        for d_s in TRANSITIONS_S:
            u = np.zeros(lead + round(0.6 * fs_hz))
            k = max(1, round(d_s * fs_hz))
            u[lead:lead + k] = np.linspace(0.0, 1.0, k + 1)[1:]
            u[lead + k:] = 1.0
            r = signal.sosfilt(sos, u)
            rows.append(r)
            steepest.append(int(np.argmax(np.diff(r))) + 1)
        self._templates = np.asarray(rows)
        self._steepest = np.asarray(steepest)
        step = self._templates[0] / self._templates[0, -1]
        self.rise_s = float(np.argmax(step >= 0.9) - np.argmax(step >= 0.1)) / fs_hz
        """The filter's own 10-90 % rise time [s]: the edge of any step through it."""
        self.enabled = self.rise_s < MIN_SACCADE_S
        """Whether a step can be told from an eye at all: not when the filter's rise is as
        long as the shortest saccade (a 15 Hz low-pass for stimulated sessions: about 25 ms)."""

    def f(self, hv: Array, onset: int) -> float:
        """Return the step statistic of the edge that begins near sample ``onset`` of ``hv``.

        The edge's direction is the (H, V) change across it (:data:`SHIFT_S` either side of
        ``onset``), not the excursion's peak: a step followed by a saccade inside one window is
        judged by the step. The edge is the steepest sample of the trace projected on it within
        :data:`SHIFT_S` of ``onset``; every template is aligned on its own steepest sample to
        it, within :data:`SHIFT_S`.

        Parameters
        ----------
        hv : ndarray, shape (2, n)
            The filtered trace (the detector's buffer).
        onset : int
            The excursion's onset sample (where the speed crossed the threshold).

        Returns
        -------
        float
            Drop of the residual sum of squares from the best eye transition to the step, over
            the step fit's residual variance; 0 when the window is not complete or the filter
            cannot tell (``enabled`` false).
        """
        reach = len(self._shifts) // 2
        lo, hi = onset - reach, onset + reach + 1
        if not self.enabled or lo - self._pre - reach < 1 or hi + self._n + reach > hv.shape[1]:
            return 0.0
        direction = hv[:, hi] - hv[:, lo]
        norm = float(np.hypot(*direction))
        if norm == 0:
            return 0.0
        base = lo - self._pre - 1  # only the samples any edge's window can reach
        y_win = (direction / norm) @ hv[:, base:hi + self._n]
        edge = lo + int(np.argmax(np.diff(y_win[lo - 1 - base:hi - base])))
        y = y_win[edge - self._pre - base:edge - self._pre - base + self._n]
        ssr = self._best_ssr(y)
        step, eye = float(ssr[0]), float(ssr[1:].min())
        dof = max(self._n - 3, 1)
        return (eye - step) / max(step / dof, 1e-12)

    def _best_ssr(self, y: Array) -> Array:
        """Smallest residual sum of squares of ``a + b * template`` over the shifts, per row."""
        starts = self._steepest[:, None] - self._pre + self._shifts[None, :]
        idx = starts[:, :, None] + np.arange(self._n)[None, None, :]
        tpl = np.take_along_axis(self._templates[:, None, :].repeat(len(self._shifts), 1),
                                 idx, axis=2)  # (n_transitions, n_shifts, n)
        tc = tpl - tpl.mean(axis=2, keepdims=True)
        yc = y - y.mean()
        num = np.einsum("tsn,n->ts", tc, yc)
        den = np.einsum("tsn,tsn->ts", tc, tc)
        ssr = float(yc @ yc) - num**2 / np.maximum(den, 1e-300)
        return np.asarray(ssr.min(axis=1))
