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
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from gateway.cycling.pattern import StimPattern
from gateway.cycling.rise import (
    U_SATURATION,
    RiseController,
    RiseGains,
    RiseState,
    desired_angle,
)

__all__ = ["CyclingController", "Mode", "OpenLoop", "PidCadence", "RiseCycling"]

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
SUSTAINED_SHORTFALL = 0.15
"""Smoothed shortfall of the applied level (of 1) above which the guard is holding it back."""
GATING_SETTLE_STEPS = 4
"""Steps after a channel enters its arc before its applied intensity is tracked (the guard's
gating ramp takes 3 pulses, ``StimLimits.gating_ramp_pulses``)."""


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

    **What was applied.** The safety guard may give less than was asked (its 10 mA/s slew,
    the gating ramp, burst, duty and stall rules, a stop). After every step the caller hands
    the applied intensities back with :meth:`observe` (the session and the simulator both do,
    from the guard's command through :meth:`gateway.profile.StimProfile.intensities_of`);
    :meth:`track` then receives the applied level against the level asked, and each
    controller's integrators follow what came (back-calculation), not what was asked.

    **Handover.** :meth:`handover` re-bases a running controller on the present crank state
    while keeping its integrators (an ergometer's start-up motor letting go, a resume, a new
    cadence target): no bump, no restart from 0 mA.
    """

    name = "controller"
    tracking_s = 0.5
    """Back-calculation time constant [s]: how fast an integrator follows the applied output."""

    def finite(self) -> bool:
        """Whether every number the controller holds is finite (a NaN state is a fault).

        Looks at the instance's attributes one level deep (numbers, numpy arrays, sequences
        and mappings of numbers, and the attributes of held objects such as RISE's state).
        """
        return _all_finite(vars(self), depth=2)

    @abstractmethod
    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Start afresh at time ``t_s`` [s] from the present crank state.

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

    def handover(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Re-base on the present crank state, keeping the integrators (default: nothing).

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
        return None

    @abstractmethod
    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the stimulation level in [0, 1] at ``t_s`` [s].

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

        Returns
        -------
        float
            The stimulation level in [0, 1].
        """

    def intensities(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
                    mode: Mode, pattern: StimPattern) -> dict[int, float]:
        """Return the intensity in [0, 1] of every channel of ``pattern`` at ``t_s`` [s].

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
        asked = {ch: level * w for ch, w in pattern.weights(angle_rad, cadence_rad_s).items()}
        self._asked = (level, asked, dt_s)
        return asked

    def observe(self, applied: Mapping[int, float]) -> None:
        """Take the intensities in [0, 1] the guard let through for the last step's request.

        Parameters
        ----------
        applied : mapping of int to float
            Channel -> applied intensity in [0, 1] (a missing channel: 0).

        Notes
        -----
        The applied *level* of a scalar controller is its asked level scaled by the share of
        the asked intensity that came through, over the channels its pattern has had on for
        more than :data:`GATING_SETTLE_STEPS` steps (a channel entering its arc is ramped up
        by the guard over a few pulses by design: that is not a limit to track); a step with
        no such channel tells nothing and is not tracked.
        """
        last = getattr(self, "_asked", None)
        if last is None:
            return
        level, asked, dt_s = last
        runs: dict[int, int] = getattr(self, "_on_steps", {})
        self._on_steps = {ch: runs.get(ch, 0) + 1 for ch, a in asked.items() if a > 1e-9}
        on = [ch for ch, n in self._on_steps.items() if n > GATING_SETTLE_STEPS]
        if not on:
            return
        share = sum(min(max(applied.get(ch, 0.0), 0.0), 1.0) for ch in on) / sum(
            asked[ch] for ch in on)
        self.track(level * min(share, 1.0), level, dt_s)

    def identification(self) -> dict[str, Any] | None:
        """Return what an identification run measured, once it has (default: ``None``).

        Returns
        -------
        dict or None
            JSON-ready, with the patient's gains under ``gains``
            (:meth:`gateway.cycling.identify.Identification.as_dict`).
        """
        return None

    def track(self, applied_level: float, asked_level: float, dt_s: float) -> None:
        """Follow the applied level in [0, 1] against the asked one (default: nothing).

        Parameters
        ----------
        applied_level : float
            The level that came through the guard, in [0, 1].
        asked_level : float
            The level the last :meth:`step` returned, in [0, 1].
        dt_s : float
            That step's period [s].
        """
        return None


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
        """Nothing to forget.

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

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return ``mode.intensity`` clipped to [0, 1].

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

        Returns
        -------
        float
            The stimulation level in [0, 1].
        """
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
        self._shortfall = 0.0
        self._last_increment = 0.0

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Forget the integrator and the derivative filter.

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
        self._integral, self._filtered = 0.0, None
        self._shortfall, self._last_increment = 0.0, 0.0

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the level for the present cadence.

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

        Returns
        -------
        float
            The stimulation level in [0, 1].
        """
        rpm = -cadence_rad_s * RPM_PER_RAD_S
        e = mode.cadence_target_rpm - rpm
        prev = rpm if self._filtered is None else self._filtered
        a = dt_s / (self.tau + dt_s) if dt_s > 0 else 1.0
        self._filtered = prev + a * (rpm - prev)
        d = -(self._filtered - prev) / dt_s if dt_s > 0 else 0.0
        ceiling = min(max(mode.intensity, 0.0), 1.0)
        raw = self.kp * e + self.ki * (self._integral + e * dt_s) + self.kd * d
        self._last_increment = 0.0
        if not ((raw >= ceiling and e > 0) or (raw <= 0.0 and e < 0)):
            self._last_increment = e * dt_s
            self._integral += self._last_increment
        return min(max(self.kp * e + self.ki * self._integral + self.kd * d, 0.0), ceiling)

    def preload(self, level: float) -> None:
        """Set the integrator so that the output at zero error is ``level`` [of 1].

        Parameters
        ----------
        level : float
            The level to go on from (another controller's last output), in [0, 1].
        """
        self._integral = min(max(level, 0.0), 1.0) / self.ki if self.ki > 0 else 0.0

    def track(self, applied_level: float, asked_level: float, dt_s: float) -> None:
        """Conditional integration: no integral growth while the guard holds the level back.

        The shortfall is smoothed over :attr:`tracking_s` first: the slew limit clips the
        ripple of every revolution's rising half, which is not windup (tracking it would bias
        the integral low); a shortfall that lasts (the guard's start-up ramp, a burst or stall
        stop, a ceiling) freezes the integral's growth.

        Parameters
        ----------
        applied_level : float
            The level that came through the guard, in [0, 1].
        asked_level : float
            The level the last :meth:`step` returned, in [0, 1].
        dt_s : float
            That step's period [s].
        """
        a = min(dt_s / self.tracking_s, 1.0)
        self._shortfall += a * (max(asked_level - applied_level, 0.0) - self._shortfall)
        if self._shortfall > SUSTAINED_SHORTFALL and self._last_increment > 0:
            self._integral -= self._last_increment
            self._last_increment = 0.0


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
        self._u_out = 0.0
        self.last_input = 0.0
        """The law's input u before clipping (seed units; saturation at ``U_SATURATION``)."""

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
        """Re-base the desired trajectory at the present angle and cadence.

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
        self._last_wrapped, self._turns = None, 0
        q = self._unwrap(angle_rad)
        self._t0_s = t_s
        self._target_rpm = mode.cadence_target_rpm
        self._law = RiseController(self.gains, q0_rad=q,
                                   target_rad_s=-mode.cadence_target_rpm / RPM_PER_RAD_S,
                                   start_rad_s=cadence_rad_s)

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the level; a new cadence target re-bases the trajectory first.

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

        Returns
        -------
        float
            The stimulation level in [0, 1].
        """
        if self._law is None:
            self.reset(t_s, angle_rad, cadence_rad_s, mode)
        elif mode.cadence_target_rpm != self._target_rpm:
            self.handover(t_s, angle_rad, cadence_rad_s, mode)
        assert self._law is not None
        q = self._unwrap(angle_rad)
        law, t = self._law, t_s - self._t0_s
        e1 = desired_angle(t, law.q0_rad, law.target_rad_s, law.start_rad_s) - q
        if abs(e1) > self.max_angle_error_rad:  # drag the reference: never chase lost turns
            law.q0_rad -= e1 - math.copysign(self.max_angle_error_rad, e1)
        u = law.step(t, q, cadence_rad_s, dt_s)
        self.last_input = u
        ceiling = min(max(mode.intensity, 0.0), 1.0) * U_SATURATION
        u_out = min(max(u, 0.0), ceiling)  # stimulation cannot brake, nor exceed the ceiling
        law.track(u, u_out, dt_s, self.tracking_s)
        self._u_out = u_out
        return u_out / U_SATURATION

    def track(self, applied_level: float, asked_level: float, dt_s: float) -> None:
        """Back-calculation of nu towards the input the guard let through.

        Parameters
        ----------
        applied_level : float
            The level that came through the guard, in [0, 1].
        asked_level : float
            The level the last :meth:`step` returned, in [0, 1].
        dt_s : float
            That step's period [s].
        """
        if self._law is not None and applied_level < asked_level:
            self._law.track(self._u_out, applied_level * U_SATURATION, dt_s, self.tracking_s)

    def handover(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Re-base the desired trajectory on the present angle and cadence, keeping nu.

        The proportional part restarts at the present error (``e2(0)`` re-based), so the input
        goes on from what it was: no bump when the motor lets go, at a resume, or at a new
        target.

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
        law = self._law
        if law is None:
            self.reset(t_s, angle_rad, cadence_rad_s, mode)
            return
        u_now, nu = self._u_out, law.state.nu
        self.reset(t_s, angle_rad, cadence_rad_s, mode)
        assert self._law is not None
        # e2 starts at 0 on the new trajectory: u = (ks + 1) e2(0) - nu = u_now
        self._law.state = RiseState(nu, (u_now + nu) / (self.gains.ks + 1.0))
