"""Seed 002 (Li, Hou et al.): adaptive fuzzy torque control, composite inner loop, allocation.

- Outer loop (eq. 11-17): a fuzzy system with product inference, singleton fuzzifier and
  centre-average defuzzifier, ``u_D = w^T xi(x)``, x = (e, e') the forward crank-angle tracking
  error and its rate, 8 rules (4 Gaussian sets on e x 2 on e'); Lyapunov-based adaptation
  ``w' = gamma e^T P b xi(x)`` with ``Lambda^T P + P Lambda = -Q``, ``Q = kq I`` (Table 1:
  gamma 100, k1 1, k2 10, kq 150), ``w`` projected onto ``|w| <= w_max`` (Wang 1994's
  projection: the seed states boundedness, not how). ``tau_d = u_D``. Table 1's note writes
  ``Lambda = [0, -k1; 1, -k2]``; read literally with x = (e, e') it gives ``P b = (-75, 15)``,
  an adaptation that *lowers* the torque when the crank falls behind. It is the transpose of the
  companion form of eq. 9 (``[0, 1; -k1, -k2]``, polynomial s^2 + 10 s + 1), which is used here
  (``P b = (75, 15)``).
- Inner loop (eq. 23-25): Han's tracking differentiator for tau_d and its derivatives,
  ``T_u = kg (kp e + ki int e + kd e') + b2 tau_d'' + b1 tau_d' + tau_d`` with e = tau_d -
  tau_r (Table 1: kg 200, kp 0.08, ki 1, kd 0.0016), then activation-delay compensation
  ``u = T_del T_u' + T_u``. tau_r is not measured on an ergometer: it is estimated from the
  commanded intensities through first-order activation (T_del) and the torque map.
- Allocation (eq. 26-29): ``T = u M / (M^T M)``, clipped to [0, t_max] (0.9), re-solved over
  the channels left free until nothing changes.

Choices the seed leaves open or that cycling patients need: the fuzzy inputs are limited to
the universe of discourse (beyond the outer sets every membership underflows and the output
would collapse to 0 exactly when the error is largest), and the reference angle is dragged
along when the crank is more than that behind or ahead (a patient who lost half a revolution
must not be driven to win it back); the inner integrator is bounded (``w_max`` of torque); the
torque asked of the muscles is never negative (the seed's allocation would brake with
antagonists; on an ergometer the load slows the crank, and braking contractions only fatigue
the patient).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gateway.cycling.controllers import RPM_PER_RAD_S, CyclingController, Mode
from gateway.cycling.pattern import StimPattern
from gateway.cycling.rise import RAMP_S
from gateway.cycling.torque_map import TorqueMap

__all__ = ["UNDER_THE_GUARD", "AdaptiveFuzzy", "FuzzyCycling", "FuzzyGains",
           "TrackingDifferentiator", "allocate"]

Array = NDArray[np.float64]


def allocate(u: float, gains: Array, t_max: float = 0.9, max_iter: int = 20) -> Array:
    """Min-norm intensities T >= 0 with ``gains . T = u``, clipped to [0, t_max], re-solved.

    Parameters
    ----------
    u : float
        Torque to produce [N m].
    gains : ndarray (n,)
        Torque of each channel at full intensity at this angle [N m].
    t_max : float
        Highest intensity of a channel, in [0, 1].
    max_iter : int
        Most re-solves after clipping.

    Returns
    -------
    ndarray (n,)
        The intensities, in [0, t_max].
    """
    t = np.zeros_like(gains)
    free = np.ones(gains.size, dtype=bool)
    for _ in range(max_iter):
        g = gains[free]
        rest = u - float(gains[~free] @ t[~free])
        norm = float(g @ g)
        if norm <= 1e-12:
            break
        t[free] = rest * g / norm
        low, high = t < 0.0, t > t_max
        if not (low | high).any():
            break
        t = np.clip(t, 0.0, t_max)
        free &= ~(low | high)
        if not free.any():
            break
    return np.clip(t, 0.0, t_max)


class TrackingDifferentiator:
    """Han's discrete tracking differentiator (fhan): x1 follows v, x2 ~ v', a ~ v''."""

    def __init__(self, r: float = 400.0) -> None:
        self.r = r
        self.x1: float | None = None
        self.x2 = 0.0
        self.accel = 0.0

    def reset(self) -> None:
        """Forget the state."""
        self.x1, self.x2, self.accel = None, 0.0, 0.0

    @staticmethod
    def fhan(x1: float, x2: float, r: float, h: float) -> float:
        """Han's time-optimal synthesis function.

        Parameters
        ----------
        x1 : float
            Tracking error of the value.
        x2 : float
            Its rate.
        r : float
            Speed factor (the largest acceleration).
        h : float
            Step [s].

        Returns
        -------
        float
            The acceleration to apply.
        """
        d = r * h
        d0 = h * d
        y = x1 + h * x2
        a0 = math.sqrt(d * d + 8.0 * r * abs(y))
        a = x2 + (a0 - d) / 2.0 * math.copysign(1.0, y) if abs(y) > d0 else x2 + y / h
        return -r * math.copysign(1.0, a) if abs(a) > d else -r * a / d

    def update(self, v: float, h: float) -> tuple[float, float, float]:
        """Track ``v`` over a step ``h`` [s]; return (value, rate, acceleration).

        Parameters
        ----------
        v : float
            The signal to track.
        h : float
            Step [s].

        Returns
        -------
        tuple of float
            The tracked value, its rate [1/s] and its acceleration [1/s^2].
        """
        if self.x1 is None:
            self.x1 = v
        if h <= 0:
            return self.x1, self.x2, self.accel
        self.accel = self.fhan(self.x1 - v, self.x2, self.r, h)
        self.x1 += h * self.x2
        self.x2 += h * self.accel
        return self.x1, self.x2, self.accel


@dataclass(frozen=True)
class FuzzyGains:
    """Table 1 of seed 002 plus what it leaves open (membership sets, bounds, T_del)."""

    gamma: float = 100.0
    k1: float = 1.0
    k2: float = 10.0
    kq: float = 150.0
    kg: float = 200.0
    kp: float = 0.08
    ki: float = 1.0
    kd: float = 0.0016
    b1: float = 0.0
    b2: float = 0.0
    t_del_s: float = 0.26
    t_max: float = 0.9
    w_max_Nm: float = 15.0
    e_centres_rad: tuple[float, ...] = (-1.0, -0.3, 0.3, 1.0)
    e_width_rad: float = 0.4
    de_centres_rad_s: tuple[float, ...] = (-2.0, 2.0)
    de_width_rad_s: float = 2.0
    rule_kp_Nm_per_rad: float = 0.0
    """Initial rules: each rule's torque starts at ``kp e_c + kd e'_c`` of its centre [N m/rad]
    (0: the seed's w(0) = 0)."""
    rule_kd_Nm_s_per_rad: float = 0.0
    """The rate part of the initial rules [N m s/rad]."""


UNDER_THE_GUARD = FuzzyGains(gamma=0.01, kg=20.0, w_max_Nm=8.0, rule_kp_Nm_per_rad=2.0,
                             rule_kd_Nm_s_per_rad=1.0)
"""The gains ``fuzzy`` runs with through the profile and the safety guard (issue 20).

Table 1's adaptation (gamma 100 with P b = (75, 15)) drives every weight to +/- w_max within
milliseconds of an error: tau_d is a +/- 15 N m relay, and the inner loop's kg = 200 asks
200-300 N m of muscles that give about 8 at t_max. Under the guard's 10 mA/s rise every
"off" of that relay throws away seconds of ramped current, and the crank limit-cycles between
5 and 60 rpm. Here the rules start as a fuzzy PD (2 N m/rad, 1 N m s/rad: tau_d in the range
the muscles can give), adapt 10^4 times slower (the adaptation is the slow part: the torque
the load and fatigue need), w_max is 8 N m and kg 20. Chosen on a tuning population
(``population(20, seed=2)``, not the benchmark's): fresh median RMS 15.8 -> 6.1 rpm, fast
fatigue 8 -> 18 of 21 above half the target; then on the benchmark's subjects fresh 14.18 ->
5.47 rpm, fast fatigue 15 -> 14 of 21 (docs/results/controllers.md)."""


class AdaptiveFuzzy:
    """The outer loop: desired forward torque from the angle tracking error (eq. 11-17)."""

    def __init__(self, g: FuzzyGains = FuzzyGains()) -> None:
        self.g = g
        lam = np.array([[0.0, -g.k1], [1.0, -g.k2]]).T  # the companion form: see the module
        import scipy.linalg  # here: 0.2 s that the gateway's start need not pay

        p = scipy.linalg.solve_continuous_lyapunov(lam.T, -g.kq * np.eye(2))
        self.pb = p @ np.array([0.0, 1.0])
        self.w0 = np.clip([g.rule_kp_Nm_per_rad * e + g.rule_kd_Nm_s_per_rad * de
                           for e in g.e_centres_rad for de in g.de_centres_rad_s],
                          -g.w_max_Nm, g.w_max_Nm)
        """The initial rules' torques [N m], within w_max (rule order: e-major, as
        :meth:`basis`)."""
        self.w = self.w0.copy()

    def reset(self) -> None:
        """Forget the adapted weights: back to the initial rules."""
        self.w[:] = self.w0

    def basis(self, e: float, de: float) -> Array:
        """Fuzzy basis functions xi(x) (eq. 14): normalised products of memberships.

        Parameters
        ----------
        e : float
            Angle error [rad].
        de : float
            Its rate [rad/s].

        Returns
        -------
        ndarray
            The normalised basis (one value per rule).
        """
        g = self.g
        e = min(max(e, g.e_centres_rad[0]), g.e_centres_rad[-1])  # the universe of discourse:
        de = min(max(de, g.de_centres_rad_s[0]), g.de_centres_rad_s[-1])  # edge rules fire
        me = np.exp(-((e - np.asarray(g.e_centres_rad)) / g.e_width_rad) ** 2)
        md = np.exp(-((de - np.asarray(g.de_centres_rad_s)) / g.de_width_rad_s) ** 2)
        prod = np.outer(me, md).ravel()
        return prod / max(float(prod.sum()), 1e-12)

    def step(self, e: float, de: float, dt_s: float) -> float:
        """Return tau_d = w^T xi(x) and adapt w (projected onto |w| <= w_max).

        Parameters
        ----------
        e : float
            Angle error [rad].
        de : float
            Its rate [rad/s].
        dt_s : float
            Step [s].

        Returns
        -------
        float
            The fuzzy torque tau_d [N m].
        """
        xi = self.basis(e, de)
        tau = float(self.w @ xi)
        self.w += dt_s * self.g.gamma * (e * self.pb[0] + de * self.pb[1]) * xi
        np.clip(self.w, -self.g.w_max_Nm, self.g.w_max_Nm, out=self.w)
        return tau


class FuzzyCycling(CyclingController):
    """Seed 002's controller on the cadence target (pattern-free: it decides per channel)."""

    name = "fuzzy"

    def __init__(self, torque_map: TorqueMap, gains: FuzzyGains = UNDER_THE_GUARD) -> None:
        self.map = torque_map
        self.g = gains
        self.name = "fuzzy_table1" if gains == FuzzyGains() else "fuzzy"
        self.outer = AdaptiveFuzzy(gains)
        self.td_tau = TrackingDifferentiator()
        self.td_u = TrackingDifferentiator()
        self._act = np.zeros(len(torque_map.channels))
        self._cmd = np.zeros(len(torque_map.channels))
        self._int_e = 0.0
        self._prev_e: float | None = None
        self._t0 = 0.0
        self._phi0 = 0.0
        self._w0 = 0.0
        self._target: float | None = None
        self._phi = 0.0
        self._last: float | None = None

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Re-base the desired trajectory (ramp from the present cadence); keep the weights.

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
        self._t0, self._w0 = t_s, -cadence_rad_s
        self._target = mode.cadence_target_rpm
        self._last = None
        self._phi = 0.0
        self._phi0 = 0.0
        self._int_e, self._prev_e = 0.0, None
        self.td_tau.reset()
        self.td_u.reset()

    def _forward_angle(self, angle_rad: float) -> float:
        if self._last is not None:
            d = -(angle_rad - self._last)
            self._phi += (d + math.pi) % (2 * math.pi) - math.pi
        self._last = angle_rad
        return self._phi

    def _desired(self, t: float, target_rad_s: float) -> tuple[float, float]:
        k = math.exp(-t / RAMP_S)
        w = target_rad_s + (self._w0 - target_rad_s) * k
        phi = self._phi0 + target_rad_s * t + (self._w0 - target_rad_s) * RAMP_S * (1 - k)
        return phi, w

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the mean channel intensity (for a single-level view; see intensities).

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
        out = self.intensities(t_s, angle_rad, cadence_rad_s, dt_s, mode, StimPattern({}))
        return float(np.mean(list(out.values()))) if out else 0.0

    def intensities(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
                    mode: Mode, pattern: StimPattern) -> dict[int, float]:
        """Outer fuzzy torque -> inner composite -> allocation over the channels.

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
        if self._target is None or mode.cadence_target_rpm != self._target:
            self.reset(t_s, angle_rad, cadence_rad_s, mode)
        g = self.g
        phi = self._forward_angle(angle_rad)
        phid, wd = self._desired(t_s - self._t0, mode.cadence_target_rpm / RPM_PER_RAD_S)
        e_max = g.e_centres_rad[-1]
        if abs(phid - phi) > e_max:  # drag the reference: never chase lost revolutions
            shift = phid - phi - math.copysign(e_max, phid - phi)
            self._phi0 -= shift
            phid -= shift
        tau_d = self.outer.step(phid - phi, wd + cadence_rad_s, dt_s)
        td, dtd, ddtd = self.td_tau.update(tau_d, dt_s)
        gains = self.map.at(angle_rad)
        if dt_s > 0:
            self._act += dt_s * (self._cmd - self._act) / g.t_del_s
        e = td - float(gains @ self._act)
        bound = g.w_max_Nm / (g.kg * g.ki)  # a bounded integrator: at most w_max of torque
        self._int_e = min(max(self._int_e + e * dt_s, -bound), bound)
        de = 0.0 if self._prev_e is None or dt_s <= 0 else (e - self._prev_e) / dt_s
        self._prev_e = e
        t_u = g.kg * (g.kp * e + g.ki * self._int_e + g.kd * de) + g.b2 * ddtd + g.b1 * dtd + td
        tu_f, dtu, _ = self.td_u.update(t_u, dt_s)
        u = max(g.t_del_s * dtu + tu_f, 0.0)  # no braking with antagonists (see the module)
        ceiling = min(max(mode.intensity, 0.0), 1.0)
        t = np.minimum(allocate(u, gains, min(g.t_max, ceiling)), ceiling)
        self._cmd = t
        return {ch: float(x) for ch, x in zip(self.map.channels, t, strict=True)}

    def observe(self, applied: Mapping[int, float]) -> None:
        """Run the inner loop's activation model on what the guard let through.

        The guard's slew, gating and stops are part of the plant the inner loop controls
        (the seed assumes the intensity it asks for is applied at once).

        Parameters
        ----------
        applied : mapping of int to float
            Channel -> applied intensity in [0, 1] (a missing channel: 0).
        """
        self._cmd = np.array([min(max(applied.get(ch, 0.0), 0.0), 1.0)
                              for ch in self.map.channels])
