"""The FES-cycling plant as ``f(t, x, u, params)``, tabulated once per subject.

For one degree of freedom every term depends on the crank angle only: M(q), c(q), g(q), each
group's torque gain and the activation pattern chi(q). :class:`PlantTables` samples them once
on a fine periodic grid (4096 points) and interpolates linearly. Measured against the exact
terms (tests): acceleration error below 4e-4 relative for the mechanics; with the muscle
torque median 2e-6 and p99 2e-4, and up to a few percent inside the one grid cell where the
activation pattern switches pairs (the exact pattern jumps there). :func:`dynamics_exact`
evaluates the seed's equations directly, for oracles and the adaptive-solver comparison.

State x = (q, q'); input u = the scalar RISE input of the seed (force = Omega chi u) or, with
``activations``, per-group activations in [0, 1] of shape (2, 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from plant_sim.mechanics import potential_energy, reduced_terms
from plant_sim.muscles import activation_pattern, torque_gains
from plant_sim.params import BodyParams, ErgometerParams, MuscleParams

__all__ = ["PlantTables", "dynamics_exact"]

Array = NDArray[np.float64]
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class PlantTables:
    """Tabulated terms of one subject on an ergometer."""

    n: int
    inertia: Array
    coriolis: Array
    gravity: Array
    gains: Array  # (8, n): torque per unit activation, right groups then left groups
    chi: Array  # (8, n)
    seed_gain: Array  # (n,): sum of gains * chi: torque per unit scalar u
    ergometer: ErgometerParams

    @classmethod
    def build(cls, body: BodyParams, ergometer: ErgometerParams = ErgometerParams(),
              muscles: MuscleParams = MuscleParams(), n: int = 4096) -> PlantTables:
        """Sample every angle-dependent term on ``n`` points of [0, 2 pi).

        Parameters
        ----------
        body : BodyParams
            The subject's segment lengths [m], masses [kg], inertias [kg m^2] and crank centre
            [m].
        ergometer : ErgometerParams
            The ergometer's inertia [kg m^2], viscous [N m s] and constant [N m] load.
        muscles : MuscleParams
            The muscle groups' parameters.
        n : int
            Grid points over one revolution.

        Returns
        -------
        PlantTables
            The sampled terms.
        """
        q = np.arange(n) * TWO_PI / n
        t = reduced_terms(q, body)
        gains = torque_gains(q, body, muscles).reshape(8, n)
        chi = activation_pattern(q, body, muscles).reshape(8, n)
        return cls(n, t.inertia_kg_m2, t.coriolis_kg_m2, t.gravity_Nm, gains, chi,
                   (gains * chi).sum(axis=0), ergometer)

    def _at(self, table: Array, q: float) -> float:
        x = (q % TWO_PI) * self.n / TWO_PI
        i = int(x)
        f = x - i
        return float(table[i % self.n] * (1 - f) + table[(i + 1) % self.n] * f)

    def accel(self, q: float, dq: float, torque: float) -> float:
        """Crank acceleration [rad/s^2] for a muscle torque [Nm], with the ergometer load.

        Parameters
        ----------
        q : float
            Crank angle [rad].
        dq : float
            Crank velocity [rad/s].
        torque : float
            Muscle torque on the crank [N m].

        Returns
        -------
        float
            Crank acceleration [rad/s^2].
        """
        e = self.ergometer
        load = e.viscous_Nm_s * dq + e.resistance_Nm * math.tanh(
            dq / e.resistance_smoothing_rad_s)
        m = self._at(self.inertia, q) + e.inertia_kg_m2
        bias = self._at(self.coriolis, q) * dq * dq + self._at(self.gravity, q)
        return (torque - bias - load) / m

    def seed_torque(self, q: float, u: float) -> float:
        """Muscle torque of the seed's scalar input u [Nm] (force = Omega chi u).

        Parameters
        ----------
        q : float
            Crank angle [rad].
        u : float
            The seed's scalar input (saturation at 0.5).

        Returns
        -------
        float
            Muscle torque on the crank [N m].
        """
        return self._at(self.seed_gain, q) * u

    def chi_at(self, q: float) -> Array:
        """Activation pattern (8,) at ``q`` (nearest grid point).

        Parameters
        ----------
        q : float
            Crank angle [rad].

        Returns
        -------
        ndarray, shape (8,)
            chi of the eight groups (right Glut, Ham, Gast, Quad, then left).
        """
        return self.chi[:, round((q % TWO_PI) * self.n / TWO_PI) % self.n]

    def activation_torque(self, q: float, activations: Array) -> float:
        """Muscle torque of per-group activations (8,) [Nm].

        Parameters
        ----------
        q : float
            Crank angle [rad].
        activations : ndarray, shape (8,)
            Activation of each group in [0, 1] (times fitness).

        Returns
        -------
        float
            Muscle torque on the crank [N m].
        """
        x = (q % TWO_PI) * self.n / TWO_PI
        i = int(x) % self.n
        return float(self.gains[:, i] @ activations)

    def energy(self, q: float, dq: float, body: BodyParams) -> float:
        """Kinetic + potential energy [J] (exact terms).

        Parameters
        ----------
        q : float
            Crank angle [rad].
        dq : float
            Crank velocity [rad/s].
        body : BodyParams
            The subject's segment lengths [m], masses [kg], inertias [kg m^2] and crank centre
            [m].

        Returns
        -------
        float
            Kinetic plus potential energy [J].
        """
        m = float(reduced_terms(q, body).inertia_kg_m2[0]) + self.ergometer.inertia_kg_m2
        return 0.5 * m * dq * dq + float(potential_energy(q, body)[0])


def dynamics_exact(t: float, x: Array, u: float, body: BodyParams,
                   ergometer: ErgometerParams = ErgometerParams(),
                   muscles: MuscleParams | None = None) -> Array:
    """``f(t, x, u, params)`` of the seed's equations without tables: returns (q', q'').

    Parameters
    ----------
    t : float
        Time [s] (unused: the system is autonomous).
    x : ndarray
        State (q [rad], q' [rad/s]).
    u : float
        The seed's scalar input.
    body : BodyParams
        The subject's segment lengths [m], masses [kg], inertias [kg m^2] and crank centre [m].
    ergometer : ErgometerParams
        The ergometer's load.
    muscles : MuscleParams or None
        The muscle groups (None: the defaults).

    Returns
    -------
    ndarray
        (q' [rad/s], q'' [rad/s^2]).
    """
    q, dq = float(x[0]), float(x[1])
    terms = reduced_terms(q, body)
    torque = 0.0
    if muscles is not None and u != 0.0:
        qa = np.array([q])
        torque = float((torque_gains(qa, body, muscles) * activation_pattern(qa, body, muscles))
                       .sum()) * u
    e = ergometer
    load = e.viscous_Nm_s * dq + e.resistance_Nm * math.tanh(dq / e.resistance_smoothing_rad_s)
    m = float(terms.inertia_kg_m2[0]) + e.inertia_kg_m2
    ddq = (torque - float(terms.coriolis_kg_m2[0]) * dq * dq - float(terms.gravity_Nm[0])
           - load) / m
    return np.array([dq, ddq])
