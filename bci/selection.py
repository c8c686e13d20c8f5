"""Model selection for the brain switch: band, threshold and dwell from calibration data.

Everything is scored with :func:`bci.metrics.score` on detections of the very pipeline that
runs online (:class:`bci.online.BrainSwitchDetector`), so the calibrated false-positive rate
is the one the evaluation measures. Cross-validation splits the recording into contiguous
blocks of events and repeats the whole selection (band included) on the other blocks.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from bci.dsp import reference_band
from bci.metrics import Event, Metrics, score
from bci.online import BrainSwitchDetector, StreamingBandPower, SwitchParams, _runs
from bci.switch import hold_after
from bci.switch_grid import grid_events
from bci.threads import parallel_map

__all__ = ["BandTrace", "Choice", "Span", "SpanScorer", "blocked_cv", "candidate_bands", "choose",
           "cross_validate", "decimation_step", "score_spans", "trace", "traces",
           "valid_runs"]

Array = NDArray[np.float64]
Span = tuple[float, float]


@dataclass(frozen=True)
class BandTrace:
    """Band and reference power of one candidate band over the whole calibration signal."""

    band_hz: tuple[float, float]
    t_s: Array
    power: Array
    usable: NDArray[np.bool_]
    reference_band_hz: tuple[float, float] | None
    reference_power: Array
    band_median: float
    reference_median: float
    reference_q995: float
    fixed_gate: float | None = None
    """A gate that does not move with the threshold [uV^2] (the ``discriminant``'s)."""
    gate_hold_s: float = 0.0
    """The gate holds this long after the reference power was last above it [s]."""

    def gated(self, threshold: float) -> NDArray[np.bool_]:
        """Return the samples the EMG gate holds at ``threshold`` (the whole trace, as online).

        Parameters
        ----------
        threshold : float
            The switch threshold (the band pipelines' gate moves with it).

        Returns
        -------
        ndarray of bool
            Held samples, ``gate_hold_s`` after each one above the gate included.
        """
        mask = self.reference_power > self.gate_for(threshold)
        return hold_after(self.t_s, mask, self.gate_hold_s)

    def gate_for(self, threshold: float) -> float:
        """EMG gate for a given threshold [uV^2]; ``inf`` without a reference band.

        EMG is broadband: per Hz it raises the band and the reference band alike, while an
        ERS raises only the band. The gate trips once the reference power has risen by half
        of the excess the band needs to reach the threshold (scaled by the bandwidths), and
        never below the 99.5th percentile of the reference power at rest.

        Parameters
        ----------
        threshold : float
            The switch threshold [uV^2].

        Returns
        -------
        float
            The reference-band power above which the switch is held [uV^2].
        """
        if self.reference_band_hz is None:
            return float("inf")
        if self.fixed_gate is not None:
            return self.fixed_gate
        if not np.isfinite(self.reference_median):
            return float("inf")
        ratio = ((self.reference_band_hz[1] - self.reference_band_hz[0])
                 / (self.band_hz[1] - self.band_hz[0]))
        excess = max(threshold - self.band_median, 0.0)
        return max(self.reference_q995, self.reference_median + 0.5 * excess * ratio)

    def without_gate(self) -> BandTrace:
        """Return the same trace with no EMG gate (the seed's plain switch)."""
        return replace(self, reference_band_hz=None)

    def decimated(self, rate_hz: float) -> BandTrace:
        """Every k-th sample, about ``rate_hz`` [Hz] (the medians stay those of all samples).

        The power is a 1 s moving average, smooth at a few hertz: selection on a 50 Hz trace
        finds the same thresholds and dwells (to 20 ms) at a fraction of the cost.

        Parameters
        ----------
        rate_hz : float
            Wanted sample rate of the trace [Hz].

        Returns
        -------
        BandTrace
            The decimated trace.
        """
        step = decimation_step(self.t_s, rate_hz)
        if step == 1:
            return self
        return replace(self, t_s=self.t_s[::step], power=self.power[::step],
                       usable=self.usable[::step], reference_power=self.reference_power[::step])


def decimation_step(t_s: Array, rate_hz: float) -> int:
    """Return every how many samples of ``t_s`` a trace at about ``rate_hz`` takes one.

    Parameters
    ----------
    t_s : ndarray
        Sample times [s], evenly spaced.
    rate_hz : float
        Wanted rate [Hz].

    Returns
    -------
    int
        The step (1: keep every sample).
    """
    if t_s.size < 2:
        return 1
    return max(1, round(1.0 / (float(t_s[1] - t_s[0]) * rate_hz)))


@dataclass(frozen=True)
class Choice:
    """A selected configuration and its score on the data it was chosen on."""

    band_hz: tuple[float, float]
    threshold: float
    dwell_s: float
    auc: float
    metrics: Metrics
    fp_per_min_hat: float = 0.0
    extrapolated: bool = False
    """Whether ``fp_per_min_hat`` comes from the log-linear fit (not only the count)."""


def candidate_bands(lo_hz: float, hi_hz: float, widths_hz: Sequence[float], step_hz: float,
                    fs_hz: float) -> list[tuple[float, float]]:
    """Return the sub-bands of [lo, hi] of the given widths, on a ``step_hz`` grid.

    Parameters
    ----------
    lo_hz : float
        Lowest edge [Hz].
    hi_hz : float
        Highest edge [Hz].
    widths_hz : sequence of float
        Band widths to try [Hz].
    step_hz : float
        Grid step of the lower edges [Hz].
    fs_hz : float
        Sampling rate [Hz].

    Returns
    -------
    list of tuple
        (low, high) bands [Hz] below 0.45 fs.
    """
    top = min(hi_hz, 0.4 * fs_hz)
    bands = []
    for w in widths_hz:
        for a in np.arange(lo_hz, top - w + 1e-9, step_hz):
            bands.append((round(float(a), 3), round(float(a + w), 3)))
    return bands


def trace(x: Array, fs_hz: float, band_hz: tuple[float, float], *, average_s: float,
          mains_hz: tuple[float, ...], t0_s: float = 0.0) -> BandTrace:
    """Run the online pipeline over ``x`` once (no threshold, no gate) to get both powers.

    Parameters
    ----------
    x : ndarray
        The derivation [uV].
    fs_hz : float
        Sampling rate [Hz].
    band_hz : tuple of float
        The band (low, high) [Hz].
    average_s : float
        Moving-average window [s].
    mains_hz : tuple of float
        Mains frequencies to notch [Hz].
    t0_s : float
        Time of the first sample [s].

    Returns
    -------
    BandTrace
        Times [s], band and reference power [uV^2] and the validity of each sample.
    """
    ref_band = reference_band(fs_hz, band_hz)
    det = BrainSwitchDetector(SwitchParams(fs_hz, band_hz, 1.0, 1.0, 1.0, ref_band, np.inf,
                                           average_s, mains_hz))
    out = det.update(x, t0_s)
    return _band_trace(band_hz, out.t_s, out.power, out.valid, ref_band, out.reference_power)


class _NotchTap:
    """Stands in for a detector's notch filter and keeps every segment it filtered."""

    def __init__(self, inner: Callable[[Array], Array]) -> None:
        self.inner = inner
        self.segments: list[Array] = []

    def __call__(self, x: Array) -> Array:
        y = self.inner(x)
        self.segments.append(y)
        return y

    def reset(self) -> None:
        self.inner.reset()  # type: ignore[attr-defined]


def traces(x: Array, fs_hz: float, bands: Sequence[tuple[float, float]], *, average_s: float,
           mains_hz: tuple[float, ...], t0_s: float = 0.0) -> list[BandTrace]:
    """:func:`trace` for many bands at once, with the same numbers.

    The detector's notch, validity and settle hold do not depend on the band: one detector
    runs over the signal (the first band), its notched segments are kept, and every other
    band (and each distinct reference band) runs its band-pass and average over those
    segments, restarted where the detector restarts its filters (each valid run).

    Parameters
    ----------
    x : ndarray
        The derivation [uV].
    fs_hz : float
        Sampling rate [Hz].
    bands : sequence of tuple
        The bands (low, high) [Hz].
    average_s : float
        Moving-average window [s].
    mains_hz : tuple of float
        Mains frequencies to notch [Hz].
    t0_s : float
        Time of the first sample [s].

    Returns
    -------
    list of BandTrace
        One per band, in order.
    """
    if not bands:
        return []
    ref0 = reference_band(fs_hz, bands[0])
    det = BrainSwitchDetector(SwitchParams(fs_hz, bands[0], 1.0, 1.0, 1.0, ref0, np.inf,
                                           average_s, mains_hz))
    tap = _NotchTap(det._notch)
    det._notch = tap  # type: ignore[assignment]
    out = det.update(x, t0_s)
    runs = [(a, b) for a, b in valid_runs(x, det.params) if b > a]
    cache: dict[tuple[float, float], Array] = {bands[0]: out.power}
    if ref0 is not None:
        cache[ref0] = out.reference_power

    def power_of(band: tuple[float, float]) -> Array:
        bp = StreamingBandPower(fs_hz, band, average_s=average_s, mains_hz=())
        if [(0, x.size)] == runs:  # one valid run: the power is the whole output
            return bp.update(tap.segments[0])
        got = np.full(x.size, np.nan)
        for (a, b), y in zip(runs, tap.segments, strict=True):
            bp.reset()
            got[a:b] = bp.update(y)
        return got

    refs = {band: reference_band(fs_hz, band) for band in bands}
    ref_bands = [b for b in dict.fromkeys(refs.values()) if b is not None]
    needed = [b for b in dict.fromkeys([*bands, *ref_bands]) if b not in cache]
    cache.update(zip(needed, parallel_map(power_of, needed), strict=True))  # bands side by side
    ok = out.valid
    every = list(dict.fromkeys([*bands, *ref_bands]))
    median = dict(zip(every, parallel_map(lambda b: _valid_quantile(cache[b], ok, 0.5), every),
                      strict=True))
    q995 = dict(zip(ref_bands, parallel_map(lambda b: _valid_quantile(cache[b], ok, 0.995),
                                            ref_bands), strict=True))
    nan, no = np.full(x.size, np.nan), float("nan")
    return [BandTrace(band, out.t_s, cache[band], ok, refs[band],
                      cache[ref] if (ref := refs[band]) else nan, median[band],
                      median[ref] if ref else no, q995[ref] if ref else no) for band in bands]


def _valid_quantile(power: Array, ok: NDArray[np.bool_], q: float) -> float:
    """Return the quantile ``q`` of the valid samples (NaN when none is valid)."""
    if not ok.any():
        return float("nan")
    if q == 0.5:
        return float(np.median(power[ok], overwrite_input=True))
    return float(np.quantile(power[ok], q, overwrite_input=True))


def valid_runs(x: Array, params: SwitchParams) -> list[tuple[int, int]]:
    """Return the [start, stop) sample runs a fresh detector filters (finite, not flat).

    Parameters
    ----------
    x : ndarray
        The derivation [uV].
    params : SwitchParams
        The detector's settings (its flat-line rule).

    Returns
    -------
    list of (int, int)
        The runs, in order; the filters restart at each start.
    """
    fresh = BrainSwitchDetector(params)
    return _runs(fresh._valid_samples(np.asarray(x, dtype=np.float64)))


def _band_trace(band: tuple[float, float], t_s: Array, power: Array, ok: NDArray[np.bool_],
                ref_band: tuple[float, float] | None, ref: Array) -> BandTrace:
    nan = float("nan")
    return BandTrace(band, t_s, power, ok, ref_band, ref, _valid_quantile(power, ok, 0.5),
                     _valid_quantile(ref, ok, 0.5) if ref_band else nan,
                     _valid_quantile(ref, ok, 0.995) if ref_band else nan)


def in_spans(t_s: Array, spans: Sequence[Span]) -> NDArray[np.bool_]:
    """Mask of the samples inside any of the spans (``t_s`` increasing, as every trace is).

    ``a <= t < b`` for a span (a, b), found by binary search: the same mask as comparing
    every sample with every span, in a fraction of the time.

    Parameters
    ----------
    t_s : ndarray
        Sample times [s], increasing.
    spans : sequence of tuple
        The (start, stop) [s] parts of the recording to use.

    Returns
    -------
    ndarray of bool
        True for the samples inside a span.
    """
    mask = np.zeros(t_s.size, dtype=bool)
    if not len(spans):
        return mask
    lo = np.searchsorted(t_s, [a for a, _ in spans], side="left")
    hi = np.searchsorted(t_s, [b for _, b in spans], side="left")
    for i, j in zip(lo.tolist(), hi.tolist(), strict=True):
        mask[i:j] = True
    return mask


def auc(tr: BandTrace, events: Sequence[Event], spans: Sequence[Span]) -> float:
    """AUC of band power in the events' hit windows against power outside (rest).

    Parameters
    ----------
    tr : BandTrace
        Band power [uV^2] and reference power of one band over the recording.
    events : sequence of Event
        The foot-imagery trials (onset and duration [s]).
    spans : sequence of tuple
        The (start, stop) [s] parts of the recording to use.

    Returns
    -------
    float
        Area under the ROC curve in [0, 1] (0.5: chance).
    """
    return auc_of(tr.power, *auc_masks(tr, events, spans))


def auc_masks(tr: BandTrace, events: Sequence[Event], spans: Sequence[Span]
              ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Return the hit-window and rest samples :func:`auc` compares (usable, in ``spans``).

    They depend on the trace's times and validity only: the same for every band of one
    calibration, so :func:`choose` finds them once.

    Parameters
    ----------
    tr : BandTrace
        A trace (its ``t_s`` and ``usable``).
    events : sequence of Event
        The foot-imagery trials (onset and duration [s]).
    spans : sequence of tuple
        The (start, stop) [s] parts of the recording to use.

    Returns
    -------
    tuple of ndarray of bool
        The target and the rest samples.
    """
    span = in_spans(tr.t_s, spans) & tr.usable
    target = in_spans(tr.t_s, [e.window for e in events])
    rest = ~in_spans(tr.t_s, [(e.onset_s - 1.0, e.window[1] + 1.0) for e in events])
    return span & target, span & rest


def auc_of(power: Array, target: NDArray[np.bool_], rest: NDArray[np.bool_]) -> float:
    """AUC of ``power`` on the ``target`` samples against the ``rest`` samples (:func:`auc`).

    Parameters
    ----------
    power : ndarray
        Band power [uV^2].
    target, rest : ndarray of bool
        The two classes' samples (:func:`auc_masks`).

    Returns
    -------
    float
        Area under the ROC curve in [0, 1] (0.5: chance or an empty class).
    """
    a = power[target]
    b = power[rest]
    if a.size == 0 or b.size == 0:
        return 0.5
    a, b = a[:: max(1, a.size // 3000)], b[:: max(1, b.size // 3000)]
    both = np.concatenate([a, b])
    ranks = np.empty(both.size)
    ranks[np.argsort(both)] = np.arange(1.0, both.size + 1.0)  # argsort of the argsort
    return float((ranks[: a.size].sum() - a.size * (a.size + 1) / 2) / (a.size * b.size))


def detections(tr: BandTrace, threshold: float, dwell_s: float, refractory_s: float,
               spans: Sequence[Span]) -> list[float]:
    """Return the switch's detections in each span (the switch starts idle in every span).

    Parameters
    ----------
    tr : BandTrace
        Band power [uV^2] and reference power of one band over the recording.
    threshold : float
        The switch threshold [uV^2].
    dwell_s : float
        Dwell time [s].
    refractory_s : float
        Refractory period after a detection [s].
    spans : sequence of tuple
        The (start, stop) [s] parts of the recording to use.

    Returns
    -------
    list of float
        Detection times [s].
    """
    return _grid_events(_above_grid(tr, np.array([threshold]), spans), 1, dwell_s,
                        refractory_s)[0]


def _above_grid(tr: BandTrace, thresholds: Array, spans: Sequence[Span]
                ) -> list[tuple[Array, NDArray[np.bool_], list[float]]]:
    """Return, per span, its times and whether each sample is above each threshold.

    Above: usable, over the threshold and not held by the EMG gate at that threshold (the
    gate over the whole trace, as online). The times also as a list (for
    :func:`bci.switch_grid.grid_events`).
    """
    thr = np.asarray(thresholds, dtype=np.float64)
    gated: NDArray[np.bool_] | None = None
    gates = np.array([tr.gate_for(float(v)) for v in thr])
    if np.isfinite(gates).any():
        gated = np.array([tr.gated(float(v)) for v in thr])
    out = []
    for a, b in spans:
        i, j = np.searchsorted(tr.t_s, [a, b])
        above = tr.usable[i:j] & (tr.power[i:j] > thr[:, None])
        if gated is not None:
            above &= ~gated[:, i:j]
        out.append((tr.t_s[i:j], above, tr.t_s[i:j].tolist()))
    return out


def _grid_events(grid: Sequence[tuple[Array, NDArray[np.bool_], list[float]]], n_rows: int,
                 dwell_s: float, refractory_s: float) -> list[list[float]]:
    """Per threshold row, the switch's detections in all spans (idle at each span's start)."""
    rows: list[list[float]] = [[] for _ in range(n_rows)]
    for t, above, times in grid:
        for row, found in zip(rows, grid_events(t, above, dwell_s, refractory_s, times=times),
                              strict=True):
            row.extend(found)
    return rows


def score_spans(found: Sequence[float], events: Sequence[Event], spans: Sequence[Span]
                ) -> Metrics:
    """Pool :func:`score` over several spans (hits, false positives and minutes added).

    Parameters
    ----------
    found : sequence of float
        Detection times [s].
    events : sequence of Event
        The foot-imagery trials (onset and duration [s]).
    spans : sequence of tuple
        The (start, stop) [s] parts of the recording to use.

    Returns
    -------
    Metrics
        Hits, false positives, minutes outside the events, TPR and FP/min.
    """
    hits = fp = n = 0
    minutes = 0.0
    latencies: list[float] = []
    for a, b in spans:
        ev = [e for e in events if a <= e.onset_s < b]
        det = [d for d in found if a <= d < b]
        m = score(det, ev, b - a, a)
        hits, fp, n, minutes = hits + m.hits, fp + m.false_positives, n + m.n_events, \
            minutes + m.minutes_outside
        if m.median_latency_s is not None:
            latencies.extend(_latencies(det, ev))
    return Metrics(hits / n if n else 0.0, fp / max(minutes, 1e-9),
                   float(np.median(latencies)) if latencies else None, hits, n, fp, minutes)


class SpanScorer:
    """:func:`score_spans` for many detection sets against the same events and spans.

    Counts hits and false positives with binary searches when no two hit windows overlap
    (the usual case: trials further apart than their windows), else falls back to
    :func:`score_spans`; the latency is not computed (``None``). Same counts either way.
    """

    def __init__(self, events: Sequence[Event], spans: Sequence[Span]) -> None:
        self.events, self.spans = list(events), sorted(spans)
        rows = sorted((e.window[0], e.window[1], k) for k, (a, b) in enumerate(self.spans)
                      for e in events if a <= e.onset_s < b)
        self.lo = np.array([r[0] for r in rows])
        self.hi = np.array([r[1] for r in rows])
        self.span_of = np.array([r[2] for r in rows], dtype=np.int64)
        self.starts = np.array([a for a, _ in self.spans])
        self.stops = np.array([b for _, b in self.spans])
        self.fast = bool(np.all(self.hi[:-1] < self.lo[1:])) if len(rows) > 1 else True
        self.minutes = float(sum(score([], [e for e in events if a <= e.onset_s < b], b - a,
                                       a).minutes_outside for a, b in self.spans))

    def metrics(self, found: Sequence[float]) -> Metrics:
        """Hits and false positives of ``found`` [s] (latency not computed).

        Parameters
        ----------
        found : sequence of float
            Detection times [s].

        Returns
        -------
        Metrics
            Hits and false positives (latency not computed).
        """
        return self.metrics_many([found])[0]

    def metrics_many(self, found_rows: Sequence[Sequence[float]]) -> list[Metrics]:
        """:meth:`metrics` of each of several detection lists, in one vectorised pass.

        Parameters
        ----------
        found_rows : sequence of sequence of float
            Detection times [s], one list per configuration.

        Returns
        -------
        list of Metrics
            Per row, its hits and false positives (latency not computed).
        """
        if not self.fast:
            return [replace(score_spans(f, self.events, self.spans), median_latency_s=None)
                    for f in found_rows]
        rows = len(found_rows)
        sizes = [len(f) for f in found_rows]
        d = np.fromiter(itertools.chain.from_iterable(found_rows), np.float64, sum(sizes))
        row = np.repeat(np.arange(rows), sizes)
        k = np.searchsorted(self.starts, d, side="right") - 1
        ok = (k >= 0) & (d < self.stops[np.maximum(k, 0)])
        d, k, row = d[ok], k[ok], row[ok]
        n = int(self.lo.size)
        w = np.searchsorted(self.lo, d, side="right") - 1
        wc = np.maximum(w, 0)
        inside = ((w >= 0) & (d <= self.hi[wc]) & (self.span_of[wc] == k) if n
                  else np.zeros(d.size, dtype=bool))
        pairs = np.unique(row[inside] * max(n, 1) + w[inside])
        hits = np.bincount(pairs // max(n, 1), minlength=rows).tolist()
        fps = np.bincount(row[~inside], minlength=rows).tolist()
        minutes = max(self.minutes, 1e-9)
        return [Metrics(h / n if n else 0.0, f / minutes, None, h, n, f, self.minutes)
                for h, f in zip(hits, fps, strict=True)]


def _latencies(det: Sequence[float], events: Sequence[Event]) -> list[float]:
    out = []
    for e in events:
        a, b = e.window
        inside = [d for d in det if a <= d <= b]
        if inside:
            out.append(min(inside) - e.onset_s)
    return out


def choose(traces: Sequence[BandTrace], events: Sequence[Event], spans: Sequence[Span], *,
           dwell_grid_s: Sequence[float], refractory_s: float, target_fp_per_min: float,
           n_top_bands: int = 3, n_thresholds: int = 30, extrapolate_fp: bool = True
           ) -> Choice:
    """Pick band, threshold and dwell on ``spans``: most hits at <= the target FP rate.

    ``extrapolate_fp=False`` trusts a short rest's counts only when it resolves the target
    (the rule of fesgate's first calibrator, kept for the seed's plain baseline).

    Parameters
    ----------
    traces : sequence of BandTrace
        One trace per candidate band.
    events : sequence of Event
        The foot-imagery trials (onset and duration [s]).
    spans : sequence of tuple
        The (start, stop) [s] parts of the recording to use.
    dwell_grid_s : sequence of float
        Dwell times to try [s].
    refractory_s : float
        Refractory period after a detection [s].
    target_fp_per_min : float
        The false-positive rate aimed at [1/min].
    n_top_bands : int
        Bands (by AUC) whose thresholds are searched.
    n_thresholds : int
        Thresholds tried per band.
    extrapolate_fp : bool
        Certify thresholds by the log-linear false-positive fit (see above).

    Returns
    -------
    Choice
        Band [Hz], threshold [uV^2], dwell [s] and the figures on ``spans``.
    """
    found: list[tuple[BandTrace, tuple[NDArray[np.bool_], NDArray[np.bool_]]]] = []

    def masks(tr: BandTrace) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        for seen, got in found:  # the bands of one calibration share times and validity
            if ((seen.t_s is tr.t_s or np.array_equal(seen.t_s, tr.t_s))
                    and (seen.usable is tr.usable or np.array_equal(seen.usable, tr.usable))):
                return got
        found.append((tr, auc_masks(tr, events, spans)))
        return found[-1][1]

    scored = sorted(((auc_of(tr.power, *masks(tr)), k) for k, tr in enumerate(traces)),
                    reverse=True)
    scorer = SpanScorer(events, spans)
    results: list[Choice] = []
    for band_auc, k in scored[:n_top_bands]:
        tr = traces[k]
        rest = tr.usable & in_spans(tr.t_s, spans) & ~in_spans(
            tr.t_s, [(e.onset_s, e.window[1]) for e in events])
        if not rest.any():
            continue
        thresholds = np.quantile(tr.power[rest], np.linspace(0.80, 0.999, n_thresholds))
        grid = _above_grid(tr, thresholds, spans)  # shared by the dwells
        for dwell in dwell_grid_s:
            row = scorer.metrics_many(_grid_events(grid, thresholds.size, dwell,
                                                   refractory_s))
            counts = [m.false_positives for m in row]
            expected = smoothed_false_positives(thresholds, counts)
            fitted = bool(np.any(expected != np.asarray(counts, dtype=np.float64)))
            for thr, m, fp_hat in zip(thresholds, row, expected, strict=True):
                rate = fp_hat / max(m.minutes_outside, 1e-9)
                results.append(Choice(tr.band_hz, float(thr), dwell, band_auc, m, rate,
                                      fitted))
    if not results:
        tr = traces[scored[0][1]]
        peak = float(np.nanmax(tr.power)) if np.isfinite(np.nanmax(tr.power)) else 1e11
        return Choice(tr.band_hz, peak * 10, dwell_grid_s[-1], scored[0][0],
                      score_spans([], events, spans), 0.0)
    return _pick(results, target_fp_per_min, extrapolate_fp)


def smoothed_false_positives(thresholds: NDArray[np.float64], counts: Sequence[int]
                             ) -> NDArray[np.float64]:
    """Return expected false-positive counts from a log-linear fit over the thresholds.

    Up-crossings of a smooth random process thin out about exponentially with the level
    (Rice), so ``log(count)`` is fitted by a line in the threshold over the grid points with
    at least one false positive. The estimate at a threshold is the larger of the fit and the
    observed count: the observed zero at a high threshold is not taken at its word. With
    fewer than 3 such points (or a non-decreasing fit) the observed counts are returned.

    Parameters
    ----------
    thresholds : ndarray
        The threshold grid [uV^2], increasing.
    counts : sequence of int
        False positives observed at each.

    Returns
    -------
    ndarray
        Expected false-positive counts at each threshold.
    """
    c = np.asarray(counts, dtype=np.float64)
    thr = np.asarray(thresholds, dtype=np.float64)
    pos = c > 0
    if pos.sum() < 3 or np.ptp(thr[pos]) <= 0:
        return c
    slope, intercept = np.polyfit(thr[pos], np.log(c[pos]), 1)
    if slope >= 0:
        return c
    return np.maximum(c, np.exp(intercept + slope * thr))


def _pick(results: Sequence[Choice], target_fp_per_min: float,
          extrapolate_fp: bool = True) -> Choice:
    """Most hits at <= target FP/min (expected rate), aiming at half the target on ties.

    Among the feasible choices with the best TPR, the one whose expected FP rate is closest
    (in log ratio) to half the target wins (then the higher AUC, then the shorter dwell: the
    faster switch; but when no false positive was seen at all the data say nothing about the
    rate, and the longer dwell wins): the most conservative tie would miss weak trials on new
    data, the least conservative would overshoot the target. Rest shorter than one false
    positive at the target rate would need certifies a choice only through the log-linear fit
    of its row (:func:`smoothed_false_positives`, with ``extrapolate_fp``: the observed zero
    of a short rest says nothing), or not at all without it. When no choice is certified, a
    miss and a false positive weigh the same
    (:func:`_widest_plateau`), and cross-validation reports what that is worth.
    """
    minutes = results[0].metrics.minutes_outside
    resolvable = minutes * target_fp_per_min >= 1.0
    feasible = [c for c in results if c.fp_per_min_hat <= target_fp_per_min
                and (resolvable or (extrapolate_fp and c.extrapolated))]
    if not feasible:
        return _widest_plateau(results)
    best = max(c.metrics.tpr for c in feasible)
    aim = 0.5 * target_fp_per_min
    return min((c for c in feasible if c.metrics.tpr >= best - 1e-12),
               key=lambda c: (abs(np.log(max(c.fp_per_min_hat, 1e-3) / aim)), -c.auc,
                              c.dwell_s if c.fp_per_min_hat > 0 else -c.dwell_s))


def _widest_plateau(results: Sequence[Choice]) -> Choice:
    """Best hits minus false positives, from the band and dwell that keep it longest.

    The score is hits minus false positives (then fewer false positives). For each band and
    dwell, the consecutive grid thresholds that reach it form a plateau between the highest
    rest excursion and the weakest trial; a configuration that reaches the score at a single
    threshold is fragile, so the widest plateau (in log power; then the higher AUC, then
    the longer dwell) wins. Its highest threshold is taken: with too little rest to count
    false positives, the conservative edge (a false start or stop of stimulation costs more
    than a missed command, which the patient can repeat).
    """
    def rank(c: Choice) -> tuple[int, int]:
        return (c.metrics.hits - c.metrics.false_positives, -c.metrics.false_positives)

    top = max(rank(c) for c in results)
    rows: dict[tuple[tuple[float, float], float], list[Choice]] = {}
    for c in results:
        rows.setdefault((c.band_hz, c.dwell_s), []).append(c)
    plateaus: list[list[Choice]] = []
    for row in rows.values():
        run: list[Choice] = []
        for c in sorted(row, key=lambda c: c.threshold):
            if rank(c) == top:
                run.append(c)
                continue
            if run:
                plateaus.append(run)
            run = []
        if run:
            plateaus.append(run)

    def width(p: list[Choice]) -> float:
        return float(np.log(p[-1].threshold / p[0].threshold))

    return max(plateaus, key=lambda p: (width(p), p[0].auc, p[0].dwell_s))[-1]


def blocks(events: Sequence[Event], spans: Sequence[Span], k: int) -> list[list[Span]]:
    """Split ``spans`` into ``k`` contiguous blocks, each holding consecutive events.

    Parameters
    ----------
    events : sequence of Event
        The foot-imagery trials (onset and duration [s]).
    spans : sequence of tuple
        The (start, stop) [s] parts of the recording to use.
    k : int
        Number of blocks.

    Returns
    -------
    list of list of tuple
        ``k`` groups of spans, in time order.
    """
    ev = sorted(events, key=lambda e: e.onset_s)
    groups = np.array_split(np.arange(len(ev)), k)
    start, stop = min(a for a, _ in spans), max(b for _, b in spans)
    cuts = [start]
    for g, h in itertools.pairwise(groups):
        end_prev = ev[int(g[-1])].window[1]
        nxt = ev[int(h[0])].onset_s
        cuts.append(min(max(end_prev, (end_prev + nxt) / 2), nxt - 0.5))
    cuts.append(stop)
    return [[(max(a, cuts[i]), min(b, cuts[i + 1])) for a, b in spans
             if min(b, cuts[i + 1]) > max(a, cuts[i])] for i in range(k)]


def cross_validate(traces: Sequence[BandTrace], events: Sequence[Event], spans: Sequence[Span],
                   *, folds: int, dwell_grid_s: Sequence[float], refractory_s: float,
                   target_fp_per_min: float, extrapolate_fp: bool = True
                   ) -> tuple[Metrics, list[float]]:
    """Blocked cross-validation of the whole selection.

    Returns the pooled held-out metrics and the held-out detections [s].

    Parameters
    ----------
    traces : sequence of BandTrace
        One trace per candidate band.
    events : sequence of Event
        The foot-imagery trials (onset and duration [s]).
    spans : sequence of tuple
        The (start, stop) [s] parts of the recording to use.
    folds : int
        Number of contiguous blocks held out in turn.
    dwell_grid_s : sequence of float
        Dwell times to try [s].
    refractory_s : float
        Refractory period after a detection [s].
    target_fp_per_min : float
        The false-positive rate aimed at [1/min].
    extrapolate_fp : bool
        Certify thresholds by the log-linear false-positive fit (see above).

    Returns
    -------
    tuple
        The pooled held-out Metrics and the held-out detection times [s].
    """
    def fit_and_detect(train: list[Span], test: list[Span]) -> list[float]:
        c = choose(traces, events, train, dwell_grid_s=dwell_grid_s, refractory_s=refractory_s,
                   target_fp_per_min=target_fp_per_min, extrapolate_fp=extrapolate_fp)
        tr = next(t for t in traces if t.band_hz == c.band_hz)
        return detections(tr, c.threshold, c.dwell_s, refractory_s, test)

    return blocked_cv(events, spans, folds, fit_and_detect)


def blocked_cv(events: Sequence[Event], spans: Sequence[Span], folds: int,
               fit_and_detect: Callable[[list[Span], list[Span]], list[float]]
               ) -> tuple[Metrics, list[float]]:
    """Hold out each of ``folds`` contiguous blocks in turn (:func:`blocks`); pool the scores.

    Parameters
    ----------
    events : sequence of Event
        The foot-imagery trials (onset and duration [s]).
    spans : sequence of tuple
        The (start, stop) [s] parts of the recording to use.
    folds : int
        Number of blocks.
    fit_and_detect : callable
        ``fit_and_detect(train_spans, test_spans)``: calibrates on the train spans and returns
        the detections [s] in the test spans.

    Returns
    -------
    tuple
        The pooled held-out Metrics and the held-out detection times [s].
    """
    parts = blocks(events, spans, folds)
    found: list[float] = []
    for i, test in enumerate(parts):
        train = [s for j, part in enumerate(parts) if j != i for s in part]
        found.extend(fit_and_detect(train, test))
    return score_spans(found, events, [s for part in parts for s in part]), found
