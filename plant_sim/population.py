"""The simulated population: seed 001's twenty subject models plus the reference subject.

Seed 001 varies a reference subject's maximum muscle force (50-150 %), segment masses (thigh,
shank and foot: 50-150 %) and lengths (75-125 %). Here each subject draws the three factors
independently and uniformly from a seeded generator; subject 0 is the reference (all 100 %).
Lengths scale the thigh and shank and their centres of mass; the seat is adjusted to the
patient, as on a real ergometer (a 75 % leg cannot reach a crank set for a 100 % one): the crank
centre moves along the same line so that the far pedal point uses the same fraction of the leg's
reach; the crank itself (the ergometer's) keeps its length. Masses scale the segment masses;
inertias follow m L^2.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from plant_sim.params import BodyParams

__all__ = ["Subject", "population"]


@dataclass(frozen=True)
class Subject:
    """One simulated patient: body and the force factor of every stimulated muscle group."""

    index: int
    body: BodyParams
    force_scale: float = 1.0
    mass_scale: float = 1.0
    length_scale: float = 1.0

    def as_dict(self) -> dict[str, float]:
        """Return the factors (for tables)."""
        return {"subject": self.index, "force": round(self.force_scale, 3),
                "mass": round(self.mass_scale, 3), "length": round(self.length_scale, 3)}


def scaled_body(ref: BodyParams, mass: float, length: float) -> BodyParams:
    """Return ``ref`` with segment masses times ``mass`` and lengths times ``length``.

    Parameters
    ----------
    ref : BodyParams
        The reference body.
    mass : float
        Factor on every segment mass (and inertia).
    length : float
        Factor on every segment length.

    Returns
    -------
    BodyParams
        The scaled body (inertias scale with mass times length squared).
    """
    ml2 = mass * length**2
    cx, cy = ref.crank_center_m
    d = (cx**2 + cy**2) ** 0.5
    k = (length * (d + ref.crank_length_m) - ref.crank_length_m) / d  # same far-point reach
    return replace(ref, thigh_length_m=ref.thigh_length_m * length,
                   shank_length_m=ref.shank_length_m * length,
                   thigh_com_m=ref.thigh_com_m * length, shank_com_m=ref.shank_com_m * length,
                   thigh_mass_kg=ref.thigh_mass_kg * mass, shank_mass_kg=ref.shank_mass_kg * mass,
                   thigh_inertia_kg_m2=ref.thigh_inertia_kg_m2 * ml2,
                   shank_inertia_kg_m2=ref.shank_inertia_kg_m2 * ml2,
                   crank_center_m=(cx * k, cy * k))


def population(n: int = 20, seed: int = 1, ref: BodyParams = BodyParams()) -> list[Subject]:
    """Return the reference subject (index 0) and ``n`` subjects drawn with ``seed``.

    Parameters
    ----------
    n : int
        Subjects drawn besides the reference.
    seed : int
        Seed of the draw.
    ref : BodyParams
        The reference body.

    Returns
    -------
    list of Subject
        ``n + 1`` subjects; index 0 is the reference (force 1, no scaling).
    """
    rng = np.random.default_rng(seed)
    out = [Subject(0, ref)]
    for i in range(1, n + 1):
        force, mass = rng.uniform(0.5, 1.5, size=2)
        length = rng.uniform(0.75, 1.25)
        out.append(Subject(i, scaled_body(ref, float(mass), float(length)), float(force),
                           float(mass), float(length)))
    return out
