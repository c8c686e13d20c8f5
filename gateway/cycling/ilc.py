"""``pid_ilc``: the PID with each channel's level learned revolution by revolution.

Through the profile and the guard the PID's cadence error is almost all *ripple*: the
cadence rises and falls twice per revolution (each leg's gravity and muscle arcs), the same
at every turn (3.65 of the reference subject's 3.68 rpm RMS are locked to the crank angle).
Feedback at the control rate cannot take it out: the muscles answer 0.26 s late and the guard
lets a channel's set-point rise by only 10 mA/s. What the guard does let change is *which
channel* is stronger: each channel stimulates in its own crank-angle arc, so a constant
offset per channel shapes the torque over the revolution without ever moving a set-point
fast. Iterative learning control (Arimoto 1984) learns those offsets from the repeating error:
after every revolution

    offset[c] += gain * mean over c's arc of Q(e)[b - lead]

where ``e`` is last revolution's cadence error per crank-angle bin, ``Q`` a circular smoothing
(the learning filter that keeps the update robust) and ``lead`` the bins by which the torque
has to come *before* the error it corrects (activation and the crank's inertia). The offsets
are centred (the PID's integrator keeps the mean level) and bounded (``OFFSET_MAX``); the guard
still limits everything that is applied.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from gateway.cycling.controllers import RPM_PER_RAD_S, Mode, PidCadence
from gateway.cycling.pattern import StimPattern

__all__ = ["BINS", "OFFSET_MAX", "PidChannelLearning"]

BINS = 36
"""Crank-angle bins of one revolution (10 degrees each)."""
OFFSET_MAX = 0.15
"""Largest offset of a channel's level [of 1]."""
LEARNING_GAIN = 0.05
"""Level per rpm of a revolution's mean error over the channel's arc, per revolution."""
LEAD_S = 0.5
"""The torque leads the error it corrects by this long [s] (90 degrees at 30 rpm).

``LEARNING_GAIN``, ``LEAD_S`` and ``OFFSET_MAX`` were chosen on the reference subject alone
(subject 0; a scan of 0.002-0.1, 0-180 degrees and 0.15-0.5, 60 s at 30 rpm; 0.3 and more
drive some subjects unstable) and measured on the population by the benchmark."""


class PidChannelLearning(PidCadence):
    """PID plus per-channel level offsets learned per revolution (module docstring).

    Parameters
    ----------
    learning_gain : float
        Level per rpm of last revolution's error, per revolution.
    lead_s : float
        How long before the error its torque acts [s] (activation and the crank's inertia);
        in bins at the revolution's mean cadence.
    smooth_bins : int
        Half-width of the circular moving average on the error (the learning filter).
    **pid : float
        The PID's gains (``kp``, ``ki``, ``kd``).
    """

    name = "pid_ilc"

    def __init__(self, learning_gain: float = LEARNING_GAIN, lead_s: float = LEAD_S,
                 smooth_bins: int = 2, **pid: float) -> None:
        super().__init__(**pid)
        self.learning_gain = learning_gain
        self.lead_s = lead_s
        self.smooth_bins = smooth_bins
        self.offsets: dict[int, float] = {}
        self._forget()

    def _forget(self) -> None:
        self._e = np.zeros(BINS)
        self._n = np.zeros(BINS)
        self._w: dict[int, NDArray[np.float64]] = {}
        self._last_bin: int | None = None
        self._travelled = 0
        self._t_start: float | None = None

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Forget the integrator, the derivative filter and what was learned.

        Parameters
        ----------
        t_s : float
            Time [s].
        angle_rad : float
            Right crank angle [rad], wrapped to [0, 2 pi).
        cadence_rad_s : float
            Crank angular velocity [rad/s] (negative = forward).
        mode : Mode
            The patient's mode (its cadence target [rpm] and intensity ceiling).
        """
        super().reset(t_s, angle_rad, cadence_rad_s, mode)
        self.offsets = {}
        self._forget()

    def intensities(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
                    mode: Mode, pattern: StimPattern) -> dict[int, float]:
        """Return each channel's intensity: (PID level + its offset) x its pattern weight.

        Parameters
        ----------
        t_s : float
            Time [s].
        angle_rad : float
            Right crank angle [rad], wrapped to [0, 2 pi).
        cadence_rad_s : float
            Crank angular velocity [rad/s] (negative = forward).
        dt_s : float
            The control period [s].
        mode : Mode
            The patient's mode (its cadence target [rpm] and intensity ceiling).
        pattern : StimPattern
            Which channel stimulates in which crank-angle arc.

        Returns
        -------
        dict of int to float
            Channel -> intensity in [0, 1].
        """
        level = self.step(t_s, angle_rad, cadence_rad_s, dt_s, mode)
        weights = pattern.weights(angle_rad, cadence_rad_s)
        b = int(angle_rad % (2.0 * math.pi) / (2.0 * math.pi) * BINS) % BINS
        self._learn(t_s, b, mode.cadence_target_rpm + cadence_rad_s * RPM_PER_RAD_S, weights)
        ceiling = min(max(mode.intensity, 0.0), 1.0)
        asked = {ch: min(max(level + self.offsets.get(ch, 0.0), 0.0), ceiling) * w
                 for ch, w in weights.items()}
        self._asked = (level, asked, dt_s)
        return asked

    def _learn(self, t_s: float, b: int, error_rpm: float, weights: dict[int, float]) -> None:
        """Collect the error and the channels per bin; after each revolution, learn."""
        if self._t_start is None:
            self._t_start = t_s
        if self._last_bin is not None and b != self._last_bin:
            step = (self._last_bin - b) % BINS  # forward pedalling: the angle decreases
            self._travelled += step if step < BINS // 2 else step - BINS
        self._last_bin = b
        self._e[b] += error_rpm
        self._n[b] += 1
        for ch, w in weights.items():
            self._w.setdefault(ch, np.zeros(BINS))[b] += w
        if self._travelled < BINS:
            return
        turn_s = t_s - self._t_start
        if np.all(self._n > 0) and turn_s > 0:
            self._update(round(self.lead_s / turn_s * BINS))
        self._forget()

    def _update(self, lead_bins: int) -> None:
        e = self._e / self._n
        k = self.smooth_bins
        q = np.mean([np.roll(e, s) for s in range(-k, k + 1)], axis=0)
        # the torque at bin j shows in the error `lead` bins further on (angles decrease)
        shifted = np.roll(q, lead_bins)
        shares = {ch: w / self._n for ch, w in self._w.items() if w.sum() > 0}
        new = {ch: self.offsets.get(ch, 0.0) + self.learning_gain * float(
            np.sum(share * shifted) / np.sum(share)) for ch, share in shares.items()}
        if not new:
            return
        spans = {ch: float(np.sum(share)) for ch, share in shares.items()}
        centre = sum(new[ch] * spans[ch] for ch in new) / sum(spans.values())
        self.offsets = {ch: min(max(v - centre, -OFFSET_MAX), OFFSET_MAX)
                        for ch, v in new.items()}
