"""Cue-free gaze commands: a streaming state machine over (H, V), time from a sample counter.

States: ``IDLE`` (fixation; the speed noise is tracked and the adaptive threshold is
``LAMBDA`` x the noise, whatever threshold the calibration chose for cued trials) and
``MEASURE`` (a saccade began; its excursion is decided ``WINDOW_S`` later, the decision floor
of ``domain.md``). At the decision:

- a blink is removed (:mod:`eog.deblink`) and a saccade hidden under it is looked for; the
  blink itself never becomes a command;
- an excursion smaller than the rest floor is ignored;
- an excursion opposite to the last command within ``RETURN_WINDOW_S`` is its return to
  centre: swallowed, so a look and its return are ONE command;
- anything else is classified by the calibration and issued as a :class:`GazeCommand`.

Every decision uses only samples up to the current one, so any chunking gives the same
commands (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from eog.blink import DEFAULT_FWHM_S
from eog.classify import GazeCalibrator
from eog.deblink import blink_span_s, fit_blink, subtract_blink
from eog.directions import Direction, GazeClass, Size
from eog.dsp import SEED_LOWPASS_HZ, SPEED_CUTOFF_HZ, EOGFilter, SpeedFilter, speed
from eog.features import LAMBDA, WINDOW_S, Excursion, excursion, saccade_onsets
from eog.steps import STEP_F, StepTest
from eog.stim_cancel import PulseCanceller
from gateway.recording import Recording
from gateway.stim_template import Pulses, chunk_pulses, recording_pulses
from safety.errors import SignalError

__all__ = ["GazeCommand", "GazeDetector", "Mode", "run_detector"]

Array = NDArray[np.float64]
RETURN_WINDOW_S = 4.0
"""An opposite excursion this soon after a command is its return to centre [s]."""
BUFFER_S = 3.0
AFTER_BLINK_S = 0.7
"""An excursion beginning this soon after a removed blink's peak must reach 70 % of the
smallest class (:meth:`eog.classify.GazeCalibrator.predict_excursion`), and is no command
when it is of the opposite polarity and shaped as a blink (what the template left of the
blink's fall; it begins where the blink's own window ends, about 0.45-0.5 s after the
peak) [s]."""
MIN_LOOK_S = 0.06
"""A look stays near its target: its norm's half-height width is at least its fixation
(0.1 s or more) plus its saccades, and about 0.16 s even when the AC coupling (tau 0.32 s)
takes a long fixation back. A narrower excursion (24 ms: the residue of a pulse artefact
during a blink storm) is a transient of the recording, not the eye [s]."""
START_S = 1.0
"""Nothing begins in the first second of a stream: the filter (mains notch included) and the
speed noise are still settling, and an excursion needs its baseline before it [s]."""
NOISE_TAU_S = 5.0


class Mode(Enum):
    """State of the detector."""

    IDLE = "idle"
    MEASURE = "measure"


@dataclass(frozen=True)
class GazeCommand:
    """One cue-free gaze command (``contracts.md``: ``t_s``, ``onset_s``, direction, size)."""

    t_s: float
    onset_s: float
    direction: Direction
    size: Size | None

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {"t_s": self.t_s, "onset_s": self.onset_s, "direction": self.direction.value,
                "size": self.size.value if self.size else None}


class GazeDetector:
    """The online detector built from a fitted :class:`GazeCalibrator`."""

    def __init__(self, calibration: GazeCalibrator, fs_hz: float | None = None) -> None:
        self.cal = calibration
        self.fs_hz = float(fs_hz if fs_hz is not None else calibration.fs_hz_)
        self._w = round(WINDOW_S * self.fs_hz)
        self._lambda = float(getattr(calibration, "saccade_lambda_", LAMBDA))  # the user's own
        self._cutoff_hz = float(getattr(calibration, "speed_cutoff_hz_", SPEED_CUTOFF_HZ))
        self.reset()

    def reset(self) -> None:
        """Forget all history."""
        self._filter = EOGFilter(self.fs_hz, dc_coupled=self.cal.dc_coupled,
                                 mains_hz=getattr(self.cal, "mains_hz_", ()),
                                 lowpass_hz=getattr(self.cal, "lowpass_hz", SEED_LOWPASS_HZ))
        self._cancel = PulseCanceller(self.fs_hz, self._filter.sos)
        self._steps = StepTest(self.fs_hz, self._filter.sos)
        self._speed = SpeedFilter(self.fs_hz, self._cutoff_hz)
        self._buf = np.zeros((2, 0))
        self._blinks: list[tuple[int, float, float]] = []  # removed: (peak sample, a_v, a_h)
        self._buf_start = 0
        self._count = 0
        self._t_origin: float | None = None
        self._noise2 = (self.cal.noise_ * self.fs_hz / self.cal.fs_hz_) ** 2
        self._mode = Mode.IDLE
        self._pending = 0
        self._decide_at = 0
        self._hold_until = round(START_S * self.fs_hz)
        self._blink_peak_g = -(10**12)  # the last removed blink's peak sample (none yet)
        self._await: tuple[float, float, float] | None = None  # (h, v, until_s)
        self.muted_ = 0
        """Commands not issued: decided while stimulated before the canceller had weights."""
        self.steps_ = 0
        """Excursions not issued: steps of the recording (:mod:`eog.steps`)."""

    def _t(self, g: int) -> float:
        assert self._t_origin is not None
        return self._t_origin + g / self.fs_hz

    def update(self, hv: Array, t0_s: float | None = None,
               pulses: Pulses | None = None) -> list[GazeCommand]:
        """Process a chunk of shape (2, n) [same units as the calibration]; return commands.

        Parameters
        ----------
        hv : ndarray, shape (2, n)
            The next chunk of H and V, in the calibration's units (uV or ADC units); NaN samples
            are held.
        t0_s : float or None
            Stream time of the chunk's first sample [s] (None: continues from the last chunk).
        pulses : Pulses, optional
            Stimulation pulses newly known (stream times [s], before the samples they reach):
            their artefacts are regressed out of the filtered EOG (:mod:`eog.stim_cancel`).

        Returns
        -------
        list of GazeCommand
            The commands decided in this chunk: decision time and saccade onset [s], direction,
            size.
        """
        x = np.asarray(hv, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] != 2:
            raise SignalError(f"EOG chunk must have shape (2, n), got {x.shape}")
        if self._t_origin is None:
            self._t_origin = 0.0 if t0_s is None else float(t0_s)
        if pulses is not None:
            self._cancel.add_pulses(pulses)
        y = self._cancel.update(self._filter.update(x), self._t(self._count))
        spd = self._speed.update(y)
        self._buf = np.concatenate([self._buf, y], axis=1)
        self._continue_blinks()
        out: list[GazeCommand] = []
        alpha = 1.0 / (NOISE_TAU_S * self.fs_hz)
        for j in range(x.shape[1]):
            g = self._count + j
            thr = self._lambda * math.sqrt(self._noise2)
            if self._mode is Mode.IDLE:
                if spd[j] > thr and g >= self._hold_until:
                    self._mode, self._pending = Mode.MEASURE, g
                    self._decide_at = g + self._w
                elif spd[j] <= thr:
                    self._noise2 += alpha * (spd[j] ** 2 - self._noise2)
            elif g >= self._decide_at:
                self._mode = Mode.IDLE
                onset = self._pending
                cmd = self._decide(g, thr)
                if cmd is None:
                    continue
                if self._cancel.learning_at(onset) or self._cancel.learning_at(g):
                    self.muted_ += 1
                else:
                    out.append(cmd)
        self._count += x.shape[1]
        self._trim()
        return out

    def _trim(self) -> None:
        keep = round(BUFFER_S * self.fs_hz)
        if self._buf.shape[1] > keep:
            cut = self._buf.shape[1] - keep
            self._buf = self._buf[:, cut:]
            self._buf_start += cut

    def _decide(self, g: int, thr: float) -> GazeCommand | None:
        """Decide the excursion that began at ``self._pending`` (now is sample ``g``).

        Blinks whose shape can be judged anywhere in the window are removed first; a rising
        edge too recent to judge postpones the decision (at most 1 s after the onset).
        """
        end = g - self._buf_start + 1
        onset = self._pending - self._buf_start
        lo = max(0, onset - round(0.3 * self.fs_hz))
        edges = saccade_onsets(speed(self._buf[:, lo:end], self.fs_hz, self._cutoff_hz), thr,
                               round(0.08 * self.fs_hz)) + lo
        late = [c for c in edges.tolist() if c > onset and c + self._w >= end]
        if late and g < self._pending + round(1.0 * self.fs_hz):
            self._mode = Mode.MEASURE
            self._decide_at = late[-1] + self._w + self._buf_start
            return None
        for c in edges.tolist():
            if c != onset and c + self._w < end:
                ec = excursion(self._buf[:, :end], self.fs_hz, c)
                if self.cal.blink_.is_blink(ec):
                    self._remove(ec, end)
        e = excursion(self._buf[:, :end], self.fs_hz, onset)
        if self._is_step(e):  # a step is never a blink
            return self._after_step(e, g, thr)
        if self.cal.blink_.is_blink(e):
            return self._blink(e, g, thr)
        return self._issue(e, g, thr)

    def _remove(self, e: Excursion, end: int) -> None:
        """Subtract the blink ``e`` (fitted on the samples before ``end``) and its tail."""
        a_v, a_h, _ = fit_blink(self._buf[:, :end], self.fs_hz, e.peak_index,
                                self.cal.template_, self.cal.tau_s_)
        peak_g = e.peak_index + self._buf_start
        self._subtract_blink(peak_g, a_v, a_h, self._buf_start)
        self._blinks.append((peak_g, a_v, a_h))
        self._hold_until = max(self._hold_until, peak_g + round(0.3 * self.fs_hz))
        self._blink_peak_g = max(self._blink_peak_g, peak_g)  # nested: the inner goes first

    def _subtract_blink(self, peak_g: int, a_v: float, a_h: float, from_g: int) -> None:
        """Subtract one removed blink from the buffered samples from ``from_g`` on."""
        subtract_blink(self._buf, self.fs_hz, peak_g - self._buf_start, (a_v, a_h),
                       self.cal.template_, self.cal.tau_s_, from_g - self._buf_start)

    def _continue_blinks(self) -> None:
        """Subtract the removed blinks' tails from the samples just appended."""
        span = round(blink_span_s(self.cal.tau_s_) * self.fs_hz) + 1
        self._blinks = [b for b in self._blinks if b[0] + span >= self._count]
        for peak_g, a_v, a_h in self._blinks:
            self._subtract_blink(peak_g, a_v, a_h, self._count)

    def _blink(self, e: Excursion, g: int, thr: float) -> GazeCommand | None:
        """Remove the blink in the buffer, then look for a saccade hidden under it."""
        end = g - self._buf_start + 1
        self._remove(e, end)
        cleaned = self._buf[:, :end]
        lo = max(0, e.onset_index - round(0.3 * self.fs_hz))
        seg = cleaned[:, lo:end]
        hidden = saccade_onsets(speed(seg, self.fs_hz, self._cutoff_hz), thr,
                                round(0.08 * self.fs_hz)) + lo
        for o in hidden.tolist():
            if o + self._w < end:
                return self._look(excursion(cleaned, self.fs_hz, o), g, thr)
            self._mode, self._pending = Mode.MEASURE, o + self._buf_start
            self._decide_at = self._pending + self._w
            return None
        return None

    def _look(self, e: Excursion, g: int, thr: float) -> GazeCommand | None:
        """Decide an excursion found inside another's window (under a blink, after a step)."""
        if self._is_step(e):
            return self._after_step(e, g, thr)
        return self._issue(e, g, thr)

    def _issue(self, e: Excursion, g: int, thr: float) -> GazeCommand | None:
        t = self._t(g)
        since_blink = e.onset_index + self._buf_start - self._blink_peak_g
        after_blink = since_blink <= round(AFTER_BLINK_S * self.fs_hz)
        if (after_blink and self.cal.blink_.is_return(e)
                and (e.fwhm_s < DEFAULT_FWHM_S or self.cal.blink_.has_blink_shape(e))):
            return None  # the removed blink's own fall: shaped as a blink, of its polarity
        if e.norm_fwhm_s < MIN_LOOK_S:
            return None
        if self._await is not None and t > self._await[2]:
            self._await = None
        if self._await is not None and _opposite(e.centroid, self._await[:2]):
            if e.peak_norm >= self.cal.min_norm_:
                self._await = None
            return None
        gaze = self.cal.predict_excursion(e, after_blink=after_blink)
        if gaze is None:
            return None
        self._await = (e.centroid_h, e.centroid_v, t + RETURN_WINDOW_S)
        return _command(gaze, t, self._t(e.onset_index + self._buf_start))

    def _after_step(self, e: Excursion, g: int, thr: float) -> GazeCommand | None:
        """Issue no command for a step, but one for an eye movement after it in the window."""
        self.steps_ += 1
        end = g - self._buf_start + 1
        lo = e.onset_index + round(0.08 * self.fs_hz)
        if lo >= end:
            return None
        later = saccade_onsets(speed(self._buf[:, lo:end], self.fs_hz, self._cutoff_hz), thr,
                               round(0.08 * self.fs_hz)) + lo
        for o in later.tolist():
            if o + self._w < end:
                return self._look(excursion(self._buf[:, :end], self.fs_hz, o), g, thr)
            self._mode, self._pending = Mode.MEASURE, o + self._buf_start
            self._decide_at = self._pending + self._w
            return None
        return None

    def _is_step(self, e: Excursion) -> bool:
        """Whether ``e``'s edge is a step of the recording, not an eye (:mod:`eog.steps`)."""
        return self._steps.f(self._buf, e.onset_index) > STEP_F


def run_detector(det: GazeDetector, rec: Recording, horizontal: str, vertical: str,
                 chunk_s: float = 0.032, pulses: Pulses | None = None) -> list[GazeCommand]:
    """Feed a recording to the cue-free detector in live-sized chunks, with its pulses.

    The recording's ``stim`` train annotations (if any) are given to the detector with the
    chunk where each pulse happens, as the gateway's ``stim`` messages are live.

    Parameters
    ----------
    det : GazeDetector
        A fresh cue-free detector.
    rec : Recording
        The EOG recording.
    horizontal : str
        Label of the horizontal channel.
    vertical : str
        Label of the vertical channel.
    chunk_s : float
        Chunk length [s] (as live).
    pulses : Pulses, optional
        Every pulse of the recording (None: those of its ``stim`` annotations).

    Returns
    -------
    list of GazeCommand
        The commands, in order.
    """
    hv = np.vstack([rec.channel(horizontal), rec.channel(vertical)])
    n = max(1, round(chunk_s * rec.fs_hz))
    if pulses is None:
        pulses = recording_pulses(rec)
    out: list[GazeCommand] = []
    for i in range(0, hv.shape[1], n):
        out.extend(det.update(hv[:, i:i + n], i / rec.fs_hz,
                              chunk_pulses(pulses, i, n, hv.shape[1], rec.fs_hz)))
    return out


def _opposite(a: tuple[float, float], b: tuple[float, float]) -> bool:
    na, nb = math.hypot(*a), math.hypot(*b)
    if na == 0 or nb == 0:
        return False
    return (a[0] * b[0] + a[1] * b[1]) / (na * nb) < -0.5


def _command(gaze: GazeClass, t_s: float, onset_s: float) -> GazeCommand:
    return GazeCommand(round(t_s, 6), round(onset_s, 6), gaze.direction, gaze.size)
