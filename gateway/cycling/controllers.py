"""Cycling controllers behind one interface, and the registry ``controller_next`` walks.

A controller turns crank state into one normalised stimulation level in [0, 1]; the
:class:`~gateway.cycling.pattern.StimPattern` spreads it over the channels by crank angle and
the patient's profile turns it into mA and us. Controllers are step functions of the time they
are given (no clock of their own). ``mode.intensity`` is the level itself for ``open_loop`` and
the ceiling of the level for closed-loop controllers (the clinician's "not stronger than").

- ``rise``: seed 000's RISE cadence tracking (:mod:`gateway.cycling.rise`), re-based on every
  start and target change so that the desired cadence ramps (4 s) from the present cadence.
- ``open_loop``: a constant level (the classic fixed-pattern FES cycling).
- ``pid``: PID on the cadence error, the baseline.
- ``fuzzy`` (:mod:`gateway.cycling.fuzzy`, seed 002) and ``c2c``, ``c2c_fixed``, ``c2c_pid``
  (:mod:`gateway.cycling.c2c`, seed 001 adapted to cycling) decide per channel.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from gateway.cycling.pattern import StimPattern
from gateway.cycling.rise import U_SATURATION, RiseController, RiseGains, desired_angle

__all__ = ["CyclingController", "Mode", "OpenLoop", "PidCadence", "RiseCycling"]

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True)
class Mode:
    """What the patient selected: controller, cadence target [rpm] and intensity [0, 1]."""

    controller: str = "rise"
    cadence_target_rpm: float = 48.0
    intensity: float = 0.5

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (the ``mode`` field of ``state`` and ``controller``)."""
        return {"controller": self.controller, "cadence_target_rpm": self.cadence_target_rpm,
                "intensity": self.intensity}


class CyclingController(ABC):
    """A cycling control law at the control rate.

    Scalar controllers implement :meth:`step` (one level, spread over the channels by the
    crank-angle pattern); pattern-free ones (seed 002's allocation, cycle-to-cycle) override
    :meth:`intensities` and return a level per channel.
    """

    name = "controller"

    def finite(self) -> bool:
        """Whether every number the controller holds is finite (a NaN state is a fault).

        Looks at the instance's attributes one level deep (numbers, numpy arrays, sequences
        and mappings of numbers, and the attributes of held objects such as RISE's state).
        """
        return _all_finite(vars(self), depth=2)

    @abstractmethod
    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Start afresh at time ``t_s`` [s] from the present crank state."""

    @abstractmethod
    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the stimulation level in [0, 1] at ``t_s`` [s]."""

    def intensities(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
                    mode: Mode, pattern: StimPattern) -> dict[int, float]:
        """Return the intensity in [0, 1] of every channel of ``pattern`` at ``t_s`` [s]."""
        level = self.step(t_s, angle_rad, cadence_rad_s, dt_s, mode)
        return {ch: level * w for ch, w in pattern.weights(angle_rad, cadence_rad_s).items()}


def _all_finite(value: Any, depth: int) -> bool:
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return True
    if isinstance(value, int | float):
        return math.isfinite(value)
    if isinstance(value, np.ndarray):
        return value.dtype.kind not in "fc" or bool(np.all(np.isfinite(value)))
    if depth <= 0:
        return True
    if isinstance(value, dict):
        return all(_all_finite(v, depth - 1) for v in value.values())
    if isinstance(value, list | tuple):
        return all(_all_finite(v, depth - 1) for v in value[:64])
    if hasattr(value, "__dict__") and not isinstance(value, type):
        return _all_finite(vars(value), depth - 1)
    return True


class OpenLoop(CyclingController):
    """A constant level: ``mode.intensity``."""

    name = "open_loop"

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Nothing to forget."""

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return ``mode.intensity`` clipped to [0, 1]."""
        return min(max(mode.intensity, 0.0), 1.0)


class PidCadence(CyclingController):
    """PID on the cadence error [rpm] (the baseline everyone knows), with anti-windup.

    level = kp e + ki integral(e) + kd de/dt, e = target - forward cadence [rpm]; the derivative
    is of the filtered measurement (no kick on a target change); the integrator stops while the
    output is saturated in the direction of the error. Gains from a scan on the reference subject
    (docs/results/controllers.md).
    """

    name = "pid"

    def __init__(self, kp: float = 0.02, ki: float = 0.02, kd: float = 0.0,
                 derivative_tau_s: float = 0.1) -> None:
        self.kp, self.ki, self.kd, self.tau = kp, ki, kd, derivative_tau_s
        self._integral = 0.0
        self._filtered: float | None = None

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Forget the integrator and the derivative filter."""
        self._integral, self._filtered = 0.0, None

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the level for the present cadence."""
        rpm = -cadence_rad_s * RPM_PER_RAD_S
        e = mode.cadence_target_rpm - rpm
        prev = rpm if self._filtered is None else self._filtered
        a = dt_s / (self.tau + dt_s) if dt_s > 0 else 1.0
        self._filtered = prev + a * (rpm - prev)
        d = -(self._filtered - prev) / dt_s if dt_s > 0 else 0.0
        ceiling = min(max(mode.intensity, 0.0), 1.0)
        raw = self.kp * e + self.ki * (self._integral + e * dt_s) + self.kd * d
        if not ((raw >= ceiling and e > 0) or (raw <= 0.0 and e < 0)):
            self._integral += e * dt_s
        return min(max(self.kp * e + self.ki * self._integral + self.kd * d, 0.0), ceiling)


class RiseCycling(CyclingController):
    """RISE cadence tracking; level = clip(u / u_saturation) capped by ``mode.intensity``.

    The crank angle arrives wrapped to [0, 2 pi); RISE needs it continuous, so it is unwrapped
    here (steps of less than half a turn per control period, i.e. below 800 rpm at 40 Hz).
    The desired angle is dragged along when the crank is more than ``max_angle_error_rad``
    behind or ahead (a start-up assist, a pause, a stall): seed 000's law tracks an angle, and
    a patient who lost half a revolution must not be driven to win it back.
    """

    name = "rise"

    def __init__(self, gains: RiseGains = RiseGains(), max_angle_error_rad: float = 1.0) -> None:
        self.gains = gains
        self.max_angle_error_rad = max_angle_error_rad
        self._law: RiseController | None = None
        self._t0_s = 0.0
        self._target_rpm: float | None = None
        self._last_wrapped: float | None = None
        self._turns = 0

    def _unwrap(self, angle_rad: float) -> float:
        if self._last_wrapped is not None:
            d = angle_rad - self._last_wrapped
            if d > math.pi:
                self._turns -= 1
            elif d < -math.pi:
                self._turns += 1
        self._last_wrapped = angle_rad
        return angle_rad + 2.0 * math.pi * self._turns

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Re-base the desired trajectory at the present angle and cadence."""
        self._last_wrapped, self._turns = None, 0
        q = self._unwrap(angle_rad)
        self._t0_s = t_s
        self._target_rpm = mode.cadence_target_rpm
        self._law = RiseController(self.gains, q0_rad=q,
                                   target_rad_s=-mode.cadence_target_rpm / RPM_PER_RAD_S,
                                   start_rad_s=cadence_rad_s)

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the level; a new cadence target re-bases the trajectory first."""
        if self._law is None or mode.cadence_target_rpm != self._target_rpm:
            self.reset(t_s, angle_rad, cadence_rad_s, mode)
        assert self._law is not None
        q = self._unwrap(angle_rad)
        law, t = self._law, t_s - self._t0_s
        e1 = desired_angle(t, law.q0_rad, law.target_rad_s, law.start_rad_s) - q
        if abs(e1) > self.max_angle_error_rad:  # drag the reference: never chase lost turns
            law.q0_rad -= e1 - math.copysign(self.max_angle_error_rad, e1)
        u = law.step(t, q, cadence_rad_s, dt_s)
        level = min(max(u, 0.0), U_SATURATION) / U_SATURATION
        return min(level, max(mode.intensity, 0.0))
