"""Closed-loop FES-cycling simulation: controller at the stimulation rate, RK4 plant between.

The controller runs once per stimulation period (default 40 Hz, design.md) and its output is
held (zero-order hold); the plant is integrated with fixed-step RK4 at ``dt_s`` (1 ms): the
fastest plant dynamics (first-order activation, 0.26 s; the swing of the legs, ~1 s) are
resolved with hundreds of steps, and a fixed step keeps the cost per simulated second constant
(checked against an adaptive solver in the tests).

Seed mode (default): the scalar RISE input u drives force = Omega chi u (eq. 24) directly.
Physiological mode (``MuscleParams.physiological``): u is clipped to [0, u_saturation], mapped
to per-group currents through the recruitment curve, filtered by first-order activation, and
weakened by the fatigue state (Riener & Veltink 1998) when ``fatigue`` is on.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gateway.cycling.rise import (
    U_SATURATION,
    RiseController,
    RiseGains,
    desired_angle,
    desired_cadence,
)
from plant_sim.params import BodyParams, ErgometerParams, MuscleParams
from plant_sim.plant import PlantTables

__all__ = ["SimConfig", "SimResult", "simulate"]

Array = NDArray[np.float64]
RPM_PER_RAD_S = 60.0 / (2 * math.pi)


@dataclass(frozen=True)
class SimConfig:
    """What to simulate."""

    duration_s: float = 60.0
    control_hz: float = 40.0
    dt_s: float = 0.001
    target_rpm: float = 48.0
    q0_rad: float = 0.0
    body: BodyParams = field(default_factory=BodyParams)
    ergometer: ErgometerParams = field(default_factory=lambda: ErgometerParams(
        inertia_kg_m2=1.0, viscous_Nm_s=0.1, resistance_Nm=0.5))
    muscles: MuscleParams = field(default_factory=MuscleParams)
    gains: RiseGains = field(default_factory=RiseGains)


@dataclass
class SimResult:
    """Time series at the control rate and the contract's summary."""

    t_s: Array
    q_rad: Array
    dq_rad_s: Array
    qd_rad: Array
    dqd_rad_s: Array
    u: Array
    amplitude_mA: Array
    wall_s: float

    def summary(self) -> dict[str, Any]:
        """``plant_sim run --json``: cadence RMSE (t >= 10 s), mean last 10 s, settle time..."""
        err_rpm = (self.dq_rad_s - self.dqd_rad_s) * RPM_PER_RAD_S
        late = self.t_s >= 10.0
        last = self.t_s >= self.t_s[-1] - 10.0
        outside = np.flatnonzero(np.abs(err_rpm) > 2.0)
        settle = (float(self.t_s[outside[-1] + 1]) if outside.size and outside[-1] + 1 <
                  self.t_s.size else (0.0 if not outside.size else None))
        return {
            "cadence_rmse_rpm": float(np.sqrt(np.mean(err_rpm[late] ** 2))) if late.any() else None,
            "cadence_mean_rpm_last_10s": float(np.mean(np.abs(self.dq_rad_s[last])) *
                                               RPM_PER_RAD_S),
            "settle_s": settle,
            "max_amplitude_mA": float(np.max(self.amplitude_mA)),
            "max_input": float(np.max(np.abs(self.u))),
            "wall_s": self.wall_s,
            "real_time_factor": float(self.t_s[-1] / self.wall_s) if self.wall_s > 0 else None,
        }


def simulate(cfg: SimConfig = SimConfig(), tables: PlantTables | None = None) -> SimResult:
    """Run the seed's closed loop (RISE) and return the result.

    Parameters
    ----------
    cfg : SimConfig
        Duration [s], target cadence [rpm], body, gains and step [s].
    tables : PlantTables or None
        Pre-built plant tables (None: built from ``cfg``).

    Returns
    -------
    SimResult
        Time series at the control rate and the summary of ``contracts.md``.
    """
    t0 = time.perf_counter()
    tab = tables or PlantTables.build(cfg.body, cfg.ergometer, cfg.muscles)
    target = -cfg.target_rpm / RPM_PER_RAD_S
    ctrl = RiseController(cfg.gains, q0_rad=cfg.q0_rad, target_rad_s=target)
    period = 1.0 / cfg.control_hz
    sub = max(1, round(period / cfg.dt_s))
    h = period / sub
    n = round(cfg.duration_s * cfg.control_hz) + 1
    out = {k: np.empty(n) for k in ("t", "q", "dq", "qd", "dqd", "u", "mA")}
    q, dq = cfg.q0_rad, 0.0
    mp = cfg.muscles
    act = np.zeros(8)
    fat = np.ones(8)
    for k in range(n):
        t = k * period
        u = ctrl.step(t, q, dq, period)
        if mp.physiological:
            level = min(max(u, 0.0), U_SATURATION) / U_SATURATION
            target_act = tab.chi_at(q) * level
        _record(out, k, t, q, dq, u, tab, cfg, target)
        for _ in range(sub):
            if mp.physiological:
                act += h * (target_act - act) / mp.activation_tau_s
                if mp.fatigue:
                    fat += h * ((mp.fatigue_min - fat) * act / mp.fatigue_tau_s
                                + (1 - fat) * (1 - act) / mp.recovery_tau_s)
                torque = tab.activation_torque(q, act * fat) * U_SATURATION
                q, dq = _rk4(tab, q, dq, h, _held(torque))
            else:
                q, dq = _rk4_seed(tab, q, dq, h, u)
    return SimResult(out["t"], out["q"], out["dq"], out["qd"], out["dqd"], out["u"], out["mA"],
                     time.perf_counter() - t0)


def _record(out: dict[str, Array], k: int, t: float, q: float, dq: float, u: float,
            tab: PlantTables, cfg: SimConfig, target: float) -> None:
    out["t"][k], out["q"][k], out["dq"][k], out["u"][k] = t, q, dq, u
    out["qd"][k] = desired_angle(t, cfg.q0_rad, target)
    out["dqd"][k] = desired_cadence(t, target)
    level = min(max(u, 0.0), U_SATURATION) / U_SATURATION
    peak = float(np.max(tab.chi_at(q))) * level
    mp = cfg.muscles
    out["mA"][k] = mp.threshold_mA + (mp.saturation_mA - mp.threshold_mA) * peak if peak > 0 \
        else 0.0


def _rk4(tab: PlantTables, q: float, dq: float, h: float,
         torque_at: Callable[[float], float]) -> tuple[float, float]:
    """One RK4 step of the crank with a muscle torque that depends on the angle only."""
    f = tab.accel
    k1v = f(q, dq, torque_at(q))
    q2, v2 = q + 0.5 * h * dq, dq + 0.5 * h * k1v
    k2v = f(q2, v2, torque_at(q2))
    q3, v3 = q + 0.5 * h * v2, dq + 0.5 * h * k2v
    k3v = f(q3, v3, torque_at(q3))
    q4, v4 = q + h * v3, dq + h * k3v
    k4v = f(q4, v4, torque_at(q4))
    return (q + h / 6 * (dq + 2 * v2 + 2 * v3 + v4), dq + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v))


def _held(torque: float) -> Callable[[float], float]:
    """Return a torque held over the step, whatever the angle."""
    return lambda _q: torque


def _rk4_seed(tab: PlantTables, q: float, dq: float, h: float, u: float) -> tuple[float, float]:
    """One RK4 step with the seed's angle-dependent torque gain(q) * u."""
    return _rk4(tab, q, dq, h, lambda x: tab.seed_torque(x, u))
