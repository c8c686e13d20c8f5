"""Stimulated muscle groups and their crank torque (seed 000, eq. 22-48).

Four groups per leg, S = (Glut, Ham, Gast, Quad), built from the six muscles
T = (em1, em2, fm2, fm4, efm3, fem3) with effective force ratios 84:221:34:30:95:45 (eq. 40).
For each group and leg, :func:`torque_gains` returns the crank torque per unit input
(chi = 1, u = 1): tau^j_i = -(Omega_i^j x l3^j) (eq. 22-24) with the directions and moment
relations of eq. 25-35 and Omega = zeta eta cos(a), zeta = 1, a = pi/4 (eq. 36-38), eta
angle-dependent (eq. 42-47, q0 = pi/6 + pi/2).

:func:`activation_pattern` chooses chi per crank angle as eq. 39 and the pedal-force-direction
idea of the seed's reference [3] (Kawai et al. 2019): a pair of adjacent groups whose resultant
force is perpendicular to the crank (sin theta = 1), the pair giving the largest forward torque.
Forward pedalling decreases q3^R (contracts.md), so forward torque is negative.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from plant_sim.mechanics import LegState, reduced_terms
from plant_sim.params import BodyParams, MuscleParams

__all__ = ["GROUPS", "PAIRS", "activation_pattern", "torque_gains"]

Array = NDArray[np.float64]
GROUPS = ("Glut", "Ham", "Gast", "Quad")
PAIRS = ((0, 1), (1, 2), (2, 3), (3, 0))
"""Adjacent group pairs of eq. 39: (Glut, Ham), (Ham, Gast), (Gast, Quad), (Quad, Glut)."""
RATIOS = {"em1": 84.0, "em2": 221.0, "fm2": 34.0, "fm4": 30.0, "efm3": 95.0, "fem3": 45.0}
Q0 = np.pi / 6 + np.pi / 2


def _unit(theta: Array) -> Array:
    return np.stack([np.cos(theta), np.sin(theta)])


def _group_vectors(leg: LegState, body: BodyParams, mp: MuscleParams) -> list[Array]:
    """Omega vectors (2, n) of Glut, Ham, Gast, Quad for one leg (eq. 25-35)."""
    l1, l2 = body.thigh_length_m, body.shank_length_m
    q1, q2 = leg.q1, leg.q2
    s2, c2 = np.sin(q2), np.cos(q2)
    s0 = -l1 * s2 / np.sqrt(l1**2 + l2**2 + 2 * l1 * l2 * c2)
    r_em1 = np.abs(1.0 / (l1 * s2))
    r_2 = np.abs(1.0 / (l2 * s0))
    r_3 = 1.0 / np.abs(l2 * s2)
    th_em2 = np.arctan2(l1 * np.sin(q1) + l2 * np.sin(q1 + q2),
                        l1 * np.cos(q1) + l2 * np.cos(q1 + q2))
    k = mp.moment_arm * np.cos(mp.pennation_rad) * mp.eta
    eta = {
        "em1": RATIOS["em1"] * (2 + np.cos(q1 - Q0)),
        "em2": RATIOS["em2"] * (2 + np.cos(q2 - np.pi)),
        "fm2": RATIOS["fm2"] * (2 + np.cos(q2)),
        "fm4": RATIOS["fm4"] * (2 + np.cos(q2)),
        "efm3": RATIOS["efm3"] * np.sqrt((2 + np.cos(q1 - Q0)) * (2 + np.cos(q2))),
        "fem3": RATIOS["fem3"] * np.sqrt(2 + np.cos(q1 - Q0 + np.pi))
        * np.sqrt(2 + np.cos(q2 - np.pi)),
    }
    glut = r_em1 * k * eta["em1"] * _unit(q1 + q2)
    ham = r_2 * k * eta["fm2"] * _unit(th_em2 - np.pi) + r_3 * k * eta["efm3"] * _unit(q1 - np.pi)
    gast = r_2 * k * eta["fm4"] * _unit(th_em2 - np.pi)
    quad = r_2 * k * eta["em2"] * _unit(th_em2) + r_3 * k * eta["fem3"] * _unit(q1)
    return [glut, ham, gast, quad]


def _crank(leg: LegState, body: BodyParams) -> Array:
    return body.crank_length_m * _unit(leg.q3)


def _torque(force: Array, crank: Array) -> Array:
    """Tau = -(F x l3) (eq. 22) for 2-D vectors of shape (2, n)."""
    return -(force[0] * crank[1] - force[1] * crank[0])


def torque_gains(q: Array, body: BodyParams, mp: MuscleParams = MuscleParams()) -> Array:
    """Crank torque per unit input of each group and leg [Nm], shape (2 legs, 4 groups, n).

    Leg 0 is the right leg, leg 1 the left; groups in :data:`GROUPS` order.

    Parameters
    ----------
    q : ndarray
        Right crank angles [rad].
    body : BodyParams
        The subject's segment lengths [m], masses [kg], inertias [kg m^2] and crank centre [m].
    mp : MuscleParams
        The muscle groups' parameters (moment arms, force scales, recruitment in mA).

    Returns
    -------
    ndarray, shape (2, 4, n)
        Crank torque per unit input [Nm] of each leg and group.
    """
    terms = reduced_terms(q, body)
    out = np.empty((2, 4, terms.q.size))
    for j, leg in enumerate((terms.right, terms.left)):
        crank = _crank(leg, body)
        for i, omega in enumerate(_group_vectors(leg, body, mp)):
            out[j, i] = _torque(omega, crank)
    return out


def activation_pattern(q: Array, body: BodyParams, mp: MuscleParams = MuscleParams()) -> Array:
    """Activation chi in [0, 1] per leg and group (2, 4, n) for forward pedalling (eq. 39).

    Parameters
    ----------
    q : ndarray
        Right crank angles [rad].
    body : BodyParams
        The subject's segment lengths [m], masses [kg], inertias [kg m^2] and crank centre [m].
    mp : MuscleParams
        The muscle groups' parameters (moment arms, force scales, recruitment in mA).

    Returns
    -------
    ndarray, shape (2, 4, n)
        chi in [0, 1]: the share of each group in the best forward pair at each angle.
    """
    terms = reduced_terms(q, body)
    n = terms.q.size
    chi = np.zeros((2, 4, n))
    for j, leg in enumerate((terms.right, terms.left)):
        crank = _crank(leg, body)
        omegas = _group_vectors(leg, body, mp)
        best = np.zeros(n)
        for k, lidx in PAIRS:
            ok_, ol = omegas[k], omegas[lidx]
            dk = ok_[0] * crank[0] + ok_[1] * crank[1]
            dl = ol[0] * crank[0] + ol[1] * crank[1]
            with np.errstate(divide="ignore", invalid="ignore"):
                ck = dl / (dl - dk)  # F = ck Omega_k + (1 - ck) Omega_l perpendicular to l3
            valid = np.isfinite(ck) & (ck >= 0) & (ck <= 1)
            ck = np.where(valid, ck, 0.0)
            tau = _torque(ck * ok_ + (1 - ck) * ol, crank)
            better = valid & (tau < best)
            best = np.where(better, tau, best)
            chi[j, :, better] = 0.0
            chi[j, k, better] = ck[better]
            chi[j, lidx, better] = 1 - ck[better]
    return chi
