"""Streaming brain switch: chunk in, detections out; any chunking gives the same result.

:class:`StreamingBandPower` is the streaming twin of :func:`bci.dsp.band_power` (filter state
and the moving-average tail carried explicitly). :class:`BrainSwitchDetector` chains two of
them (the user's band and the EMG reference band), a validity gate and the switch of
:mod:`bci.switch`. Sample times come from a sample counter anchored at the first chunk's
``t0_s``, so replay at any speed and any chunk size gives the same detections as live.

Invalid input never fires the switch: NaN samples (``null`` in a chunk), a flat line
(``flat_s`` of identical samples), a chunk that does not continue the previous one in time,
and reference-band power above the EMG gate are *gaps*: the filters restart after a gap
(in the steady state of their first sample, :mod:`gateway.sosfilter`) and the switch is held
for ``settle_s``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from bci.dsp import design_notches
from bci.streaming import Discriminant, StreamingBandPower, StreamingDiscriminant, settle_s
from bci.switch import SwitchState, hold_after, switch_events
from gateway.sosfilter import SosFilter
from gateway.stim_template import ArtifactSubtractor, ArtifactTemplate, Pulses
from safety.errors import SignalError

__all__ = ["BrainSwitchDetector", "DetectorOutput", "StreamingBandPower", "SwitchParams"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SwitchParams:
    """Everything the online switch needs (what calibration learns, plus the settings)."""

    fs_hz: float
    band_hz: tuple[float, float]
    threshold: float
    dwell_s: float
    refractory_s: float
    reference_band_hz: tuple[float, float] | None = None
    gate_threshold: float = float("inf")
    average_s: float = 1.0
    mains_hz: tuple[float, ...] = (50.0, 60.0)
    flat_s: float = 0.25
    settle_s: float = 1.5
    template: ArtifactTemplate | None = None
    """Stimulation artefact waveforms (:mod:`gateway.stim_template`); pulses given to
    :meth:`BrainSwitchDetector.update` are subtracted with it (or with one learned online)."""
    subtract_stimulation: bool = True
    """False: pulses are ignored (the seed's switch)."""
    refine_stimulation: bool = False
    """Also learn the waveforms on the session's own stimulation and use them once learned
    (a calibration's template was learned at a low level)."""
    gate_hold_s: float = 0.0
    """The EMG gate holds this long after the reference power was last above it [s] (the
    ``discriminant`` reads its bands up to this far back)."""
    discriminant: Discriminant | None = None
    """The ``discriminant`` pipeline (:mod:`bci.discriminant`): the switch thresholds its
    score ``exp(z)`` [1] instead of ``band_hz``'s power, and holds for
    :func:`bci.streaming.settle_s` after every restart."""


@dataclass
class DetectorOutput:
    """What one :meth:`BrainSwitchDetector.update` produced."""

    detections_s: list[float]
    t_s: Array
    power: Array
    valid: NDArray[np.bool_]
    gated: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    reference_power: Array = field(default_factory=lambda: np.zeros(0))


class BrainSwitchDetector:
    """The online brain switch built from :class:`SwitchParams` (see module docstring)."""

    def __init__(self, params: SwitchParams) -> None:
        if not np.isfinite(params.threshold) or params.threshold <= 0:
            raise SignalError(f"threshold must be a positive number, got {params.threshold}")
        self.params = params
        # the notches run once and feed both bands (same arithmetic as the one-pass cascade)
        self._notch = SosFilter(design_notches(params.fs_hz, params.mains_hz))
        self._main: StreamingBandPower | StreamingDiscriminant = (
            StreamingBandPower(params.fs_hz, params.band_hz, average_s=params.average_s,
                               mains_hz=()) if params.discriminant is None else
            StreamingDiscriminant(params.fs_hz, params.discriminant,
                                  average_s=params.average_s))
        self._settle_s = (params.settle_s if params.discriminant is None else
                          settle_s(params.discriminant.lags_s, params.settle_s))
        ref_band = params.reference_band_hz
        self._ref_in_main = (ref_band is not None and isinstance(self._main, StreamingDiscriminant)
                             and self._main.computes(ref_band))  # a weighed EMG band: reuse it
        self._ref = (StreamingBandPower(params.fs_hz, ref_band, average_s=params.average_s,
                                        mains_hz=())
                     if ref_band is not None and not self._ref_in_main else None)
        self._flat_n = max(2, round(params.flat_s * params.fs_hz))
        self._artifacts = ArtifactSubtractor(params.fs_hz, params.template,
                                             mains_hz=params.mains_hz,
                                             refine=params.refine_stimulation)
        self.reset()

    def reset(self) -> None:
        """Forget all history and the time anchor."""
        self._artifacts.reset()
        self._notch.reset()
        self._main.reset()
        if self._ref is not None:
            self._ref.reset()
        self._state = SwitchState()
        self._t_origin: float | None = None
        self._count = 0
        self._flat_run = 0
        self._last_x: float | None = None
        self._hold_until = -np.inf
        self._in_gap = True
        self._last_gated_s = -np.inf

    @property
    def switch_state(self) -> SwitchState:
        """The dwell/refractory state after the last chunk (for live feedback)."""
        return self._state

    @property
    def next_t_s(self) -> float | None:
        """Time the next sample is expected at [s] (``None`` before the first chunk)."""
        return None if self._t_origin is None else self._t_origin + self._count / self.params.fs_hz

    def update(self, x: Array, t0_s: float | None = None,
               pulses: Pulses | None = None) -> DetectorOutput:
        """Process one chunk of the derivation; return detections and the power trace.

        Parameters
        ----------
        x : ndarray, shape (n,)
            Samples [uV]; NaN marks a missing sample.
        t0_s : float, optional
            Stream time of the first sample [s]; default: continue the previous chunk.
        pulses : Pulses, optional
            Stimulation pulses newly known (stream times [s], before the samples they reach):
            their artefacts are subtracted from here on.

        Returns
        -------
        DetectorOutput
            The detection times [s] in this chunk, the band power [uV^2] of its samples and the
            switch's state (dwell progress, refractory time left).
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 1:
            raise SignalError(f"expected a 1-D chunk, got shape {x.shape}")
        self._anchor(t0_s)
        fs = self.params.fs_hz
        assert self._t_origin is not None
        t = self._t_origin + (self._count + np.arange(x.size)) / fs
        self._count += x.size
        if self.params.subtract_stimulation and x.size:  # off: pulses ignored, no work
            if pulses is not None:
                self._artifacts.add_pulses(pulses)
            x = self._artifacts.update(x, float(t[0]))
        valid = self._valid_samples(x)
        power = np.full(x.size, np.nan)
        ref = np.full(x.size, np.nan)
        held = np.ones(x.size, dtype=bool)
        for a, b in _runs(valid):
            if self._in_gap or a > 0:  # invalid samples before this run: a gap
                self._restart(float(t[a]))
            held[a:b] = t[a:b] < self._hold_until
            y = self._notch(x[a:b])
            power[a:b] = self._main.update(y)
            if self._ref is not None:
                ref[a:b] = self._ref.update(y)
            elif self._ref_in_main:
                assert isinstance(self._main, StreamingDiscriminant)
                assert self.params.reference_band_hz is not None
                ref[a:b] = self._main.last_power(self.params.reference_band_hz)
            self._in_gap = b < x.size
        if x.size and not valid[-1]:
            self._in_gap = True
        trip = valid & (ref > self.params.gate_threshold)
        gated = hold_after(t, trip, self.params.gate_hold_s, self._last_gated_s) & valid
        if trip.any():
            self._last_gated_s = float(t[np.flatnonzero(trip)[-1]])
        usable = valid & ~gated & ~held
        above = usable & (power > self.params.threshold)
        events, self._state = switch_events(t, above, self.params.dwell_s,
                                            self.params.refractory_s, self._state)
        return DetectorOutput(events, t, power, usable, gated, ref)

    def _anchor(self, t0_s: float | None) -> None:
        if self._t_origin is None:
            self._t_origin = 0.0 if t0_s is None else float(t0_s)
            return
        expected = self._t_origin + self._count / self.params.fs_hz
        if t0_s is not None and abs(t0_s - expected) > 0.5 / self.params.fs_hz:
            # a chunk that does not continue the previous one: a gap, re-anchor on it
            self._t_origin, self._count = float(t0_s), 0
            self._in_gap = True
            self._flat_run, self._last_x = 0, None

    def _valid_samples(self, x: Array) -> NDArray[np.bool_]:
        finite = np.isfinite(x)
        if x.size == 0:
            return finite
        prev = np.concatenate(([np.nan if self._last_x is None else self._last_x], x[:-1]))
        same = finite & (x == prev)
        self._last_x = float(x[-1]) if finite[-1] else None
        if not same.any():  # the usual chunk: no repeated sample, no flat line
            self._flat_run = 0
            return finite
        run = _run_lengths(same, self._flat_run)
        self._flat_run = int(run[-1])
        return finite & (run + 1 < self._flat_n)

    def _restart(self, t_s: float) -> None:
        self._notch.reset()
        self._main.reset()
        if self._ref is not None:
            self._ref.reset()
        self._hold_until = t_s + self._settle_s


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Return the [start, stop) index pairs of the True runs of ``mask``."""
    if mask.all():
        return [(0, mask.size)] if mask.size else []
    edges = np.diff(mask.astype(np.int8), prepend=np.int8(0), append=np.int8(0))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(),
                    strict=True))


def _run_lengths(same: NDArray[np.bool_], carry: int) -> NDArray[np.int64]:
    """Length of the current run of True ending at each sample (``carry`` before the chunk)."""
    idx = np.arange(same.size)
    reset_at = np.where(~same, idx, -1)
    last_reset = np.maximum.accumulate(reset_at)
    run = idx - last_reset
    run[last_reset < 0] += carry
    return np.where(same, run, 0)
