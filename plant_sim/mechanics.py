"""Closed-chain mechanics of the two legs on the crank (seed 000, eq. 4-21 and 57-60).

Per leg j: q1 (thigh, from +x, counter-clockwise), q2 (knee, relative, negative in flexion),
q3 (crank). The constraint of eq. 60 puts the foot on the pedal; eq. 17 couples the legs
(q3^L = q3^R + pi). The reduced coordinate is q = q3^R. Everything here is vectorised over an
array of crank angles.

``rho`` (eq. 14) solves Psi_q' rho = e6: the crank rows give rho3 = rho6 = 1, each leg's two
constraint rows a 2x2 system with determinant l1 l2 sin(q2). Its derivative ``drho`` follows
analytically from differentiating Psi_q'(q') rho = e6 (the Hessian of the trigonometric
constraints contracted with rho), never from a finite difference. For one degree of freedom,
C(q, q') q' = c(q) q'^2 with c = rho^T C'(q', rho) rho + rho^T M' drho (eq. 6); c = M'(q)/2 is a
test oracle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from plant_sim.params import BodyParams

__all__ = ["LegState", "ReducedTerms", "leg_angles", "potential_energy", "reduced_terms"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LegState:
    """One leg's joint angles and their derivatives with respect to q = q3^R."""

    q1: Array
    q2: Array
    q3: Array
    rho1: Array
    rho2: Array
    drho1: Array
    drho2: Array


@dataclass(frozen=True)
class ReducedTerms:
    """The reduced scalar dynamics M(q) q'' + c(q) q'^2 + g(q) = tau at crank angles q."""

    q: Array
    inertia_kg_m2: Array
    coriolis_kg_m2: Array
    gravity_Nm: Array
    right: LegState
    left: LegState


def leg_angles(q3: Array, body: BodyParams) -> tuple[Array, Array]:
    """Inverse kinematics of one leg at crank angle ``q3`` (eq. 18-21); knee above the line.

    ``arctan`` of the seed is taken as ``arctan2`` so that the whole revolution is covered.

    Parameters
    ----------
    q3 : ndarray
        Crank angles of this leg [rad].
    body : BodyParams
        The subject's segment lengths [m], masses [kg], inertias [kg m^2] and crank centre [m].

    Returns
    -------
    tuple of ndarray
        Hip and knee angles (q1, q2) [rad].
    """
    l1, l2, l3 = body.thigh_length_m, body.shank_length_m, body.crank_length_m
    cx, cy = body.crank_center_m
    px = l3 * np.cos(q3) + cx
    py = l3 * np.sin(q3) + cy
    r2 = px * px + py * py
    q1 = np.arccos(np.clip((l1 * l1 + r2 - l2 * l2) / (2 * l1 * np.sqrt(r2)), -1, 1)) \
        + np.arctan2(py, px)
    q2 = np.arccos(np.clip((l1 * l1 + l2 * l2 - r2) / (2 * l1 * l2), -1, 1)) - np.pi
    return q1, q2


def _leg(q3: Array, body: BodyParams) -> LegState:
    l1, l2, l3 = body.thigh_length_m, body.shank_length_m, body.crank_length_m
    q1, q2 = leg_angles(q3, body)
    s1, c1 = np.sin(q1), np.cos(q1)
    s12, c12 = np.sin(q1 + q2), np.cos(q1 + q2)
    s3, c3 = np.sin(q3), np.cos(q3)
    a, b = -l1 * s1 - l2 * s12, -l2 * s12
    c, d = l1 * c1 + l2 * c12, l2 * c12
    det = a * d - b * c  # = l1 l2 sin(q2)
    r1, r2 = -l3 * s3, l3 * c3  # -(d phi / d q3) with rho3 = 1
    rho1 = (d * r1 - b * r2) / det
    rho2 = (-c * r1 + a * r2) / det
    w = rho1 + rho2
    da = -l1 * c1 * rho1 - l2 * c12 * w
    db = -l2 * c12 * w
    dc = -l1 * s1 * rho1 - l2 * s12 * w
    dd = -l2 * s12 * w
    e1 = -(da * rho1 + db * rho2 + l3 * c3)
    e2 = -(dc * rho1 + dd * rho2 + l3 * s3)
    drho1 = (d * e1 - b * e2) / det
    drho2 = (-c * e1 + a * e2) / det
    return LegState(q1, q2, q3, rho1, rho2, drho1, drho2)


def _leg_terms(leg: LegState, body: BodyParams) -> tuple[Array, Array, Array]:
    """One leg's contribution to M, c and g (eq. 5-7 with M', C', g' of eq. 57-59)."""
    l1 = body.thigh_length_m
    m1, m2, m3 = body.thigh_mass_kg, body.shank_mass_kg, body.crank_mass_kg
    lg1, lg2, lg3 = body.thigh_com_m, body.shank_com_m, body.crank_com_m
    i1, i2, i3 = body.thigh_inertia_kg_m2, body.shank_inertia_kg_m2, body.crank_inertia_kg_m2
    g = body.gravity_m_s2
    c2, s2 = np.cos(leg.q2), np.sin(leg.q2)
    m11 = m1 * lg1**2 + m2 * (l1**2 + lg2**2 + 2 * l1 * lg2 * c2) + i1 + i2
    m12 = m2 * (lg2**2 + l1 * lg2 * c2) + i2
    m22 = m2 * lg2**2 + i2
    m33 = m3 * lg3**2 + i3
    r1, r2, r3 = leg.rho1, leg.rho2, 1.0
    inertia = m11 * r1 * r1 + 2 * m12 * r1 * r2 + m22 * r2 * r2 + m33 * r3 * r3
    h = m2 * l1 * lg2 * s2
    # rho^T C'(q', rho) rho with h11 = -h q2', h12 = -h (q1' + q2'), h21 = h q1'
    coriolis = (-h * r2) * r1 * r1 + (-h * (r1 + r2)) * r1 * r2 + (h * r1) * r2 * r1
    coriolis = coriolis + (m11 * leg.drho1 + m12 * leg.drho2) * r1 \
        + (m12 * leg.drho1 + m22 * leg.drho2) * r2
    c1, c12, c3 = np.cos(leg.q1), np.cos(leg.q1 + leg.q2), np.cos(leg.q3)
    g1 = m1 * g * lg1 * c1 + m2 * g * (l1 * c1 + lg2 * c12)
    g2 = m2 * g * lg2 * c12
    g3 = m3 * g * lg3 * c3
    gravity = g1 * r1 + g2 * r2 + g3 * r3
    return inertia, coriolis, gravity


def reduced_terms(q: Array | float, body: BodyParams) -> ReducedTerms:
    """Return M(q), c(q) and g(q) of the reduced dynamics at right-crank angles ``q`` [rad].

    Parameters
    ----------
    q : ndarray or float
        Right crank angles [rad].
    body : BodyParams
        The subject's segment lengths [m], masses [kg], inertias [kg m^2] and crank centre [m].

    Returns
    -------
    ReducedTerms
        Inertia [kg m^2], Coriolis [kg m^2] and gravity [N m] terms, and both legs' joint
        angles.
    """
    qa = np.atleast_1d(np.asarray(q, dtype=np.float64))
    right = _leg(qa, body)
    left = _leg(qa + np.pi, body)
    mr, cr, gr = _leg_terms(right, body)
    ml, cl, gl = _leg_terms(left, body)
    return ReducedTerms(qa, mr + ml, cr + cl, gr + gl, right, left)


def potential_energy(q: Array | float, body: BodyParams) -> Array:
    """Gravitational potential energy of both legs and cranks [J] (gravity along -y).

    Parameters
    ----------
    q : ndarray or float
        Right crank angles [rad].
    body : BodyParams
        The subject's segment lengths [m], masses [kg], inertias [kg m^2] and crank centre [m].

    Returns
    -------
    ndarray
        Potential energy [J] at each angle.
    """
    qa = np.atleast_1d(np.asarray(q, dtype=np.float64))
    total = np.zeros_like(qa)
    for q3 in (qa, qa + np.pi):
        q1, q2 = leg_angles(q3, body)
        y1 = body.thigh_com_m * np.sin(q1)
        y2 = body.thigh_length_m * np.sin(q1) + body.shank_com_m * np.sin(q1 + q2)
        y3 = body.crank_center_m[1] + body.crank_com_m * np.sin(q3)
        total = total + body.gravity_m_s2 * (body.thigh_mass_kg * y1 + body.shank_mass_kg * y2
                                             + body.crank_mass_kg * y3)
    return total
