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

from eog.classify import GazeCalibrator
from eog.deblink import remove_blink
from eog.directions import Direction, GazeClass, Size
from eog.dsp import SEED_LOWPASS_HZ, EOGFilter, SpeedFilter, speed
from eog.features import LAMBDA, WINDOW_S, Excursion, excursion, saccade_onsets
from eog.stim_cancel import PulseCanceller
from gateway.stim_template import Pulses
from safety.errors import SignalError

__all__ = ["GazeCommand", "GazeDetector", "Mode"]

Array = NDArray[np.float64]
RETURN_WINDOW_S = 4.0
"""An opposite excursion this soon after a command is its return to centre [s]."""
STEP_RISE_S = 0.008
"""An excursion that covers its amplitude faster than this at its steepest sample is a step of
the recording (an epoch seam of a baseline-corrected set, an electrode pop), not an eye
movement: amplitude over peak speed is 10 ms and more for a saccade (main sequence: 2.2 ms/deg
+ 21 ms, peak speed about twice the mean) and 25 ms and more for a blink. The filter's own step
time counts in it (12 ms at 128 Hz, 6 ms at 250 Hz, 4 ms at 500 Hz), so below about 200 Hz
nothing is a step [s]."""
BUFFER_S = 3.0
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
        self._lambda = LAMBDA  # not the calibration's cue-based one (eog.classify)
        self.reset()

    def reset(self) -> None:
        """Forget all history."""
        self._filter = EOGFilter(self.fs_hz, dc_coupled=self.cal.dc_coupled,
                                 mains_hz=getattr(self.cal, "mains_hz_", ()),
                                 lowpass_hz=getattr(self.cal, "lowpass_hz", SEED_LOWPASS_HZ))
        self._cancel = PulseCanceller(self.fs_hz, self._filter.sos)
        self._speed = SpeedFilter(self.fs_hz)
        self._buf = np.zeros((2, 0))
        self._buf_start = 0
        self._count = 0
        self._t_origin: float | None = None
        self._noise2 = (self.cal.noise_ * self.fs_hz / self.cal.fs_hz_) ** 2
        self._mode = Mode.IDLE
        self._pending = 0
        self._decide_at = 0
        self._hold_until = 0
        self._after_blink_until = -1
        self._await: tuple[float, float, float] | None = None  # (h, v, until_s)
        self.muted_ = 0
        """Commands not issued: decided while stimulated before the canceller had weights."""
        self.steps_ = 0
        """Excursions not issued: steps of the recording (:data:`STEP_RISE_S`)."""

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
        edges = saccade_onsets(speed(self._buf[:, lo:end], self.fs_hz), thr,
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
        if self.cal.blink_.is_blink(e):
            return self._blink(e, g, thr)
        return self._issue(e, g)

    def _remove(self, e: Excursion, end: int) -> None:
        cleaned, _ = remove_blink(self._buf[:, :end], self.fs_hz, e.peak_index,
                                  self.cal.template_, self.cal.tau_s_)
        self._buf[:, :end] = cleaned
        peak_g = e.peak_index + self._buf_start
        self._hold_until = max(self._hold_until, peak_g + round(0.3 * self.fs_hz))
        self._after_blink_until = peak_g + round(0.7 * self.fs_hz)

    def _blink(self, e: Excursion, g: int, thr: float) -> GazeCommand | None:
        """Remove the blink in the buffer, then look for a saccade hidden under it."""
        end = g - self._buf_start + 1
        self._remove(e, end)
        cleaned = self._buf[:, :end]
        lo = max(0, e.onset_index - round(0.3 * self.fs_hz))
        seg = cleaned[:, lo:end]
        hidden = saccade_onsets(speed(seg, self.fs_hz), thr, round(0.08 * self.fs_hz)) + lo
        for o in hidden.tolist():
            if o + self._w < end:
                return self._issue(excursion(cleaned, self.fs_hz, o), g)
            self._mode, self._pending = Mode.MEASURE, o + self._buf_start
            self._decide_at = self._pending + self._w
            return None
        return None

    def _issue(self, e: Excursion, g: int) -> GazeCommand | None:
        t = self._t(g)
        if self._is_step(e):
            self.steps_ += 1
            return None
        after_blink = e.onset_index + self._buf_start <= self._after_blink_until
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

    def _is_step(self, e: Excursion) -> bool:
        """Whether ``e`` covers its amplitude faster than an eye can (:data:`STEP_RISE_S`)."""
        lo = max(0, e.onset_index - 3)
        hi = min(self._buf.shape[1], e.onset_index + round(0.15 * self.fs_hz))
        if hi - lo < 2 or e.peak_norm <= 0:
            return False
        steepest = float(np.hypot(*np.diff(self._buf[:, lo:hi], axis=1)).max())
        return steepest * self.fs_hz * STEP_RISE_S > e.peak_norm


def _opposite(a: tuple[float, float], b: tuple[float, float]) -> bool:
    na, nb = math.hypot(*a), math.hypot(*b)
    if na == 0 or nb == 0:
        return False
    return (a[0] * b[0] + a[1] * b[1]) / (na * nb) < -0.5


def _command(gaze: GazeClass, t_s: float, onset_s: float) -> GazeCommand:
    return GazeCommand(round(t_s, 6), round(onset_s, 6), gaze.direction, gaze.size)
