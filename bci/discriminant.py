"""The ``discriminant`` pipeline: a linear discriminant over log band powers at several lags.

One band and a threshold see one rhythm at one moment. A foot-imagery trial shows more: the
sustained ERS during imagery and the rebound after it, each in its own sub-band per user,
and no broadband rise (EMG). Here the log of the 1 s band power of :data:`BANDS_HZ` (mu to
low gamma, 4-7 Hz wide) is read at the lags :data:`LAGS_S` (now and 1, 2 and 3 s before),
and a shrinkage LDA (Ledoit-Wolf) learns, on the user's calibration, which combination
separates the late part of the trials (from onset + 2 s to the end of the hit window) from
rest (hand trials included); the ERD during imagery and the contrast of now against a few
seconds before help it. Its output, scaled to the rest's median and standard
deviation, is the score ``z``; the switch thresholds ``exp(z)`` (dimensionless, positive, so
that the threshold and dwell search of :mod:`bci.selection` runs on it unchanged).

*An ERS switch.* The product is a beta-ERS switch (the seed's): a user whose only change is an
ERD (mu or beta power falling during imagery) must not be called usable on it, as a fall of
power also comes from eyes, attention or drowsiness. So the calibrator calls a discriminant
usable only when the same discriminant with each weight's sign fixed (``ers_only``,
:func:`signed_lda`: power in 8-36 Hz may only raise the score, 38-45 Hz only lower it) also
detects the held-out trials above chance in cross-validation (``ers_alpha``, 0.05); the free
one, better on responders, is the one that runs and passed the usable rule.

The threshold is chosen on *out-of-fold* scores (each block of trials scored by a
discriminant fitted on the others), so it is set on scores the discriminant did not see,
as on new data; the final discriminant is fitted on the whole calibration. Inside the
calibrator's cross-validation all of this is repeated per fold (nested).

Online (:class:`StreamingDiscriminant`) and in selection (:class:`DiscriminantBase`) the
score is the same number at the same sample: the same band powers (one notch pass, the
filters restarted at every gap), the lags read inside the run since the last restart (before
it, the run's first sample stands in), and the switch held for :func:`settle_s` after a
restart, until every lag reads the run's own signal.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bci.metrics import Event, Metrics
from bci.selection import (
    BandTrace,
    Choice,
    Span,
    blocked_cv,
    blocks,
    choose,
    decimation_step,
    detections,
    in_spans,
)
from bci.streaming import (
    BANDS_HZ,
    LAGS_S,
    POWER_FLOOR_UV2,
    Z_CLIP,
    Discriminant,
    longest_lag_s,
    settle_s,
)

__all__ = ["BANDS_HZ", "LAGS_S", "MIN_SAMPLES", "REST_MARGIN_S", "TARGET_S", "Discriminant",
           "DiscriminantBase", "DiscriminantChoice", "cross_validate", "free_lda", "select",
           "signed_lda"]

TARGET_S = (2.0, 3.0)
"""Target samples: from onset + 2 s to onset + duration + 3 s (the hit window's end) [s]."""
REST_MARGIN_S = (1.0, 5.0)
"""Rest samples: outside [onset - 1 s, onset + duration + 5 s] [s]."""
MIN_SAMPLES = 20
"""Fewer target or rest samples: no discriminant can be fitted."""
EMG_FROM_HZ = 37.0
"""Bands from here up count only against a detection (EMG is broadband) [Hz]; the others
only for it: the score rises with power (an ERS switch, as the seed's), never with a fall."""
EMG_GATE_SIGMAS = 4.0
"""The switch is held while the log of 38-45 Hz power is this many robust standard
deviations above its calibration median (and :data:`LAGS_S`' longest lag after): EMG raises
it 5-30x, the 1 s power of EEG there varies by about e^(+/-0.4)."""
FIT_RATE_HZ = 10.0
"""Rate of the samples the discriminant is fitted on [Hz]: the features are 1 s averages,
so 10 samples a second carry what 50 do, at a fifth of the cost of the fit."""

Array = NDArray[np.float64]
Band = tuple[float, float]

@dataclass(frozen=True)
class DiscriminantChoice:
    """A discriminant with the threshold and dwell chosen on its out-of-fold scores."""

    model: Discriminant
    choice: Choice


class DiscriminantBase:
    """The features of one calibration signal at the selection's sample times.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Sample times of the selection trace [s] (decimated).
    features : ndarray, shape (n, lags * bands)
        Log band powers at the lags, lag-major.
    usable : ndarray of bool, shape (n,)
        Valid, not held (:func:`settle_s` after every restart).
    template : BandTrace
        A trace of the same samples whose fields the score's trace takes over.
    bands_hz, lags_s : tuple
        What the feature columns are.
    """

    def __init__(self, t_s: Array, features: Array, usable: NDArray[np.bool_],
                 template: BandTrace, bands_hz: tuple[Band, ...],
                 lags_s: tuple[float, ...], emg_power: Array | None = None) -> None:
        self.t_s, self.features, self.usable = t_s, features, usable
        self.template, self.bands_hz, self.lags_s = template, bands_hz, lags_s
        self.emg_band_hz = next((b for b in bands_hz if b[0] >= EMG_FROM_HZ), None)
        self.emg_power = emg_power if emg_power is not None else np.full(t_s.size, np.nan)
        ok = usable & np.isfinite(self.emg_power) & (self.emg_power > 0)
        self.emg_gate = (emg_gate(self.emg_power[ok])
                         if self.emg_band_hz is not None and ok.sum() > 1 else None)

    @classmethod
    def from_powers(cls, powers: Sequence[Array], t_s: Array, runs: Sequence[tuple[int, int]],
                    usable: NDArray[np.bool_], index: NDArray[np.int64], template: BandTrace,
                    fs_hz: float, bands_hz: tuple[Band, ...], lags_s: tuple[float, ...],
                    base_settle_s: float) -> DiscriminantBase:
        """Build the features from full-rate band powers, read at the samples ``index``.

        Parameters
        ----------
        powers : sequence of ndarray
            Full-rate band power [uV^2] of each band (NaN outside the valid runs).
        t_s : ndarray
            Full-rate sample times [s].
        runs : sequence of (int, int)
            The [start, stop) sample ranges the detector filters (restarts at each start).
        usable : ndarray of bool
            Full-rate validity (the detector's, with its own settle hold).
        index : ndarray of int
            The full-rate samples the selection trace holds.
        template : BandTrace
            A decimated trace at ``index`` (its times and fields are taken over).
        fs_hz : float
            Sampling rate [Hz].
        bands_hz, lags_s : tuple
            Feature bands [Hz] and lags [s].
        base_settle_s : float
            The detector's settle time after a restart [s].

        Returns
        -------
        DiscriminantBase
        """
        start = np.full(t_s.size, -1, dtype=np.int64)
        for a, b in runs:
            start[a:b] = a
        st = start[index]
        logp = np.log(np.maximum(np.column_stack(powers), POWER_FLOOR_UV2))
        cols = [logp[np.maximum(index - round(lag * fs_hz), np.maximum(st, 0))]
                for lag in lags_s]
        hold = settle_s(lags_s, base_settle_s)
        first_t = np.where(st >= 0, t_s[np.maximum(st, 0)], np.inf)
        ok = usable[index] & (st >= 0) & (t_s[index] >= first_t + hold)
        emg = [p for b, p in zip(bands_hz, powers, strict=True) if b[0] >= EMG_FROM_HZ]
        return cls(t_s[index], np.hstack(cols), ok, template, bands_hz, lags_s,
                   emg[0][index] if emg else None)

    def trace(self, model: Discriminant) -> BandTrace:
        """Return the trace the switch thresholds: ``exp(z)`` of ``model`` at each sample.

        Parameters
        ----------
        model : Discriminant
            A fitted discriminant over these features.

        Returns
        -------
        BandTrace
            ``exp(z)`` [1] as its power, the EMG band's power as its reference, the gate.
        """
        return self._trace(self.features @ np.asarray(model.weights) + model.bias)

    def _trace(self, z: Array) -> BandTrace:
        power = np.exp(np.clip(z, -Z_CLIP, Z_CLIP))
        ok = self.usable
        med = float(np.median(power[ok])) if ok.any() else float("nan")
        gated = self.emg_gate is not None
        return replace(self.template, band_hz=self.bands_hz[0], t_s=self.t_s, power=power,
                       usable=ok, band_median=med,
                       reference_band_hz=self.emg_band_hz if gated else None,
                       reference_power=self.emg_power,
                       reference_q995=self.emg_gate if self.emg_gate is not None
                       else float("nan"),
                       fixed_gate=self.emg_gate, gate_hold_s=longest_lag_s(self.lags_s))

    def fit(self, events: Sequence[Event], spans: Sequence[Span], *, ers_only: bool = False
            ) -> Discriminant | None:
        """Fit the discriminant on ``spans`` (None: too few target or rest samples).

        Parameters
        ----------
        events : sequence of Event
            The foot-imagery trials.
        spans : sequence of tuple
            The (start, stop) [s] parts to fit on.
        ers_only : bool
            Each weight's sign fixed (:meth:`ers_signs`): the score rises only with power in
            8-36 Hz and falls only with 38-45 Hz; else the signs are free (38-45 Hz still
            only against, :func:`free_lda`).

        Returns
        -------
        Discriminant or None
            Weights and bias scaled so that rest has median 0 and SD 1.
        """
        inside = in_spans(self.t_s, spans) & self.usable
        target = inside & in_spans(self.t_s, [(e.onset_s + TARGET_S[0],
                                               e.onset_s + e.duration_s + TARGET_S[1])
                                              for e in events])
        rest = inside & ~in_spans(self.t_s, [(e.onset_s - REST_MARGIN_S[0],
                                              e.onset_s + e.duration_s + REST_MARGIN_S[1])
                                             for e in events])
        thin = np.zeros(self.t_s.size, dtype=bool)
        thin[::decimation_step(self.t_s, FIT_RATE_HZ)] = True
        fit_target, fit_rest = target & thin, rest & thin
        if fit_target.sum() < MIN_SAMPLES or fit_rest.sum() < MIN_SAMPLES:
            return None
        x1, x0 = self.features[fit_target], self.features[fit_rest]
        w = (signed_lda(x1, x0, self.ers_signs()) if ers_only else
             free_lda(x1, x0, self.ers_signs() < 0))
        s = self.features[rest] @ w  # scaled on all rest samples
        sd = float(np.std(s))
        if not np.isfinite(sd) or sd <= 0:
            return None
        return Discriminant(self.bands_hz, self.lags_s, tuple(float(v) for v in w / sd),
                            -float(np.median(s)) / sd)


    def ers_signs(self) -> Array:
        """Sign each weight may take: +1 (an ERS band), -1 (the EMG band), per column."""
        per_band = np.array([-1.0 if lo >= EMG_FROM_HZ else 1.0 for lo, _ in self.bands_hz])
        return np.tile(per_band, len(self.lags_s))


def free_lda(target: Array, rest: Array, not_positive: NDArray[np.bool_]) -> Array:
    """Shrinkage LDA direction (scikit-learn's, ``solver="lsqr"``, Ledoit-Wolf shrinkage).

    Weights of the ``not_positive`` columns (the EMG band) may only count against a
    detection: a column whose weight comes out positive is left out and the rest refitted
    (until none is), as a calibration without EMG would otherwise learn that 38-45 Hz power
    means imagery (the ERS leaks there) and EMG bursts would fire the switch.

    Parameters
    ----------
    target, rest : ndarray, shape (n, d)
        Feature rows of the two classes.
    not_positive : ndarray of bool, shape (d,)
        Columns whose weight must be <= 0.

    Returns
    -------
    ndarray, shape (d,)
        The direction (in the features' own units; 0 for the columns left out).
    """
    keep = np.ones(target.shape[1], dtype=bool)
    w = np.zeros(target.shape[1])
    while keep.any():
        w[:] = 0.0
        w[keep] = lsqr_lda_direction(target[:, keep], rest[:, keep])
        wrong = not_positive & (w > 0)
        if not wrong.any():
            break
        keep &= ~wrong
    return w


def lsqr_lda_direction(target: Array, rest: Array) -> Array:
    """Two-class ``LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto").coef_[0]``.

    scikit-learn's arithmetic step by step (class means, each class standardised and shrunk
    by :func:`ledoit_wolf_cov`, the prior-weighted sum, ``lstsq``), without the estimator's
    per-call validation, which costs more than the fit on a calibration's few thousand rows
    (a test holds the two equal to 1e-9).

    Parameters
    ----------
    target, rest : ndarray, shape (n, d)
        Feature rows of the two classes (the target is scikit-learn's class 1).

    Returns
    -------
    ndarray, shape (d,)
        The direction (in the features' own units).
    """
    from scipy.linalg import lstsq

    n = target.shape[0] + rest.shape[0]
    means = np.zeros((2, target.shape[1]))
    cov = np.zeros((target.shape[1], target.shape[1]))
    for k, x in enumerate((rest, target)):  # classes in sorted order: 0 = rest, 1 = target
        np.add.at(means, np.full(x.shape[0], k), x)  # row by row, as scikit-learn sums
        means[k] /= x.shape[0]
        cov += x.shape[0] / float(n) * ledoit_wolf_cov(x)
    coef = lstsq(cov, means.T)[0].T
    return np.asarray(coef[1, :] - coef[0, :])


def ledoit_wolf_cov(x: Array) -> Array:
    """Covariance of ``x`` as scikit-learn's LDA shrinks it (``_cov(x, "auto")``).

    The columns standardised (population SD, 1 where it is 0), the Ledoit-Wolf shrunk
    covariance of the result (:func:`sklearn.covariance.ledoit_wolf`), scaled back.

    Parameters
    ----------
    x : ndarray, shape (n, d)
        Rows of one class.

    Returns
    -------
    ndarray, shape (d, d)
        The shrunk covariance (in the features' units squared).
    """
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale[scale <= 10 * np.finfo(np.float64).eps * np.maximum(np.abs(mean), 1.0)] = 1.0
    xs = (x - mean) / scale
    n, d = xs.shape
    xc = xs - xs.mean(0)
    if d == 1:
        return scale[:, None] * np.atleast_2d((xc ** 2).mean()) * scale[None, :]
    x2 = xc ** 2
    trace_terms = np.sum(x2, axis=0) / n
    mu = np.sum(trace_terms) / d
    beta_ = float(np.sum(np.dot(x2.T, x2)))
    delta_ = float(np.sum(np.dot(xc.T, xc) ** 2)) / n ** 2
    beta = 1.0 / (d * n) * (beta_ / n - delta_)
    delta = (delta_ - 2.0 * mu * trace_terms.sum() + d * mu ** 2) / d
    beta = min(beta, delta)
    shrinkage = 0 if beta == 0 else beta / delta
    emp = np.dot(xc.T, xc) / n
    mu_emp = np.sum(np.trace(emp)) / d
    shrunk = (1.0 - shrinkage) * emp
    shrunk.flat[:: d + 1] += shrinkage * mu_emp
    return scale[:, None] * shrunk * scale[None, :]


def signed_lda(target: Array, rest: Array, signs: Array) -> Array:
    """Shrinkage LDA direction with each weight's sign fixed (zero allowed).

    The two-class LDA direction minimises ``w' S w - 2 w' (m1 - m0)`` for the within-class
    covariance ``S`` (here shrunk as Ledoit and Wolf, :func:`sklearn.covariance.
    ledoit_wolf_shrinkage`, on standardised features); with the signs bounded this is a
    bounded least-squares problem (``S = L L'``: ``|| L' w - L^-1 (m1 - m0) ||^2``), solved by
    :func:`scipy.optimize.lsq_linear`.

    Parameters
    ----------
    target, rest : ndarray, shape (n, d)
        Feature rows of the two classes.
    signs : ndarray, shape (d,)
        +1: the weight is >= 0; -1: <= 0; 0: free.

    Returns
    -------
    ndarray, shape (d,)
        The direction (in the features' own units).
    """
    from scipy.linalg import cholesky, solve_triangular
    from scipy.optimize import lsq_linear
    from sklearn.covariance import ledoit_wolf_shrinkage

    delta = target.mean(axis=0) - rest.mean(axis=0)
    within = np.vstack((target - target.mean(axis=0), rest - rest.mean(axis=0)))
    scale = within.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    ws, ds = within / scale, delta / scale
    alpha = float(ledoit_wolf_shrinkage(ws, assume_centered=True))
    emp = (ws.T @ ws) / ws.shape[0]
    mu = float(np.trace(emp)) / emp.shape[0]
    low = cholesky((1 - alpha) * emp + alpha * mu * np.eye(emp.shape[0]), lower=True)
    lo = np.where(signs > 0, 0.0, -np.inf)
    hi = np.where(signs < 0, 0.0, np.inf)
    res = lsq_linear(low.T, solve_triangular(low, ds, lower=True), bounds=(lo, hi))
    return np.asarray(res.x) / scale


def emg_gate(power: Array) -> float:
    """Return the EMG gate [uV^2]: median * exp(EMG_GATE_SIGMAS * 1.4826 * MAD) of log power.

    Median and MAD are robust: the bursts a calibration holds do not raise the gate (as a
    quantile would), so smaller bursts still trip it.

    Parameters
    ----------
    power : ndarray
        38-45 Hz power of the calibration's usable samples [uV^2], positive.

    Returns
    -------
    float
        The gate [uV^2].
    """
    logp = np.log(power)
    med = float(np.median(logp))
    mad = float(np.median(np.abs(logp - med)))
    return float(np.exp(med + EMG_GATE_SIGMAS * 1.4826 * mad))


def _events_in(events: Sequence[Event], spans: Sequence[Span]) -> list[Event]:
    return [e for e in events if any(a <= e.onset_s < b for a, b in spans)]


def select(base: DiscriminantBase, events: Sequence[Event], spans: Sequence[Span], *,
           folds: int, ers_only: bool = False, **choose_kw: Any) -> DiscriminantChoice | None:
    """Fit on ``spans``; choose threshold and dwell on out-of-fold scores (see module doc).

    Parameters
    ----------
    base : DiscriminantBase
        The calibration's features.
    events : sequence of Event
        The foot-imagery trials.
    spans : sequence of tuple
        The (start, stop) [s] parts to use.
    folds : int
        Blocks of trials for the out-of-fold scores (at most the trials in ``spans``).
    ers_only : bool
        Fit with the signs fixed (:meth:`DiscriminantBase.fit`).
    **choose_kw
        :func:`bci.selection.choose` settings (dwell grid, refractory, FP target...).

    Returns
    -------
    DiscriminantChoice or None
        None when no discriminant can be fitted (too little data).
    """
    mine = _events_in(events, spans)
    k = min(folds, len(mine))
    if k < 2:
        return None
    z = np.full(base.t_s.size, -Z_CLIP)
    for i, part in enumerate(parts := blocks(mine, spans, k)):
        model = base.fit(mine, [s for j, p in enumerate(parts) if j != i for s in p],
                         ers_only=ers_only)
        if model is not None:
            mask = in_spans(base.t_s, part)
            z[mask] = (base.features[mask] @ np.asarray(model.weights)) + model.bias
    final = base.fit(mine, spans, ers_only=ers_only)
    if final is None:
        return None
    return DiscriminantChoice(final, choose([base._trace(z)], mine, spans, **choose_kw))


def cross_validate(base: DiscriminantBase, events: Sequence[Event], spans: Sequence[Span], *,
                   folds: int, refractory_s: float, ers_only: bool = False,
                   **choose_kw: Any) -> tuple[Metrics, list[float]]:
    """Blocked cross-validation of :func:`select` (the fit and the out-of-fold choice nested).

    Parameters
    ----------
    base : DiscriminantBase
        The calibration's features.
    events : sequence of Event
        The foot-imagery trials.
    spans : sequence of tuple
        The (start, stop) [s] parts to use.
    folds : int
        Contiguous blocks held out in turn (and inside each, the out-of-fold blocks).
    refractory_s : float
        Refractory period after a detection [s].
    ers_only : bool
        Fit with the signs fixed (:meth:`DiscriminantBase.fit`).
    **choose_kw
        The other :func:`bci.selection.choose` settings.

    Returns
    -------
    tuple
        The pooled held-out Metrics and the held-out detection times [s].
    """
    def fit_and_detect(train: list[Span], test: list[Span]) -> list[float]:
        sel = select(base, events, train, folds=folds, refractory_s=refractory_s,
                     ers_only=ers_only, **choose_kw)
        if sel is None:
            return []
        return detections(base.trace(sel.model), sel.choice.threshold, sel.choice.dwell_s,
                          refractory_s, test)

    return blocked_cv(events, spans, folds, fit_and_detect)
