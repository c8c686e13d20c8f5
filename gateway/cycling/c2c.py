"""Seed 001 (Arifin, Watanabe, Hoshimiya 2006) adapted to cycling: cycle-to-cycle control.

In the seed each muscle gets one burst per gait cycle and its burst duration TB is corrected
once per cycle from the previous cycle's error, ``TB[n] = TB[n-1] + dTB[n]`` (eq. 2). Here a
*cycle* is a crank revolution (or 1.5 nominal revolution periods when the crank is stuck, so that
a standing start still gets corrections), the regulated quantity is each channel's intensity
inside its arc (the arc is the burst; ``docs/results/controllers.md`` says why intensity rather
than duration), and a channel's *error* is the mean cadence while its arc was active minus the
target [rpm] (negative = too slow), so each muscle compensates its own weakness or fatigue.

- ``C2CFuzzy``: the Mamdani controller of Tables 2-4: 7 error terms (NL..PL), and for the MISO
  form the *desired range* (S, M, L; here the target minus the lowest cadence inside the arc),
  output singletons NL2..PL2, max-min inference, centre-of-gravity defuzzification (eq. 3).
  ``adjust=True`` adds the fuzzy-model gain adjustment (controller C): when the error oscillates,
  the sensitivity (change of cadence per change of intensity over the last five cycles) is
  mapped by three rules (small -> w large, medium -> medium, large -> small) to a weight ``w``
  (COG) and every output singleton is scaled, ``P_k[n] = w P_k[n-1]`` (eq. 6).
- ``C2CPid``: the seed's PID comparison (eq. 7),
  ``I[n] = I[n-1] + G (err[n-1] - (z1 + z2) err[n-2] + z1 z2 err[n-3])``, err = target - cadence.
"""

from __future__ import annotations

import itertools
import math
from abc import abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from gateway.cycling.controllers import (
    RPM_PER_RAD_S,
    SUSTAINED_SHORTFALL,
    CyclingController,
    Mode,
)
from gateway.cycling.pattern import StimPattern

__all__ = ["C2CFuzzy", "C2CPid", "C2CSettings", "mamdani_step"]

ERROR_TERMS = ("NL", "NM", "NS", "Z", "PS", "PM", "PL")
RANGE_TERMS = ("S", "M", "L")
OUTPUT_TERMS = ("NL2", "NL1", "NL", "NM", "NS", "Z", "PS", "PM", "PL", "PL1", "PL2")
SISO_RULES = dict(zip(ERROR_TERMS, ("PL", "PM", "PS", "Z", "NS", "NM", "NL"), strict=True))
"""Table 3: error term -> output term."""
MISO_RULES = {
    "NL": ("PL", "PL1", "PL2"), "NM": ("PM", "PL", "PL1"), "NS": ("PS", "PM", "PL"),
    "Z": ("Z", "Z", "Z"), "PS": ("NS", "NM", "NL"), "PM": ("NM", "NL", "NL1"),
    "PL": ("NL", "NL1", "NL2"),
}
"""Table 4: error term -> output term for desired range S, M, L."""


def _tri(x: float, centres: tuple[float, ...]) -> list[float]:
    """Triangular memberships on sorted centres, shoulders at both ends (a partition of 1)."""
    c = centres
    out = [0.0] * len(c)
    if x <= c[0]:
        out[0] = 1.0
        return out
    if x >= c[-1]:
        out[-1] = 1.0
        return out
    for i in range(len(c) - 1):
        if c[i] <= x <= c[i + 1]:
            f = (x - c[i]) / (c[i + 1] - c[i])
            out[i], out[i + 1] = 1.0 - f, f
            break
    return out


@dataclass(frozen=True)
class C2CSettings:
    """Scales the seed leaves to "preliminary simulation" (chosen on the reference subject)."""

    error_scale_rpm: float = 12.0
    error_centres: tuple[float, ...] = (-1.0, -0.5, -0.15, 0.0, 0.15, 0.5, 1.0)
    range_scale_rpm: float = 24.0
    range_centres: tuple[float, ...] = (0.0, 0.5, 1.0)
    step_max: float = 0.12
    singletons: tuple[float, ...] = (-1.0, -0.8, -0.55, -0.3, -0.1, 0.0, 0.1, 0.3, 0.55, 0.8, 1.0)
    miso: bool = True
    tolerance_rpm: float = 2.0
    sensitivity_ref_rpm: float = 60.0
    weights: tuple[float, float, float] = (1.0, 0.7, 0.4)
    """w for sensitivity small, medium, large (the three rules of the fuzzy model)."""


def mamdani_step(error_rpm: float, range_rpm: float, s: C2CSettings,
                 singletons: tuple[float, ...]) -> float:
    """Return the crisp intensity change of one cycle (Tables 2-4, eq. 3), in [-1, 1] x step.

    Parameters
    ----------
    error_rpm : float
        Mean cadence error of the last cycle [rpm].
    range_rpm : float
        Cadence range within the last cycle [rpm].
    s : C2CSettings
        The controller's settings.
    singletons : tuple of float
        Output singletons of the rule base.

    Returns
    -------
    float
        The crisp intensity change of the cycle.
    """
    me = _tri(error_rpm / s.error_scale_rpm, s.error_centres)
    mr = _tri(range_rpm / s.range_scale_rpm, s.range_centres)
    mu = dict.fromkeys(OUTPUT_TERMS, 0.0)
    for i, et in enumerate(ERROR_TERMS):
        if me[i] <= 0:
            continue
        if s.miso:
            for j, term in enumerate(MISO_RULES[et]):
                mu[term] = max(mu[term], min(me[i], mr[j]))
        else:
            mu[SISO_RULES[et]] = max(mu[SISO_RULES[et]], me[i])
    total = sum(mu.values())
    if total <= 0:
        return 0.0
    crisp = sum(mu[t] * p for t, p in zip(OUTPUT_TERMS, singletons, strict=True)) / total
    return s.step_max * crisp


@dataclass
class _Channel:
    level: float = 0.0
    rpm_sum: float = 0.0
    n: int = 0
    rpm_min: float = math.inf
    errors: list[float] = field(default_factory=list)
    levels: list[float] = field(default_factory=list)
    cadences: list[float] = field(default_factory=list)
    singletons: tuple[float, ...] = ()
    since_adjust: int = 0
    applied_peak: float | None = None
    """Highest level the guard let through in this revolution (of 1); None: not told."""


class _CycleController(CyclingController):
    """Revolution bookkeeping shared by the fuzzy and PID cycle-to-cycle controllers."""

    def __init__(self, pattern: StimPattern) -> None:
        self.pattern = pattern
        self.ch: dict[int, _Channel] = {c: _Channel() for c in pattern.arcs}
        self._phi = 0.0
        self._last: float | None = None
        self._cycle_start_phi = 0.0
        self._cycle_start_t: float | None = None
        self._all_sum = 0.0
        self._all_n = 0
        self.cycles = 0

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Start a new cycle here; the learned levels are kept (that is the method)."""
        self._last = None
        self._cycle_start_t = None
        for c in self.ch.values():
            c.rpm_sum, c.n, c.rpm_min = 0.0, 0, math.inf

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the mean channel level (single-level view)."""
        return float(np.mean([c.level for c in self.ch.values()])) if self.ch else 0.0

    def intensities(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
                    mode: Mode, pattern: StimPattern) -> dict[int, float]:
        """Accumulate this revolution; at its end correct every channel; return the levels."""
        if self._last is not None:
            self._phi += (-(angle_rad - self._last) + math.pi) % (2 * math.pi) - math.pi
        self._last = angle_rad
        if self._cycle_start_t is None:
            self._cycle_start_t, self._cycle_start_phi = t_s, self._phi
        rpm = -cadence_rad_s * RPM_PER_RAD_S
        weights = self.pattern.weights(angle_rad, cadence_rad_s)
        for chn, w in weights.items():
            if w > 0:
                c = self.ch[chn]
                c.rpm_sum += rpm
                c.n += 1
                c.rpm_min = min(c.rpm_min, rpm)
        self._all_sum += rpm
        self._all_n += 1
        period = 60.0 / max(mode.cadence_target_rpm, 1.0)
        if (self._phi - self._cycle_start_phi >= 2 * math.pi
                or t_s - self._cycle_start_t >= 1.5 * period):
            self._end_cycle(mode)
            self._cycle_start_t, self._cycle_start_phi = t_s, self._phi
        ceiling = min(max(mode.intensity, 0.0), 1.0)
        self._weights = weights
        return {chn: min(self.ch[chn].level, ceiling) * w for chn, w in weights.items()}

    def observe(self, applied: Mapping[int, float]) -> None:
        """Note, per channel, the highest level the guard let through in this revolution."""
        for chn, w in getattr(self, "_weights", {}).items():
            if w > 0 and chn in self.ch:
                c = self.ch[chn]
                c.applied_peak = max(c.applied_peak or 0.0, applied.get(chn, 0.0) / w)

    def _end_cycle(self, mode: Mode) -> None:
        self.cycles += 1
        overall = self._all_sum / self._all_n if self._all_n else 0.0
        ceiling = min(max(mode.intensity, 0.0), 1.0)
        for c in self.ch.values():
            mean = c.rpm_sum / c.n if c.n else overall
            low = c.rpm_min if c.n else overall
            c.errors.append(mean - mode.cadence_target_rpm)
            c.cadences.append(mean)
            before = c.level
            self._correct(c, mode, max(mode.cadence_target_rpm - low, 0.0))
            held_back = (c.n > 0 and c.applied_peak is not None
                         and c.applied_peak < min(before, ceiling) - SUSTAINED_SHORTFALL)
            if held_back and c.level > before:  # the guard gave less: no further rise
                c.level = before
            c.level = min(max(c.level, 0.0), 1.0)
            c.levels.append(c.level)
            c.rpm_sum, c.n, c.rpm_min, c.applied_peak = 0.0, 0, math.inf, None
        self._all_sum, self._all_n = 0.0, 0

    @abstractmethod
    def _correct(self, c: _Channel, mode: Mode, range_rpm: float) -> None:
        """Change ``c.level`` from the errors of the cycles so far."""


class C2CFuzzy(_CycleController):
    """Mamdani cycle-to-cycle control (controller A; with ``adjust`` controller C)."""

    def __init__(self, pattern: StimPattern, *, adjust: bool = True,
                 settings: C2CSettings = C2CSettings()) -> None:
        super().__init__(pattern)
        self.s = settings
        self.adjust = adjust
        self.name = "c2c" if adjust else "c2c_fixed"
        for c in self.ch.values():
            c.singletons = settings.singletons
        self.adjustments = 0

    def _correct(self, c: _Channel, mode: Mode, range_rpm: float) -> None:
        c.level += mamdani_step(c.errors[-1], range_rpm, self.s, c.singletons)
        c.since_adjust += 1
        if self.adjust and self._oscillating(c):
            w = self._weight(self._sensitivity(c))
            c.singletons = tuple(w * p for p in c.singletons)
            c.since_adjust = 0
            self.adjustments += 1

    def _oscillating(self, c: _Channel) -> bool:
        e = c.errors[-4:]
        if len(e) < 4 or c.since_adjust < 4 or max(abs(x) for x in e) <= self.s.tolerance_rpm:
            return False
        flips = sum(1 for a, b in itertools.pairwise(e) if a * b < 0)
        return flips >= 2

    def _sensitivity(self, c: _Channel) -> float:
        """Mean |change of cadence| / |change of level| over the last five cycles [rpm/unit]."""
        ratios = []
        cad, lev = c.cadences[-6:], c.levels[-6:]
        for k in range(1, min(len(cad), len(lev))):
            d_level = lev[k - 1] - (lev[k - 2] if k >= 2 else 0.0)
            if abs(d_level) > 1e-3:
                ratios.append(abs(cad[k] - cad[k - 1]) / abs(d_level))
        return float(np.mean(ratios)) if ratios else self.s.sensitivity_ref_rpm

    def _weight(self, sensitivity: float) -> float:
        """Three rules (small -> large w, medium -> medium, large -> small), COG."""
        mu = _tri(sensitivity / self.s.sensitivity_ref_rpm, (0.5, 1.0, 2.0))
        return float(np.dot(mu, self.s.weights) / max(sum(mu), 1e-12))


GAIN = 0.025
"""PID gain G of eq. 7 [level per rpm]. Chosen on a tuning population (``population(20,
seed=2)``, not the benchmark's): 0.012, 0.02, 0.025, 0.03, 0.045 gave fresh median RMS 6.1
(20/21 pedalling), 5.1, 5.2, 5.4, 6.9 rpm (21/21); 0.025 also pedals 19/21 with fast fatigue.
The earlier 0.006 pedalled 13 of the benchmark's 21: the levels rose too slowly after the
start-up assist, the crank stalled at an angle whose muscles were too weak, the guard holds the
stimulation of a stalled crank, and no cycle correction could raise it (issue 20)."""


class C2CPid(_CycleController):
    """The seed's PID comparison (eq. 7) per channel."""

    name = "c2c_pid"

    def __init__(self, pattern: StimPattern, gain: float = GAIN, z1: float = 0.5,
                 z2: float = 0.2) -> None:
        super().__init__(pattern)
        self.gain, self.z1, self.z2 = gain, z1, z2

    def _correct(self, c: _Channel, mode: Mode, range_rpm: float) -> None:
        err = [-x for x in c.errors[-3:]]  # target - cadence
        e1 = err[-1]
        e2 = err[-2] if len(err) >= 2 else 0.0
        e3 = err[-3] if len(err) >= 3 else 0.0
        c.level += self.gain * (e1 - (self.z1 + self.z2) * e2 + self.z1 * self.z2 * e3)
