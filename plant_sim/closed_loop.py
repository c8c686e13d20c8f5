"""Closed loop with the gateway's own pieces: controller -> profile -> safety guard -> plant.

What the gateway runs is what is simulated: a :mod:`gateway.cycling` controller at the
profile's stimulation rate, the patient's profile (intensity -> mA, us), the safety guard with
the default limits (slew 10 mA/s, gating ramp, burst, duty, stall), then the plant: per muscle
group recruitment (threshold -> saturation mA, linear), first-order activation (0.26 s), fatigue,
torque from the subject's musculoskeletal model, the closed chain on the crank (RK4).

Fatigue models (``Fatigue.kind``):

- ``"cycles"`` (seed 001, eq. 9): every group's maximum force falls to 50 % as
  ``1 - 0.5 (1 - exp(-(n - n_f) / alpha))`` after revolution ``n_f``;
- ``"continuous"`` (Riener & Veltink 1998, as seed 002 tests it): fitness
  ``mu' = (mu_min - mu) a / T_fat + (1 - mu)(1 - a) / T_rec`` per group;
- ``atrophy`` (seed 002: 40 %) lowers every group's force in both.

Runs start from rest with the ergometer's start-up assist (``LoopConfig.assist_rpm``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gateway.cycling.controllers import CyclingController, Mode
from gateway.cycling.identify import SubjectGains
from gateway.cycling.registry import ControllerContext, make_controller
from gateway.cycling.rise import U_SATURATION
from gateway.cycling.torque_map import TorqueMap
from gateway.profile import StimProfile
from plant_sim.params import BodyParams, ErgometerParams, MuscleParams
from plant_sim.plant import PlantTables
from plant_sim.population import Subject
from safety.errors import ConfigError
from safety.guard import GuardState, check
from safety.limits import StimLimits

__all__ = ["Fatigue", "LoopConfig", "LoopResult", "group_index", "run_loop", "torque_map"]

Array = NDArray[np.float64]
RPM_PER_RAD_S = 60.0 / (2 * math.pi)
ASSIST_GAIN = 20.0
"""Start-up motor: N m per rad/s below the assist cadence."""
ASSIST_MAX_NM = 15.0
GROUP_NAMES = {"gluteus": 0, "hamstrings": 1, "gastrocnemius": 2, "quadriceps": 3}


def group_index(muscle: str) -> int:
    """Plant group row (0-7: right Glut, Ham, Gast, Quad, then left) of a profile muscle name.

    Parameters
    ----------
    muscle : str
        A profile's muscle name, e.g. ``quadriceps_R``.

    Returns
    -------
    int
        The plant's group row, 0-7.
    """
    name, _, side = muscle.rpartition("_")
    if name not in GROUP_NAMES or side not in ("R", "L"):
        raise ConfigError(f"muscle {muscle!r}: the plant knows {sorted(GROUP_NAMES)} _R/_L")
    return GROUP_NAMES[name] + (0 if side == "R" else 4)


def torque_map(tables: PlantTables, profile: StimProfile, n: int = 720) -> TorqueMap:
    """Forward torque of each profile channel at full activation, from a plant model.

    Parameters
    ----------
    tables : PlantTables
        A plant model (the controller's idea of the patient).
    profile : StimProfile
        The patient's profile (which channel drives which group).
    n : int
        Grid points over one revolution.

    Returns
    -------
    TorqueMap
        Forward torque [N m] of each channel at full activation against crank angle.
    """
    idx = np.arange(n) * tables.n // n
    chans = sorted(profile.channels)
    rows = [-tables.gains[group_index(profile.channels[c].muscle), idx] * U_SATURATION
            for c in chans]
    return TorqueMap(chans, np.array(rows))


@dataclass(frozen=True)
class Fatigue:
    """Which fatigue acts on the subject (see the module docstring)."""

    kind: str = "none"
    onset_rev: int = 30
    alpha_rev: float = 50.0
    tau_s: float = 30.0
    recovery_s: float = 50.0
    fitness_min: float = 0.2
    atrophy: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("none", "cycles", "continuous"):
            raise ConfigError(f"fatigue kind {self.kind!r}: none, cycles or continuous")


@dataclass(frozen=True)
class LoopConfig:
    """One closed-loop run."""

    controller: str
    profile: StimProfile
    subject: Subject
    duration_s: float = 60.0
    target_rpm: float = 48.0
    intensity: float = 1.0
    fatigue: Fatigue = Fatigue()
    limits: StimLimits = field(default_factory=StimLimits)
    ergometer: ErgometerParams = field(default_factory=lambda: ErgometerParams(
        inertia_kg_m2=1.0, viscous_Nm_s=0.1, resistance_Nm=0.5))
    muscles: MuscleParams = MuscleParams()
    dt_s: float = 0.002
    assist_rpm: float = 15.0
    assist_s: float = 8.0
    """Start-up motor assist: the ergometer's motor keeps at least ``assist_rpm`` for
    ``assist_s`` (as FES ergometers do; from rest, stimulation alone cannot start under the
    guard's 10 mA/s ramp and 3 s burst limit). 0 turns it off."""
    model: PlantTables | None = None
    """The controller's model of the patient (its torque map); default: the reference subject."""
    gains: SubjectGains | None = None
    """The patient's identified gains (``plant_sim identify``); default: the controllers' own."""


@dataclass
class LoopResult:
    """Time series at the control rate, revolutions, and the summary."""

    t_s: Array
    q_rad: Array
    dq_rad_s: Array
    intensity: Array
    amplitude_mA: Array
    rev_end_s: list[float]
    rev_rpm: list[float]
    target_rpm: float
    max_mA: Array
    wall_s: float
    controller: CyclingController | None = None
    """The controller as it ended (an identification's result is on it)."""

    def summary(self, tolerance_rpm: float = 2.0, onset_rev: int | None = None) -> dict[str, Any]:
        """Cadence RMSE (t >= 10 s), settling/recovery indices, effort, saturation...

        Parameters
        ----------
        tolerance_rpm : float
            Band around the target that counts as settled [rpm].
        onset_rev : int or None
            Revolution at which fatigue starts (for the recovery index).

        Returns
        -------
        dict
            RMS error [rpm] for t >= 10 s, mean cadence of the last 10 s [rpm], settling and
            recovery indices [rev], effort, saturation.
        """
        rpm = -self.dq_rad_s * RPM_PER_RAD_S
        err = rpm - self.target_rpm
        late = self.t_s >= 10.0
        errors = [r - self.target_rpm for r in self.rev_rpm]
        settle = next((k + 1 for k, e in enumerate(errors) if abs(e) <= tolerance_rpm), None)
        rec = _recovery(errors, tolerance_rpm, onset_rev)
        outside = np.flatnonzero(np.abs(err) > tolerance_rpm)
        settle_s = (float(self.t_s[outside[-1] + 1]) if outside.size and outside[-1] + 1 <
                    self.t_s.size else (0.0 if not outside.size else None))
        sat = (self.amplitude_mA >= 0.99 * self.max_mA[None, :]) & (self.amplitude_mA > 0)
        return {
            "cadence_rmse_rpm": float(np.sqrt(np.mean(err[late] ** 2))) if late.any() else None,
            "cadence_mean_rpm_last_10s": float(np.mean(rpm[self.t_s >= self.t_s[-1] - 10.0])),
            "settle_s": settle_s, "settling_index_rev": settle,
            "recovery_index_rev": rec[0], "max_error_rpm": rec[1],
            "revolutions": len(self.rev_rpm),
            "effort": float(np.mean(self.intensity.sum(axis=1))),
            "saturation_fraction": float(np.mean(sat.any(axis=1))),
            "max_amplitude_mA": float(np.max(self.amplitude_mA)),
            "wall_s": self.wall_s,
            "real_time_factor": float(self.t_s[-1] / self.wall_s) if self.wall_s > 0 else None,
        }


def _recovery(errors: list[float], tol: float,
              onset: int | None) -> tuple[int | None, float | None]:
    """Return the recovery index and the largest |error| after ``onset``.

    The recovery index counts the revolutions from the first one out of tolerance after
    ``onset`` until one back within it.
    """
    if onset is None or len(errors) <= onset:
        return None, None
    after = errors[onset:]
    worst = float(max(abs(e) for e in after))
    first_out = next((k for k, e in enumerate(after) if abs(e) > tol), None)
    if first_out is None:
        return 0, worst
    back = next((k for k in range(first_out, len(after)) if abs(after[k]) <= tol), None)
    return (None if back is None else back - first_out), worst


def run_loop(cfg: LoopConfig) -> LoopResult:
    """Run one closed loop and return its time series.

    Parameters
    ----------
    cfg : LoopConfig
        Controller, profile, subject, duration [s], target [rpm], fatigue, limits.

    Returns
    -------
    LoopResult
        Time series at the control rate, revolutions, and the wall time [s].
    """
    t_wall = time.perf_counter()
    mp = cfg.muscles
    prof = cfg.profile
    tab = PlantTables.build(cfg.subject.body, cfg.ergometer, mp)
    model = cfg.model or PlantTables.build(Subject(0, _reference_body()).body, cfg.ergometer, mp)
    chans = sorted(prof.channels)
    rows = np.array([group_index(prof.channels[c].muscle) for c in chans])
    force = cfg.subject.force_scale * (1.0 - cfg.fatigue.atrophy) * U_SATURATION
    ctrl = make_controller(cfg.controller, ControllerContext(prof.pattern,
                                                             torque_map(model, prof), cfg.gains))
    mode = Mode(cfg.controller, cfg.target_rpm, cfg.intensity)
    period = 1.0 / prof.frequency_hz
    sub = max(1, round(period / cfg.dt_s))
    h = period / sub
    n = round(cfg.duration_s * prof.frequency_hz) + 1
    out_t, out_q, out_dq = np.empty(n), np.empty(n), np.empty(n)
    out_i, out_a = np.zeros((n, len(chans))), np.zeros((n, len(chans)))
    q, dq = 0.0, 0.0
    act, fit = np.zeros(8), np.ones(8)
    guard = GuardState()
    ctrl.reset(0.0, q, dq, mode)
    revs_end: list[float] = []
    revs_rpm: list[float] = []
    phi_start, t_start, phi = 0.0, 0.0, 0.0
    span = mp.saturation_mA - mp.threshold_mA
    for k in range(n):
        t = k * period
        t_ns = round(t * 1e9)
        levels = ctrl.intensities(t, q % (2 * math.pi), dq, period, mode, prof.pattern)
        decision = check(prof.request(t_ns, levels), guard, cfg.limits, t_ns, running=True,
                         cadence_rad_s=dq)
        guard = decision.state
        ctrl.observe(prof.intensities_of(decision.command))  # the controller knows what came
        if cfg.assist_s > 0 and t < cfg.assist_s <= t + period:  # the motor lets go: handover
            ctrl.handover(t + period, q % (2 * math.pi), dq, mode)
        amps = np.array([decision.command.amplitude(c) for c in chans])
        target = np.zeros(8)
        np.maximum.at(target, rows, np.clip((amps - mp.threshold_mA) / span, 0.0, 1.0))
        out_t[k], out_q[k], out_dq[k] = t, q, dq
        out_i[k] = [levels.get(c, 0.0) for c in chans]
        out_a[k] = amps
        scale = force * _cycle_factor(cfg.fatigue, len(revs_rpm))
        for _ in range(sub):
            act += h * (target - act) / mp.activation_tau_s
            if cfg.fatigue.kind == "continuous":
                f = cfg.fatigue
                fit += h * ((f.fitness_min - fit) * act / f.tau_s
                            + (1 - fit) * (1 - act) / f.recovery_s)
            torque = tab.activation_torque(q, act * fit) * scale
            if t < cfg.assist_s:  # one-sided motor: only pushes while below the assist speed
                torque -= min(max(ASSIST_GAIN * (cfg.assist_rpm / RPM_PER_RAD_S + dq), 0.0),
                              ASSIST_MAX_NM)
            q, dq = _rk4(tab, q, dq, h, torque)
            phi -= dq * h
        if phi - phi_start >= 2 * math.pi:
            revs_end.append(t + period)
            revs_rpm.append((phi - phi_start) / (t + period - t_start) * RPM_PER_RAD_S)
            phi_start, t_start = phi, t + period
    return LoopResult(out_t, out_q, out_dq, out_i, out_a, revs_end, revs_rpm, cfg.target_rpm,
                      np.array([prof.channels[c].max_mA for c in chans]),
                      time.perf_counter() - t_wall, ctrl)


def _reference_body() -> Any:

    return BodyParams()


def _cycle_factor(f: Fatigue, revolutions: int) -> float:
    if f.kind != "cycles" or revolutions <= f.onset_rev:
        return 1.0
    return 1.0 - 0.5 * (1.0 - math.exp(-(revolutions - f.onset_rev) / f.alpha_rev))


def _rk4(tab: PlantTables, q: float, dq: float, h: float, torque: float) -> tuple[float, float]:
    f = tab.accel
    k1 = f(q, dq, torque)
    v2 = dq + 0.5 * h * k1
    k2 = f(q + 0.5 * h * dq, v2, torque)
    v3 = dq + 0.5 * h * k2
    k3 = f(q + 0.5 * h * v2, v3, torque)
    v4 = dq + h * k3
    k4 = f(q + h * v3, v4, torque)
    return q + h / 6 * (dq + 2 * v2 + 2 * v3 + v4), dq + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
