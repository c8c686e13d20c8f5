"""Calibration of the brain switch as a scikit-learn estimator, with a quality report.

``BrainSwitchCalibrator().fit(recording)`` chooses, for one user:

- the band: sub-bands of ``band_range_hz`` ranked by the AUC of post-imagery vs rest power
  (ERS; the top bands go on to the threshold search);
- the threshold and the dwell time: the most true positives at <= ``target_fp_per_min``
  false positives per minute, scored on the calibration data exactly as the evaluation
  scores (:mod:`bci.metrics`);
- the refractory period: the median event duration + 3 s, so that one imagery and its
  rebound give one event;
- the EMG gate: reference-band power that explains half of the band's excess needed to
  reach the threshold (:meth:`bci.selection.BandTrace.gate_for`).

The quality report holds the AUC, the cross-validated (blocked, selection repeated in each
fold) TPR, FP/min and latency, the calibration-set scores, and the chance TPR with shuffled
events. ``usable_`` is true only when ``cv_tpr >= usable_tpr`` and
``cv_fp_per_min <= usable_fp_per_min`` (the contract's rule: 0.5 and 1/min) and, stricter
than the contract (as it allows), the held-out hits are more than chance would give: the
binomial probability of as many hits at the chance TPR of the held-out detections (events
shuffled) is at most ``usable_alpha`` (0.01: a switch wrongly called usable starts and
stops stimulation at random, a switch wrongly called not yet usable costs a calibration
run), shared by the candidate pipelines the choice compared (Bonferroni: the chosen one's
at most ``usable_alpha / len(pipelines)``), and the switch that runs finds at least
``usable_tpr`` of the calibration's trials itself (out of fold for the discriminant, in
sample for a band): cross-validation measures the procedure, and one fit of it can land on
a choice its folds did not make. A few trials cannot show control (5 held-out trials at a
chance TPR of 0.3 need all 5 hits); the report says so rather than call a coin toss usable.
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from bci import discriminant as disc
from bci.metrics import DEFAULT_EVENT_S, HIT_AFTER_S, Event, Metrics
from bci.online import BrainSwitchDetector, SwitchParams
from bci.selection import (
    BandTrace,
    candidate_bands,
    choose,
    cross_validate,
    decimation_step,
    detections,
    score_spans,
    valid_runs,
)
from bci.selection import traces as band_traces
from bci.streaming import Discriminant, longest_lag_s
from gateway.recording import first_per_onset
from gateway.recordings import Recording
from gateway.stim_template import (
    MIN_PULSES,
    ArtifactTemplate,
    Pulses,
    recording_pulses,
)
from safety.cli import json_safe, read_json_file
from safety.errors import CalibrationError, ConfigError, NotCalibratedError

__all__ = ["TARGET_FP_PER_MIN", "BrainSwitchCalibrator", "CalibrationData", "plain_calibrator",
           "rest_needed_min"]

FORMAT = "fesgate.bci.calibration/1"
PIPELINES = ("plain", "band-search", "band-search+gate", "discriminant")
"""The candidate pipelines (see :class:`BrainSwitchCalibrator`)."""
PLAIN_BAND_HZ = (20.0, 30.0)
"""The seed's band [Hz]."""
SELECTION_RATE_HZ = 50.0
"""Rate of the power traces the selection searches [Hz] (:meth:`BandTrace.decimated`)."""
_MIN_DURATION_S = 0.1
_log = logging.getLogger(__name__)


FLAT_UV = 0.01
"""A calibration derivation whose standard deviation is below this [uV] carries no EEG (a
channel subtracted from itself, a disconnected amplifier); scalp EEG is some uV."""


@dataclass(frozen=True)
class CalibrationData:
    """One derivation with its target events (what :meth:`BrainSwitchCalibrator.fit` needs)."""

    signal: NDArray[np.float64]
    fs_hz: float
    events: tuple[Event, ...]
    start_s: float = 0.0
    spans: tuple[tuple[float, float], ...] | None = None
    """Parts of the signal to calibrate on [s] (default: all); the rest is never scored."""
    pulses: Pulses | None = None
    """Stimulation pulses given while it was recorded (``stim`` train annotations)."""

    @classmethod
    def from_recording(cls, rec: Recording, derivation: str = "Cz-FCz",
                       target_label: str = "feet") -> CalibrationData:
        """Take the derivation and the ``target_label`` annotations of a recording.

        Annotations without a duration (or shorter than 0.1 s) count as 3 s (contracts). An
        annotation no detection in the recording could hit (its onset before the first sample,
        or less than ``HIT_AFTER_S`` before the last: a cue list longer than the recording, a
        truncated file) is left out, with a warning, so that it is neither learnt from nor
        counted as a miss.

        Parameters
        ----------
        rec : Recording
            The recording (samples in microvolts).
        derivation : str
            ``A-B`` (bipolar) or one label, e.g. ``Cz-FCz``.
        target_label : str
            The annotation text of the foot-imagery trials.

        Returns
        -------
        CalibrationData
            The derivation's samples [uV], the rate [Hz] and the trials' onsets and durations
            [s].
        """
        events = tuple(Event(a.onset_s, a.duration_s if a.duration_s and a.duration_s
                             >= _MIN_DURATION_S else DEFAULT_EVENT_S)
                       for a in rec.events(target_label))
        return cls(rec.derivation(derivation), rec.fs_hz, _recorded_events(rec, events),
                   pulses=recording_pulses(rec))

    @property
    def stop_s(self) -> float:
        """End of the signal [s]."""
        return self.start_s + self.signal.size / self.fs_hz

    @property
    def used_spans(self) -> list[tuple[float, float]]:
        """The spans calibration may use [s]."""
        return list(self.spans) if self.spans else [(self.start_s, self.stop_s)]

    def excluding(self, lo_s: float, hi_s: float) -> CalibrationData:
        """Return the same data with [lo_s, hi_s) left out (held-out block).

        Parameters
        ----------
        lo_s : float
            Start of the held-out block [s].
        hi_s : float
            End of the held-out block [s].

        Returns
        -------
        CalibrationData
            The data without that block (events in it dropped).
        """
        kept: list[tuple[float, float]] = []
        for a, b in self.used_spans:
            if a < lo_s:
                kept.append((a, min(b, lo_s)))
            if b > hi_s:
                kept.append((max(a, hi_s), b))
        return CalibrationData(self.signal, self.fs_hz, self.events, self.start_s,
                               tuple((a, b) for a, b in kept if b > a), self.pulses)


TARGET_FP_PER_MIN = 0.5
"""The false-positive rate a calibration aims at by default [1/min] (at half of it on ties)."""


class BrainSwitchCalibrator(BaseEstimator):
    """Per-user calibration of the brain switch (see the module docstring).

    Parameters
    ----------
    derivation : str
        ``"A-B"`` or a single label, used when ``fit`` gets a Recording.
    target_label : str
        Annotation text of the imagery events.
    band_range_hz : (float, float)
        Where to search sub-bands [Hz].
    band_widths_hz : tuple of float
        Sub-band widths to try [Hz].
    band_step_hz : float
        Grid step of the sub-band edges [Hz].
    average_s : float
        Moving-average window [s].
    dwell_grid_s : tuple of float
        Dwell times to try [s].
    refractory_s : float or None
        Refractory period [s]; None: median event duration + 3 s.
    target_fp_per_min : float
        False positives per minute the threshold aims at [1/min] (a stop switch for a whole
        session may want 0.1: one false stop in ten minutes). With a rest too short to count
        the rate only ``extrapolate_fp`` certifies a threshold for it; without it the choice
        is the top of the widest plateau of hits minus false positives, conservative when the
        rest shows no false positive.
    mains_hz : tuple of float
        Mains frequencies notched [Hz].
    cv_folds : int
        Blocked cross-validation folds (at most the number of events).
    min_events : int
        Fewer target events is an error.
    usable_tpr, usable_fp_per_min : float
        The ``usable`` rule on the cross-validated scores.
    usable_alpha : float
        Largest chance probability of the held-out hits still called usable, shared by the
        pipelines compared (each gets ``usable_alpha / len(pipelines)``).
    usable_fp_bound_per_min : float
        A false-positive rate [1/min] the held-out rest must be able to show for ``usable``:
        it must be long enough that seeing no false positive in it rules this rate out at
        95 % (Poisson: ``-ln 0.05 / rate`` minutes outside the trials' hit windows,
        ``rest_needed_min``). 2.0 is the rate at which a usable claim counts as contradicted
        on new data; it asks for 1.5 min of rest (a calibration of short rests and no rest
        baseline cannot tell its false-positive rate, whatever it counted).
    ers_alpha : float
        Largest chance probability of the held-out hits of the sign-fixed discriminant (the
        ERS check of a ``discriminant`` choice): it has to show that a beta rise detects the
        trials at all, not to be a switch on its own (the free one, which runs, passed the
        usable rule). 0.05: on 24 ERD-only users of :class:`bci.synthetic.EEGUser` (the 21
        whose free discriminant passed) the smallest was 0.11; the full usable rule instead
        turned away 7 of 31 dev responders whose claims held on new data
        (``docs/results/bci_population.md``, 2026-12-24).
    random_state : int
        Seed of the event shuffling for the chance level.
    pipelines : tuple of str
        Candidate pipelines, chosen per user by cross-validation (ties: the first; the
        gated one comes first because on a tie its gate still guards against the EMG
        bursts a calibration may not have shown):
        ``"plain"`` (the seed's switch: 20-30 Hz, no gate), ``"band-search"`` (the band of
        ``band_range_hz`` that separates imagery from rest best, no gate) and
        ``"band-search+gate"`` (the same, held while reference-band power says EMG) and
        ``"discriminant"`` (a shrinkage LDA over the log power of 8 bands at 4 lags, the
        threshold set on out-of-fold scores, :mod:`bci.discriminant`).
    extrapolate_fp : bool
        Certify a threshold's false-positive rate through the log-linear fit of the counts
        over the threshold grid when the rest is too short to count it
        (:func:`bci.selection.smoothed_false_positives`); False: only by counts, with
        hits minus false positives otherwise (the first calibrator's rule).
    subtract_stimulation : bool
        Subtract stimulation artefacts locked to the known pulses (:mod:`gateway.stim_template`):
        learned on the calibration's stimulated part (``stim`` train annotations) when it has
        one, else online from the session's first stimulation; False: none (the seed's switch).
    refine_stimulation : bool
        With a calibration template, also learn the waveforms on the session's own stimulation
        and use them once learned (about 20 s of stimulation): the calibration's were learned
        at a low level and are scaled up with their errors (issue 23). Costs 0.05-0.12 CPU s
        per s of EEG at 250-1000 Hz (``bench/stim_template.py``).
    """

    def __init__(self, *, derivation: str = "Cz-FCz", target_label: str = "feet",
                 band_range_hz: tuple[float, float] = (14.0, 35.0),
                 band_widths_hz: tuple[float, ...] = (4.0, 6.0, 8.0, 10.0),
                 band_step_hz: float = 1.0, average_s: float = 1.0,
                 dwell_grid_s: tuple[float, ...] = (0.25, 0.5, 1.0, 1.5, 2.0),
                 refractory_s: float | None = None,
                 target_fp_per_min: float = TARGET_FP_PER_MIN,
                 mains_hz: tuple[float, ...] = (50.0, 60.0),
                 cv_folds: int = 5, min_events: int = 3, usable_tpr: float = 0.5,
                 usable_fp_per_min: float = 1.0, usable_alpha: float = 0.01,
                 usable_fp_bound_per_min: float = 2.0, ers_alpha: float = 0.05,
                 random_state: int = 0,
                 pipelines: tuple[str, ...] = ("band-search+gate", "band-search", "plain",
                                               "discriminant"),
                 extrapolate_fp: bool = False, subtract_stimulation: bool = True,
                 refine_stimulation: bool = True) -> None:
        self.derivation = derivation
        self.target_label = target_label
        self.band_range_hz = band_range_hz
        self.band_widths_hz = band_widths_hz
        self.band_step_hz = band_step_hz
        self.average_s = average_s
        self.dwell_grid_s = dwell_grid_s
        self.refractory_s = refractory_s
        self.target_fp_per_min = target_fp_per_min
        self.mains_hz = mains_hz
        self.cv_folds = cv_folds
        self.min_events = min_events
        self.usable_tpr = usable_tpr
        self.usable_fp_per_min = usable_fp_per_min
        self.usable_alpha = usable_alpha
        self.usable_fp_bound_per_min = usable_fp_bound_per_min
        self.ers_alpha = ers_alpha
        self.random_state = random_state
        self.pipelines = pipelines
        self.extrapolate_fp = extrapolate_fp
        self.subtract_stimulation = subtract_stimulation
        self.refine_stimulation = refine_stimulation

    def _data(self, X: Recording | CalibrationData) -> CalibrationData:
        if isinstance(X, Recording):
            if X.annotations and not X.events(self.target_label):
                raise CalibrationError(f"no {self.target_label!r} annotations in {X.source}; "
                                       f"its annotations: {X.annotation_texts()} "
                                       "(--target-label)")
            return CalibrationData.from_recording(X, self.derivation, self.target_label)
        if isinstance(X, CalibrationData):
            return X
        raise CalibrationError(f"fit expects a Recording or CalibrationData, got {type(X)}")

    def fit(self, X: Recording | CalibrationData, y: None = None) -> BrainSwitchCalibrator:
        """Calibrate on one recording; return ``self``.

        Parameters
        ----------
        X : Recording or CalibrationData
            The calibration recording with its target annotations (at least 3 trials).
        y : None
            Unused (scikit-learn convention: the labels are the annotations).

        Returns
        -------
        BrainSwitchCalibrator
            ``self``, fitted: ``band_hz_``, ``threshold_`` [uV^2], ``dwell_s_``,
            ``refractory_s_``, ``usable_``, ``quality_``.
        """
        data = self._data(X)
        spans = data.used_spans
        events = [e for e in data.events if any(a <= e.onset_s and e.window[1] <= b
                                                for a, b in spans)]
        if len(events) < self.min_events:
            raise CalibrationError(
                f"calibration needs at least {self.min_events} '{self.target_label}' events, "
                f"found {len(events)}")
        if not np.isfinite(data.signal).all():
            raise CalibrationError("calibration signal has NaN or infinite samples")
        spread = float(np.std(data.signal))
        if spread < FLAT_UV:
            raise CalibrationError(
                f"the calibration's {self.derivation} is flat (standard deviation "
                f"{spread:.2g} uV): check the electrodes and the channels named")
        if not (np.isfinite(self.target_fp_per_min) and self.target_fp_per_min > 0):
            raise ConfigError(f"target_fp_per_min must be a positive rate [1/min], got "
                              f"{self.target_fp_per_min!r}")
        unknown = [p for p in self.pipelines if p not in PIPELINES]
        if unknown or not self.pipelines:
            raise ConfigError(f"unknown brain-switch pipelines {unknown}; known: "
                              f"{', '.join(PIPELINES)}")
        refractory = (self.refractory_s if self.refractory_s is not None else
                      float(np.median([e.duration_s for e in events])) + 3.0)
        self.template_ = self._template(data)
        if self.template_ is not None and data.pulses is not None:
            t = data.start_s + np.arange(data.signal.size) / data.fs_hz
            data = replace(data, signal=self.template_.subtract(data.signal, t, data.pulses))
        candidates, base = self._candidates(data)
        kw: dict[str, Any] = {"dwell_grid_s": self.dwell_grid_s, "refractory_s": refractory,
                              "target_fp_per_min": self.target_fp_per_min,
                              "extrapolate_fp": self.extrapolate_fp}
        folds = min(self.cv_folds, len(events))
        cvs = {name: cross_validate(trs, events, spans, folds=folds, **kw)
               for name, trs in candidates.items()}
        if base is not None:
            cvs["discriminant"] = disc.cross_validate(base, events, spans, folds=folds, **kw)
        pipeline = max(cvs, key=lambda n: (_cv_score(cvs[n][0]), -self.pipelines.index(n)))
        cv, cv_found = cvs[pipeline]
        self.discriminant_: Discriminant | None = None
        sel = (disc.select(base, events, spans, folds=folds, **kw)
               if pipeline == "discriminant" and base is not None else None)
        if sel is not None and base is not None:
            self.discriminant_, choice = sel.model, sel.choice
            tr = base.trace(sel.model)
        else:
            if pipeline == "discriminant":  # no fit on all the data (cannot happen after cv)
                pipeline = max(candidates, key=lambda n: _cv_score(cvs[n][0]))
                cv, cv_found = cvs[pipeline]
            traces = candidates[pipeline]
            choice = choose(traces, events, spans, **kw)
            tr = next(t for t in traces if t.band_hz == choice.band_hz)
        chance = self._chance_tpr(
            detections(tr, choice.threshold, choice.dwell_s, refractory, spans), events, spans)
        cv_chance = self._chance_tpr(cv_found, events, spans)
        self.fs_hz_ = data.fs_hz
        self.pipeline_ = pipeline
        self.band_hz_ = (self.discriminant_.band_range_hz if self.discriminant_ is not None
                         else choice.band_hz)
        self.threshold_ = choice.threshold
        self.dwell_s_ = choice.dwell_s
        self.refractory_s_ = refractory
        self.reference_band_hz_ = tr.reference_band_hz
        self.gate_threshold_ = tr.gate_for(choice.threshold)
        p_chance = float(stats.binom.sf(cv.hits - 1, cv.n_events, cv_chance))
        rest_needed = rest_needed_min(self.usable_fp_bound_per_min)
        own_tpr = choice.metrics.tpr
        ok = self._passes(cv.tpr, cv.fp_per_min, p_chance) and (
            cv.minutes_outside >= rest_needed) and own_tpr >= self.usable_tpr
        ers = (self._ers_check(base, events, spans, folds, kw)
               if ok and base is not None and self.discriminant_ is not None else None)
        self.usable_ = ok and (ers is None or bool(ers["passes"]))
        self.quality_ = {
            "pipeline": pipeline, "auc": round(choice.auc, 4), "cv_tpr": round(cv.tpr, 4),
            "cv_fp_per_min": round(cv.fp_per_min, 4), "cv_median_latency_s": cv.median_latency_s,
            "cv_folds": folds, "calibration_tpr": choice.metrics.tpr,
            "calibration_fp_per_min": round(choice.metrics.fp_per_min, 4),
            "chance_tpr": round(chance, 4), "cv_hits": cv.hits, "n_events": len(events),
            "cv_chance_tpr": round(cv_chance, 4), "cv_chance_p": round(p_chance, 4),
            "cv_rest_min": round(cv.minutes_outside, 3),
            "rest_needed_min": round(rest_needed, 3),
            "candidates": {n: {"cv_tpr": round(m.tpr, 4), "cv_fp_per_min": round(m.fp_per_min, 4),
                               "cv_score": round(_cv_score(m), 4)}
                           for n, (m, _) in cvs.items()},
            "choice_rule": ("the pipeline with the best cross-validated TPR - FP/min / 2 "
                            "(ties: the first of " + ", ".join(self.pipelines) + ")"),
            "usable_alpha_per_pipeline": round(self._alpha, 6),
            "rule": (f"cv_tpr >= {self.usable_tpr} and cv_fp_per_min <= "
                     f"{self.usable_fp_per_min} and cv_chance_p <= {self._alpha:.4g} "
                     "(binomial probability of the held-out hits at cv_chance_tpr; "
                     f"{self.usable_alpha} shared by the {len(self.pipelines)} pipelines the "
                     "choice compared) and cv_rest_min >= rest_needed_min (rest outside the "
                     "trials in which no false positive rules out "
                     f"{self.usable_fp_bound_per_min:g}/min at 95 %) and calibration_tpr >= "
                     f"{self.usable_tpr} (the switch that runs, on the calibration: out of "
                     "fold for the discriminant, in sample for a band)"),
            "verdict": self._verdict(cv.tpr, cv.fp_per_min, cv_chance, p_chance, ok,
                                     cv.minutes_outside, rest_needed, own_tpr),
        }
        if ers is not None:
            self.quality_["ers_check"] = ers
            if not ers["passes"]:
                self.quality_["verdict"] = (
                    "not usable: the discriminant detects the trials, but not as a beta-ERS "
                    f"switch (with its weights' signs fixed: held-out TPR {ers['cv_tpr']:.2f}"
                    f" at {ers['cv_fp_per_min']:.2f} FP/min, chance p {ers['cv_chance_p']:.2f})"
                    ": what it sees is mostly a fall of power (ERD), not the beta rise this "
                    "switch is built on.")
        return self

    def _ers_check(self, base: disc.DiscriminantBase, events: list[Event],
                   spans: list[tuple[float, float]], folds: int, kw: dict[str, Any]
                   ) -> dict[str, Any]:
        """Cross-validate the discriminant with its signs fixed (does a beta rise detect?).

        :func:`bci.discriminant.cross_validate` with ``ers_only`` (see :mod:`bci.discriminant`);
        it passes when its held-out hits are above chance at ``ers_alpha``.
        """
        m, found = disc.cross_validate(base, events, spans, folds=folds, ers_only=True, **kw)
        chance = self._chance_tpr(found, events, spans)
        p = float(stats.binom.sf(m.hits - 1, m.n_events, chance))
        return {"cv_tpr": round(m.tpr, 4), "cv_fp_per_min": round(m.fp_per_min, 4),
                "cv_chance_p": round(p, 4), "passes": bool(p <= self.ers_alpha),
                "rule": f"cv_chance_p <= {self.ers_alpha} for the discriminant with its "
                        "weights' signs fixed (8-36 Hz >= 0, 38-45 Hz <= 0): a beta rise "
                        "detects the held-out trials above chance"}

    def _template(self, data: CalibrationData) -> ArtifactTemplate | None:
        """Return the stimulation artefacts' waveforms, if the calibration was stimulated."""
        if (not self.subtract_stimulation or data.pulses is None
                or data.pulses.t_s.size < MIN_PULSES):
            return None
        return ArtifactTemplate.fit(data.signal, data.fs_hz, data.pulses, t0_s=data.start_s,
                                    mains_hz=tuple(self.mains_hz))

    def _candidates(self, data: CalibrationData
                    ) -> tuple[dict[str, list[BandTrace]], disc.DiscriminantBase | None]:
        """Return the band pipelines' traces (decimated) and the discriminant's features.

        The features are None when the discriminant is not a candidate or its bands do not
        fit below 0.45 times the rate.
        """
        searched = candidate_bands(*self.band_range_hz, self.band_widths_hz, self.band_step_hz,
                                   data.fs_hz)
        if not any(p in ("band-search", "band-search+gate") for p in self.pipelines):
            searched = []
        feature_bands = disc.BANDS_HZ if (
            "discriminant" in self.pipelines
            and all(hi < 0.45 * data.fs_hz for _, hi in disc.BANDS_HZ)) else ()
        bands = list(dict.fromkeys([*searched, PLAIN_BAND_HZ, *feature_bands]))
        full = band_traces(data.signal, data.fs_hz, bands, average_s=self.average_s,
                           mains_hz=tuple(self.mains_hz), t0_s=data.start_s)
        by_band = {t.band_hz: t.decimated(SELECTION_RATE_HZ) for t in full}
        search = [by_band[b] for b in searched] or [by_band[PLAIN_BAND_HZ]]
        out = {"plain": [by_band[PLAIN_BAND_HZ].without_gate()],
               "band-search": [t.without_gate() for t in search],
               "band-search+gate": search}
        base = None
        if feature_bands:
            first = full[0]
            index = np.arange(0, first.t_s.size, decimation_step(first.t_s, SELECTION_RATE_HZ))
            powers = {t.band_hz: t.power for t in full}
            run_params = SwitchParams(data.fs_hz, PLAIN_BAND_HZ, 1.0, 1.0, 1.0,
                                      mains_hz=tuple(self.mains_hz))
            base = disc.DiscriminantBase.from_powers(
                [powers[b] for b in feature_bands], first.t_s,
                valid_runs(data.signal, run_params), first.usable, index,
                by_band[PLAIN_BAND_HZ], data.fs_hz, feature_bands, disc.LAGS_S,
                run_params.settle_s)
        return {n: out[n] for n in self.pipelines if n in out}, base

    def _chance_tpr(self, found: list[float], events: list[Event],
                    spans: list[tuple[float, float]]) -> float:
        """TPR of ``found`` against events at shuffled times in ``spans`` (chance level)."""
        rng = np.random.default_rng(self.random_state)
        tprs = []
        for _ in range(50):
            a, b = spans[int(rng.integers(len(spans)))]
            if b - a <= 10:
                continue
            onsets = rng.uniform(a, b - 8.0, len(events))
            fake = [Event(float(o), e.duration_s) for o, e in zip(onsets, events, strict=True)]
            tprs.append(score_spans(found, fake, spans).tpr)
        return float(np.mean(tprs)) if tprs else 0.0

    @property
    def _alpha(self) -> float:
        """The chance level a usable claim needs from the chosen pipeline.

        The choice took the best of ``pipelines`` by cross-validation, so its chance
        probability is one of that many comparisons (Bonferroni): on 400 dev users
        (``docs/results/bci_population.md``, 2026-12-24) 10 of 63 usable claims were
        contradicted on new data with ``usable_alpha`` taken for the chosen one alone.
        """
        return self.usable_alpha / max(len(self.pipelines), 1)

    def _passes(self, tpr: float, fp: float, p_chance: float) -> bool:
        return bool(tpr >= self.usable_tpr and fp <= self.usable_fp_per_min
                    and p_chance <= self._alpha)

    def _verdict(self, tpr: float, fp: float, chance: float, p_chance: float, ok: bool,
                 rest_min: float, rest_needed: float, own_tpr: float) -> str:
        if ok:
            return "usable: the switch detects imagery in held-out calibration trials"
        if self._passes(tpr, fp, p_chance) and rest_min >= rest_needed:  # all but its own
            return (f"not usable yet: held-out TPR {tpr:.2f} at {fp:.2f} FP/min in "
                    f"cross-validation, but the switch fitted on the whole calibration finds "
                    f"only {own_tpr:.2f} of its trials (below {self.usable_tpr}): the choice "
                    "is not stable on this calibration. Record more calibration trials.")
        if self._passes(tpr, fp, p_chance):  # all but the rest
            return (f"not usable yet: held-out TPR {tpr:.2f} at {fp:.2f} FP/min, but only "
                    f"{rest_min:.1f} min of rest outside the trials, too little to tell the "
                    f"false-positive rate (no false positive in {rest_needed:.1f} min rules "
                    f"out {self.usable_fp_bound_per_min:g}/min). Record a minute of rest "
                    "before the trials, or longer rests between them.")
        if tpr >= self.usable_tpr and fp <= self.usable_fp_per_min:
            return (f"not usable yet: held-out TPR {tpr:.2f} at {fp:.2f} FP/min, but chance "
                    f"alone (TPR {chance:.2f}) gives as many hits with probability "
                    f"{p_chance:.2g} (> {self._alpha:.2g}): too few trials to show control."
                    " Record more calibration trials.")
        return (f"not usable yet: held-out TPR {tpr:.2f} (chance {chance:.2f}) at {fp:.2f} "
                f"FP/min; needs TPR >= {self.usable_tpr} at <= {self.usable_fp_per_min} FP/min."
                " More training with feedback, or another band or derivation, may help.")

    def params(self, fs_hz: float | None = None) -> SwitchParams:
        """Return the online switch parameters (for another rate with ``fs_hz``).

        Parameters
        ----------
        fs_hz : float or None
            Sampling rate of the stream [Hz] (None: the calibration's).

        Returns
        -------
        SwitchParams
            Band [Hz], threshold [uV^2], dwell [s], refractory [s], averaging window [s].
        """
        self._check()
        fs = self.fs_hz_ if fs_hz is None else fs_hz
        return SwitchParams(fs, self.band_hz_, self.threshold_, self.dwell_s_,
                            self.refractory_s_, self.reference_band_hz_, self.gate_threshold_,
                            self.average_s, tuple(self.mains_hz),
                            template=self._template_for(fs),
                            subtract_stimulation=self.subtract_stimulation,
                            refine_stimulation=self.refine_stimulation,
                            gate_hold_s=(longest_lag_s(self.discriminant_.lags_s)
                                         if self.discriminant_ is not None else 0.0),
                            discriminant=self.discriminant_)

    def _template_for(self, fs_hz: float) -> ArtifactTemplate | None:
        """Return the calibration's template at ``fs_hz`` (another rate: learned online)."""
        tm = self.template_
        return tm if tm is not None and abs(tm.fs_hz - fs_hz) < 1e-9 else None

    def detector(self, fs_hz: float | None = None) -> BrainSwitchDetector:
        """Return a fresh online detector built from this calibration.

        Parameters
        ----------
        fs_hz : float or None
            Sampling rate of the stream [Hz] (None: the calibration's).

        Returns
        -------
        BrainSwitchDetector
            A streaming detector in its initial state.
        """
        return BrainSwitchDetector(self.params(fs_hz))

    def _check(self) -> None:
        try:
            check_is_fitted(self, ["band_hz_", "threshold_"])
        except Exception as err:  # sklearn's NotFittedError
            raise NotCalibratedError("the brain switch is not calibrated: call fit() or "
                                     "load() first") from err

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready calibration (contract ``calibration`` object plus settings)."""
        self._check()
        return {"format": FORMAT, "pipeline": self.pipeline_,
                "band_hz": list(self.band_hz_), "threshold": self.threshold_,
                "dwell_s": self.dwell_s_, "refractory_s": self.refractory_s_,
                "usable": self.usable_, "quality": self.quality_, "fs_hz": self.fs_hz_,
                "reference_band_hz": (list(self.reference_band_hz_)
                                      if self.reference_band_hz_ else None),
                "gate_threshold": (self.gate_threshold_ if np.isfinite(self.gate_threshold_)
                                   else None),
                "artifact_template": (self.template_.to_dict() if self.template_ is not None
                                      else None),
                "discriminant": (self.discriminant_.to_dict()
                                 if self.discriminant_ is not None else None),
                "settings": {k: (list(v) if isinstance(v, tuple) else v)
                             for k, v in self.get_params().items()}}

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the calibration as JSON (no pickle).

        Parameters
        ----------
        path : str or os.PathLike
            The JSON file to write.

        Returns
        -------
        Path
            The file written.
        """
        p = Path(path)
        p.write_text(json.dumps(json_safe(self.to_dict()), indent=2, allow_nan=False)
                     + "\n", encoding="utf-8")
        return p

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BrainSwitchCalibrator:
        """Rebuild a fitted calibrator from :meth:`to_dict` output.

        Parameters
        ----------
        d : dict
            What :meth:`to_dict` wrote (checked: a broken or out-of-range value is a one-line
            error).

        Returns
        -------
        BrainSwitchCalibrator
            The fitted calibrator.
        """
        if d.get("format") != FORMAT:
            raise ConfigError(f"not a brain-switch calibration (format {d.get('format')!r})")
        settings: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v)
                                    for k, v in d.get("settings", {}).items()}
        settings.pop("emg_gate", None)  # files of the single-pipeline calibrator
        try:
            self = cls(**settings)
            self.fs_hz_ = float(d["fs_hz"])
            self.pipeline_ = str(d.get("pipeline", "band-search+gate"))
            self.band_hz_ = (float(d["band_hz"][0]), float(d["band_hz"][1]))
            self.threshold_ = float(d["threshold"])
            self.dwell_s_ = float(d["dwell_s"])
            self.refractory_s_ = float(d["refractory_s"])
            ref = d.get("reference_band_hz")
            self.reference_band_hz_ = (float(ref[0]), float(ref[1])) if ref else None
            gate = d.get("gate_threshold")
            self.gate_threshold_ = float(gate) if gate is not None else float("inf")
            self.usable_ = bool(d["usable"])
            self.quality_ = dict(d.get("quality", {}))
            tm = d.get("artifact_template")  # files before issue 23: none
            self.template_ = ArtifactTemplate.from_dict(tm) if tm else None
            dm = d.get("discriminant")  # files before the discriminant pipeline: none
            self.discriminant_ = Discriminant.from_dict(dm) if dm else None
        except (KeyError, TypeError, ValueError, IndexError) as err:
            raise ConfigError(f"calibration file is incomplete or invalid: {err}") from err
        _check_loaded(self)
        return self

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> BrainSwitchCalibrator:
        """Read a calibration written by :meth:`save`.

        Parameters
        ----------
        path : str or os.PathLike
            A JSON file written by :meth:`save`.

        Returns
        -------
        BrainSwitchCalibrator
            The fitted calibrator.
        """
        return cls.from_dict(read_json_file(path, "calibration file"))


def _check_loaded(cal: BrainSwitchCalibrator) -> None:
    """Refuse a loaded calibration whose values no fit could have produced (hand-edited)."""
    lo, hi = cal.band_hz_
    checks = (("fs_hz", cal.fs_hz_, 0.0 < cal.fs_hz_ < 1e5),
              ("band_hz", cal.band_hz_, 0.0 < lo < hi < cal.fs_hz_ / 2),
              ("threshold", cal.threshold_, np.isfinite(cal.threshold_) and cal.threshold_ > 0),
              ("dwell_s", cal.dwell_s_, 0.0 <= cal.dwell_s_ <= 60.0),
              ("refractory_s", cal.refractory_s_, 0.0 <= cal.refractory_s_ <= 600.0),
              ("gate_threshold", cal.gate_threshold_, cal.gate_threshold_ > 0),
              ("pipeline", cal.pipeline_, cal.pipeline_ in PIPELINES))
    for name, value, ok in checks:
        if not ok:
            raise ConfigError(f"calibration file: {name} = {value!r} is out of range")
    if (cal.pipeline_ == "discriminant") != (cal.discriminant_ is not None):
        raise ConfigError("calibration file: the discriminant pipeline needs its "
                          "'discriminant' (and only it has one)")
    if cal.discriminant_ is not None:
        cal.discriminant_.check(cal.fs_hz_)


def _recorded_events(rec: Recording, events: tuple[Event, ...]) -> tuple[Event, ...]:
    """Return the events a detection in ``rec`` could hit, each once; warn of the others.

    Each once: :func:`gateway.recording.first_per_onset`.
    """
    once = first_per_onset(events, lambda e: e.onset_s)
    if len(once) < len(events):
        _log.warning("%s: %d target annotation(s) repeat another's onset: counted once",
                     rec.source, len(events) - len(once))
    inside = tuple(e for e in once if 0.0 <= e.onset_s < rec.duration_s - HIT_AFTER_S)
    if len(inside) < len(once):
        _log.warning("%s: %d of %d target annotation(s) outside the recording (0-%.1f s) "
                     "left out", rec.source, len(once) - len(inside), len(once),
                     rec.duration_s)
    return inside


def rest_needed_min(rate_per_min: float) -> float:
    """Return the rest [min] in which seeing no false positive rules a rate out at 95 %.

    Parameters
    ----------
    rate_per_min : float
        The false-positive rate to rule out [1/min] (0 or less: none needed).

    Returns
    -------
    float
        ``-ln(0.05) / rate`` (Poisson: no event in that time has probability 0.05).
    """
    if not rate_per_min > 0 or math.isinf(rate_per_min):
        return 0.0
    return float(-math.log(0.05) / rate_per_min)


def _cv_score(m: Metrics) -> float:
    """Return what the choice among pipelines maximises: held-out TPR - FP/min / 2."""
    return float(m.tpr - 0.5 * m.fp_per_min)


def plain_calibrator(**kw: Any) -> BrainSwitchCalibrator:
    """Return the seed's plain brain switch (seed 001; the baseline of every evaluation).

    Cz-FCz, 20-30 Hz band-pass, square, 1 s average, threshold held for a dwell time,
    refractory period; no band search and no EMG gate. Threshold and dwell are still chosen
    per user on the calibration data (the seed sets them per subject), by the rule of
    fesgate's first calibrator (most hits at <= 0.3 false positives per minute counted on
    the calibration, hits minus false positives when its rest is too short to count that),
    so that the baseline does not move with our selection rules.

    Parameters
    ----------
    **kw
        Other :class:`BrainSwitchCalibrator` parameters (``derivation``, ``target_label``...).

    Returns
    -------
    BrainSwitchCalibrator
        An unfitted calibrator of the plain method.
    """
    seed_rule: dict[str, Any] = {"pipelines": ("plain",), "target_fp_per_min": 0.3,
                                 "extrapolate_fp": False, "subtract_stimulation": False,
                                 "refine_stimulation": False}
    return BrainSwitchCalibrator(**(seed_rule | kw))
