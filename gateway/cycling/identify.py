"""A short identification run through the guard: relay feedback on the cadence (issue 20).

The clinician starts it like any controller (``identify``): after the start-up assist a PI
with the default gains brings the cadence to the target, then a relay (Astrom and Hagglund
1984) switches the level between ``bias + d`` and ``bias - d`` each time the cadence, averaged
over the last revolution, crosses the target (with a hysteresis). The loop settles into an
oscillation whose amplitude ``a`` [rpm] and period ``Tu`` [s] give the ultimate gain

    Ku = 4 d / (pi sqrt(a**2 - h**2))     [level / rpm]

of the loop as it really is: the patient's muscles, the ergometer, the profile and the guard's
10 mA/s slew together. The cadence stays within a few rpm of the target and no limit changes,
so the run is as safe as any session under the guard; it ends after ``cycles`` measured
oscillations and then holds the target with the gains it found.

Gains from Ku: the defaults of ``pid`` and ``rise`` were chosen on the reference subject
(scans in ``docs/results/controller_scans.md``); a patient's gains are those times
``Ku / REFERENCE_ULTIMATE_GAIN``, the patient's loop gain against the reference's (gain
scheduling: a weaker patient needs more level per rpm of error). ``alpha1`` and ``alpha2``
shape RISE's error dynamics and stay. The classic relay rules on (Ku, Tu) (Ziegler-Nichols PI
``0.45 Ku``, ``Ti = Tu / 1.2``; Tyreus-Luyben ``Ku / 3.2``, ``Ti = 2.2 Tu``) were measured
beside this one on the population and did worse (``docs/results/controller_identification.md``).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

from gateway.cycling.controllers import RPM_PER_RAD_S, CyclingController, Mode, PidCadence
from gateway.cycling.rise import RiseGains
from safety.errors import ConfigError

__all__ = [
    "REFERENCE_ULTIMATE_GAIN",
    "Identification",
    "RelayIdentification",
    "RelaySettings",
    "SubjectGains",
]

REFERENCE_ULTIMATE_GAIN = 0.062
"""Ku [level/rpm] of the reference subject at 30 rpm (``python -m plant_sim identify --subject 0
--target-rpm 30``: 0.0622), the loop gain at which the default gains were chosen; checked
against the simulator by ``tests/plant_sim/test_identify.py``."""


@dataclass(frozen=True)
class RelaySettings:
    """How the identification run goes."""

    settle_s: float = 20.0
    """PI at the default gains after the handover, before the relay [s]; the relay's first bias
    is the PI's mean level over its last quarter."""
    amplitude: float = 0.08
    """Relay half-height ``d`` [level, of 1]."""
    hysteresis_rpm: float = 0.5
    """Relay hysteresis ``h`` on the revolution-mean cadence [rpm]."""
    cycles: int = 4
    """Oscillations measured (after the first, which is dropped)."""
    stuck_s: float = 10.0
    """A relay half longer than this moves the bias by half the amplitude towards the switch
    [s] (the bias was off by more than the amplitude: the cadence could not cross)."""
    max_s: float = 120.0
    """A run that has not measured ``cycles`` oscillations by then gives no result [s]."""

    def __post_init__(self) -> None:
        if not (0.0 < self.amplitude <= 0.3 and self.hysteresis_rpm >= 0.0 and self.cycles >= 2
                and self.settle_s >= 0.0 and self.max_s > self.settle_s):
            raise ConfigError(f"relay settings out of range: {self}")


@dataclass(frozen=True)
class Identification:
    """What a relay run measured."""

    ultimate_gain: float
    """Ku [level/rpm]."""
    ultimate_period_s: float
    """Tu [s]."""
    amplitude_rpm: float
    """Half peak-to-peak of the revolution-mean cadence in the relay [rpm]."""
    bias_level: float
    """The level about which the relay switched at the end [of 1]."""
    cycles: int
    """Oscillations measured."""
    target_rpm: float
    """The cadence it was measured at [rpm]."""

    def gains(self) -> SubjectGains:
        """Return the controller gains for this patient (module docstring)."""
        scale, base = self.ultimate_gain / REFERENCE_ULTIMATE_GAIN, PidCadence()
        return SubjectGains(pid_kp=base.kp * scale, pid_ki=base.ki * scale, rise_scale=scale)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form, with the gains."""
        return {"ultimate_gain_level_per_rpm": self.ultimate_gain,
                "ultimate_period_s": self.ultimate_period_s,
                "amplitude_rpm": self.amplitude_rpm, "bias_level": self.bias_level,
                "cycles": self.cycles, "target_rpm": self.target_rpm,
                "gains": self.gains().as_dict()}


@dataclass(frozen=True)
class SubjectGains:
    """Per-patient controller gains from an identification run."""

    pid_kp: float
    """PI proportional gain [level/rpm]."""
    pid_ki: float
    """PI integral gain [level/(rpm s)]."""
    rise_scale: float
    """Factor on RISE's ``ks + 1`` and ``beta``."""

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) and 0.0 < v < 100.0
                   for v in (self.pid_kp, self.pid_ki, self.rise_scale)):
            raise ConfigError(f"identified gains out of range: {self}")

    def rise(self, base: RiseGains = RiseGains()) -> RiseGains:
        """Return RISE gains scaled to this patient's loop gain.

        Parameters
        ----------
        base : RiseGains
            The gains chosen on the reference subject (default: RISE's own).

        Returns
        -------
        RiseGains
            ``ks + 1`` and ``beta`` times :attr:`rise_scale`; ``alpha1``, ``alpha2`` as given.
        """
        return replace(base, ks=(base.ks + 1.0) * self.rise_scale - 1.0,
                       beta=base.beta * self.rise_scale)

    def as_dict(self) -> dict[str, float]:
        """JSON-ready form."""
        return {"pid_kp": self.pid_kp, "pid_ki": self.pid_ki, "rise_scale": self.rise_scale}

    @classmethod
    def from_dict(cls, d: Any) -> SubjectGains:
        """Read :meth:`as_dict`'s form (or an identification's, which holds it under ``gains``).

        Parameters
        ----------
        d : Any
            The decoded JSON: the gains, or a record with them under ``gains`` (``plant_sim
            identify --out``, the journal's ``identified`` record).

        Returns
        -------
        SubjectGains
            The gains, checked.

        Raises
        ------
        ConfigError
            A missing or non-numeric field, or a gain out of range.
        """
        if isinstance(d, dict) and isinstance(d.get("gains"), dict):
            d = d["gains"]
        if not isinstance(d, dict):
            raise ConfigError(f"gains must be a JSON object, got {type(d).__name__}")
        try:
            return cls(float(d["pid_kp"]), float(d["pid_ki"]), float(d["rise_scale"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"gains need pid_kp, pid_ki and rise_scale: {exc}") from None


class _RevolutionMean:
    """Cadence averaged over the last revolution [rpm] (the ripple of one turn averages out)."""

    def __init__(self) -> None:
        self._samples: deque[tuple[float, float]] = deque()
        self._last: float | None = None
        self._fwd = 0.0

    def update(self, t_s: float, angle_rad: float, cadence_rad_s: float) -> float:
        if self._last is not None:
            d = angle_rad - self._last
            d -= 2.0 * math.pi * round(d / (2.0 * math.pi))
            self._fwd -= d  # forward = decreasing angle
        self._last = angle_rad
        s = self._samples
        s.append((t_s, self._fwd))
        while len(s) > 2 and self._fwd - s[1][1] >= 2.0 * math.pi:
            s.popleft()
        t0, f0 = s[0]
        if self._fwd - f0 >= 2.0 * math.pi and t_s > t0:
            return (self._fwd - f0) / (t_s - t0) * RPM_PER_RAD_S
        return -cadence_rad_s * RPM_PER_RAD_S


class RelayIdentification(CyclingController):
    """``identify``: settle with a PI, measure (Ku, Tu) by relay feedback, then hold the target.

    :attr:`result` is ``None`` until the relay has measured :attr:`RelaySettings.cycles`
    oscillations; then the identified PI holds the target, started at the relay's bias level
    (no bump). Without a result by ``max_s`` the default PI goes on and :attr:`failed` says so.
    """

    name = "identify"

    def __init__(self, settings: RelaySettings = RelaySettings()) -> None:
        self.settings = settings
        self.result: Identification | None = None
        self._found: dict[str, Any] | None = None  # result.as_dict(), made once
        self.failed = False
        self._pid = PidCadence()
        self._target_rpm: float | None = None
        self._reset_state(0.0)

    def identification(self) -> dict[str, Any] | None:
        """Return the measured (Ku, Tu) and the patient's gains, once measured.

        Returns
        -------
        dict or None
            :meth:`Identification.as_dict`, or ``None`` before the result (or after a failure).
        """
        return self._found

    def _reset_state(self, t_s: float) -> None:
        self._t0_s = t_s
        self._mean = _RevolutionMean()
        self._phase = "settle"
        self._bias_sum, self._bias_n = 0.0, 0
        self._bias = 0.0
        self._high = True
        self._switch_up: list[float] = []
        self._switch_down: list[float] = []
        self._maxima: list[float] = []
        self._minima: list[float] = []
        self._lo: float | None = None  # extremes of the present relay half (None: none yet)
        self._hi: float | None = None
        self._last_switch_s = t_s

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Start the run afresh (settle, relay, hold).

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
        self.result, self._found, self.failed = None, None, False
        self._pid = PidCadence()
        self._pid.reset(t_s, angle_rad, cadence_rad_s, mode)
        self._reset_state(t_s)

    def handover(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Start the settle phase now (the motor let go, a resume); the PI keeps its state.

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
        if self._phase != "hold":
            self._reset_state(t_s)

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the level of the phase the run is in.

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
        if self._phase != "hold" and mode.cadence_target_rpm != self._target_rpm:
            if self._target_rpm is not None:  # a new target mid-run: measure afresh at it
                self._reset_state(t_s)
            self._target_rpm = mode.cadence_target_rpm
        rpm = self._mean.update(t_s, angle_rad, cadence_rad_s)
        cfg, ceiling = self.settings, min(max(mode.intensity, 0.0), 1.0)
        elapsed = t_s - self._t0_s
        if self._phase == "relay" and elapsed > cfg.max_s:
            self._phase, self.failed = "hold", True
        if self._phase != "relay":
            level = self._pid.step(t_s, angle_rad, cadence_rad_s, dt_s, mode)
            if self._phase == "settle":
                if elapsed > 0.75 * cfg.settle_s:
                    self._bias_sum, self._bias_n = self._bias_sum + level, self._bias_n + 1
                if elapsed >= cfg.settle_s:
                    self._phase = "relay"
                    self._bias = self._bias_sum / max(self._bias_n, 1)
                    self._high = rpm < mode.cadence_target_rpm
                    self._last_switch_s = t_s
            return level
        self._relay(t_s, rpm, mode.cadence_target_rpm)
        if self._phase == "hold":  # just measured: the identified PI from the bias, no bump
            return self._pid.step(t_s, angle_rad, cadence_rad_s, dt_s, mode)
        d = cfg.amplitude
        return min(max(self._bias + (d if self._high else -d), 0.0), ceiling)

    def _relay(self, t_s: float, rpm: float, target_rpm: float) -> None:
        h, cfg = self.settings.hysteresis_rpm, self.settings
        self._lo = rpm if self._lo is None else min(self._lo, rpm)
        self._hi = rpm if self._hi is None else max(self._hi, rpm)
        if t_s - self._last_switch_s > cfg.stuck_s:  # cannot cross: the bias is off
            self._bias += (0.5 if self._high else -0.5) * cfg.amplitude
            self._bias = min(max(self._bias, 0.0), 1.0)
            self._last_switch_s = t_s
        if self._high and rpm > target_rpm + h:
            self._last_switch_s = t_s
            self._high = False
            self._switch_down.append(t_s)
            self._maxima.append(self._hi)
            self._hi = None
        elif not self._high and rpm < target_rpm - h:
            self._last_switch_s = t_s
            self._high = True
            self._switch_up.append(t_s)
            self._minima.append(self._lo)
            self._lo = None
            self._adapt_bias()
            if len(self._switch_up) >= self.settings.cycles + 2:
                self._finish(target_rpm)

    def _adapt_bias(self) -> None:
        """Centre the relay: a high half longer than the low one means the bias is too low."""
        up, down = self._switch_up, self._switch_down
        if len(up) >= 2 and down and up[-2] < down[-1] < up[-1]:
            high, low = down[-1] - up[-2], up[-1] - down[-1]
            self._bias += self.settings.amplitude * (high - low) / (high + low)

    def _finish(self, target_rpm: float) -> None:
        cfg = self.settings
        up = self._switch_up[1:]  # up to the first up-switch is the transient: dropped
        periods = [b - a for a, b in itertools.pairwise(up)]
        highs, lows = self._maxima[-cfg.cycles:], self._minima[-cfg.cycles:]
        a = (sum(highs) / len(highs) - sum(lows) / len(lows)) / 2.0 if highs and lows else 0.0
        if not periods or a <= cfg.hysteresis_rpm:
            self._phase, self.failed = "hold", True
            return
        ku = 4.0 * cfg.amplitude / (math.pi * math.sqrt(a * a - cfg.hysteresis_rpm ** 2))
        tu = sum(periods) / len(periods)
        result = Identification(ku, tu, a, self._bias, len(periods), target_rpm)
        try:
            g = result.gains()
        except ConfigError:
            self._phase, self.failed = "hold", True
            return
        self.result, self._found = result, result.as_dict()
        self._pid = PidCadence(kp=g.pid_kp, ki=g.pid_ki)
        self._pid.preload(self._bias)  # the identified PI goes on from the bias: no bump
        self._phase = "hold"
