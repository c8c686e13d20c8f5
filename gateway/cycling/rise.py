"""RISE controller of seed 000 (eq. 51-55; Kawai et al. 2019).

    e1 = qd - q,  e2 = e1' + alpha1 e1,
    u  = -(ks + 1)(e2 - e2(0)) - nu,  nu' = (ks + 1) alpha2 e2 + beta sgn(e2).

The desired cadence of eq. 55, qd'(t) = -5.0265 (1 - exp(-t / 4)) rad/s (48 rpm, backwards sign
as the seed), is :func:`desired_cadence`; the gateway also ramps from a non-zero cadence when the
patient changes the target while pedalling (``start_rad_s``). The controller is a pure step
function of the time, the measured state and its own state; it holds no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["U_SATURATION", "RiseController", "RiseGains", "RiseState", "desired_angle",
           "desired_cadence"]

TARGET_RAD_S = -5.0265
"""Seed 000 eq. 55: 48 rpm, negative = forward pedalling."""
RAMP_S = 4.0
U_SATURATION = 0.5
"""Seed input u at which stimulation reaches saturation (normalised intensity 1)."""


def desired_cadence(t_s: float, target_rad_s: float = TARGET_RAD_S,
                    start_rad_s: float = 0.0) -> float:
    """Return qd'(t) [rad/s]: eq. 55, ramping from ``start_rad_s`` (0 in the seed).

    Parameters
    ----------
    t_s : float
        Time since the start [s].
    target_rad_s : float
        Target cadence [rad/s].
    start_rad_s : float
        Cadence at the start [rad/s].

    Returns
    -------
    float
        The desired cadence [rad/s].
    """
    return target_rad_s + (start_rad_s - target_rad_s) * math.exp(-t_s / RAMP_S)


def desired_angle(t_s: float, q0_rad: float = 0.0, target_rad_s: float = TARGET_RAD_S,
                  start_rad_s: float = 0.0) -> float:
    """Return qd(t) [rad], the integral of :func:`desired_cadence` from ``q0_rad``.

    Parameters
    ----------
    t_s : float
        Time since the start [s].
    q0_rad : float
        Crank angle at the start [rad].
    target_rad_s : float
        Target cadence [rad/s].
    start_rad_s : float
        Cadence at the start [rad/s].

    Returns
    -------
    float
        The desired crank angle [rad] (not wrapped).
    """
    return (q0_rad + target_rad_s * t_s
            + (start_rad_s - target_rad_s) * RAMP_S * (1.0 - math.exp(-t_s / RAMP_S)))


@dataclass(frozen=True)
class RiseGains:
    """RISE gains; the seed gives none (chosen in docs/results/plant.md)."""

    ks: float = 3.0
    alpha1: float = 2.0
    alpha2: float = 1.0
    beta: float = 0.05


@dataclass(frozen=True)
class RiseState:
    """Integrator state nu and the initial filtered error e2(0)."""

    nu: float = 0.0
    e2_0: float | None = None


class RiseController:
    """The RISE law as a step function at the control rate."""

    def __init__(self, gains: RiseGains = RiseGains(), *, q0_rad: float = 0.0,
                 target_rad_s: float = TARGET_RAD_S, start_rad_s: float = 0.0) -> None:
        self.gains = gains
        self.q0_rad = q0_rad
        self.target_rad_s = target_rad_s
        self.start_rad_s = start_rad_s
        self.state = RiseState()

    def reset(self) -> None:
        """Forget the integrator."""
        self.state = RiseState()

    def step(self, t_s: float, q_rad: float, dq_rad_s: float, dt_s: float) -> float:
        """Return the control input u at time ``t_s`` and advance nu by ``dt_s``.

        Parameters
        ----------
        t_s : float
            Time since the start [s].
        q_rad : float
            Crank angle [rad] (unwrapped).
        dq_rad_s : float
            Cadence [rad/s].
        dt_s : float
            Step [s].

        Returns
        -------
        float
            The control input u (the stimulation level before saturation).
        """
        g = self.gains
        e1 = desired_angle(t_s, self.q0_rad, self.target_rad_s, self.start_rad_s) - q_rad
        de1 = desired_cadence(t_s, self.target_rad_s, self.start_rad_s) - dq_rad_s
        e2 = de1 + g.alpha1 * e1
        e2_0 = e2 if self.state.e2_0 is None else self.state.e2_0
        u = -(g.ks + 1.0) * (e2 - e2_0) - self.state.nu
        nu = self.state.nu + dt_s * ((g.ks + 1.0) * g.alpha2 * e2 + g.beta * math.copysign(1.0, e2))
        self.state = RiseState(nu, e2_0)
        return u

    def track(self, u: float, u_applied: float, dt_s: float, tracking_s: float) -> None:
        """Back-calculation: move nu so that u follows ``u_applied`` (time constant [s]).

        Parameters
        ----------
        u : float
            The input the law computed.
        u_applied : float
            The input that was applied (clipped by the controller or limited by the guard).
        dt_s : float
            The step's period [s].
        tracking_s : float
            Tracking time constant [s].
        """
        if u != u_applied:
            self.state = RiseState(self.state.nu + (u - u_applied) * dt_s / tracking_s,
                                   self.state.e2_0)
