"""Body and ergometer parameters of the FES-cycling plant (seed 000), with their sources.

The seed gives no numbers; the defaults follow ``domain.md`` section 3: body mass 70 kg,
thigh and shank 0.43 m, crank radius 0.15 m (OpenSim FES-cycling model: 0.153 m), crank
centre 0.70 m in front of and 0.05 m above the hip (recumbent); segment masses by Winter's
fractions (thigh 0.100 M, shank + foot 0.061 M), centre of mass at 0.433 L from the proximal
joint, radius of gyration 0.323 L (thigh) and 0.416 L (shank + foot), I = m (Rg L)^2.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from safety.cli import read_json_file
from safety.errors import ConfigError

__all__ = ["BodyParams", "ErgometerParams", "MuscleParams"]

BODY_MASS_KG = 70.0
THIGH_M, SHANK_M = 0.43, 0.43


@dataclass(frozen=True)
class BodyParams:
    """One leg's segments (both legs alike), the crank and gravity (SI units)."""

    thigh_length_m: float = THIGH_M
    shank_length_m: float = SHANK_M
    crank_length_m: float = 0.15
    thigh_mass_kg: float = 0.100 * BODY_MASS_KG
    shank_mass_kg: float = 0.061 * BODY_MASS_KG
    crank_mass_kg: float = 0.3
    thigh_com_m: float = 0.433 * THIGH_M
    shank_com_m: float = 0.433 * SHANK_M
    crank_com_m: float = 0.075
    thigh_inertia_kg_m2: float = 0.100 * BODY_MASS_KG * (0.323 * THIGH_M) ** 2
    shank_inertia_kg_m2: float = 0.061 * BODY_MASS_KG * (0.416 * SHANK_M) ** 2
    crank_inertia_kg_m2: float = 0.3 * 0.15**2 / 12
    crank_center_m: tuple[float, float] = (0.70, 0.05)
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        object.__setattr__(self, "crank_center_m", tuple(float(v) for v in self.crank_center_m))
        for f in fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            if any(not isinstance(x, int | float) or isinstance(x, bool) for x in vals):
                raise ConfigError(f"body parameter {f.name} must be a number, got {v!r}")
            if not all(math.isfinite(x) for x in vals):
                raise ConfigError(f"body parameter {f.name} must be finite, got {v!r}")
        if min(self.thigh_length_m, self.shank_length_m, self.crank_length_m) <= 0:
            raise ConfigError("segment lengths must be positive")
        for name in ("thigh_mass_kg", "shank_mass_kg", "crank_mass_kg", "thigh_inertia_kg_m2",
                     "shank_inertia_kg_m2", "crank_inertia_kg_m2"):
            if getattr(self, name) < 0:
                raise ConfigError(f"body parameter {name} must not be negative, "
                                  f"got {getattr(self, name)!r}")
        for segment in ("thigh", "shank", "crank"):
            com, length = getattr(self, f"{segment}_com_m"), getattr(self, f"{segment}_length_m")
            if not 0 <= com <= length:
                raise ConfigError(f"body parameter {segment}_com_m must lie on the {segment} "
                                  f"(0-{length:g} m from its proximal joint), got {com!r}")
        cx, cy = self.crank_center_m
        far = (cx**2 + cy**2) ** 0.5 + self.crank_length_m
        near = (cx**2 + cy**2) ** 0.5 - self.crank_length_m
        reach = self.thigh_length_m + self.shank_length_m
        if far >= reach or near <= abs(self.thigh_length_m - self.shank_length_m):
            raise ConfigError(
                f"the pedal leaves the leg's reach over a revolution: hip-pedal distance "
                f"{near:.3f}-{far:.3f} m, leg reach "
                f"{abs(self.thigh_length_m - self.shank_length_m):.3f}-{reach:.3f} m "
                "(move the crank centre or change the lengths)")

    @classmethod
    def from_json(cls, path: str | os.PathLike[str]) -> BodyParams:
        """Read BODY.json (``contracts.md``: ``plant_sim model --params``).

        Parameters
        ----------
        path : str or os.PathLike
            BODY.json: every field of :class:`BodyParams` in SI units (a missing or unknown
            field is an error).

        Returns
        -------
        BodyParams
            The subject's body.
        """
        p = Path(path)
        data = read_json_file(p, "body parameter file")
        if not isinstance(data, dict):
            raise ConfigError(f"{p}: expected a JSON object of body parameters")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"{p}: unknown body parameter(s) {unknown}; known: {sorted(known)}")
        missing = sorted(known - set(data))
        if missing:  # contracts.md: BODY.json holds every field (no silent reference values)
            raise ConfigError(f"{p}: missing body parameter(s) {missing}")
        try:
            return cls(**data)
        except TypeError as err:
            raise ConfigError(f"{p}: {err}") from err

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready mapping."""
        d = asdict(self)
        d["crank_center_m"] = list(self.crank_center_m)
        return d


@dataclass(frozen=True)
class ErgometerParams:
    """Ergometer load on the crank: flywheel inertia, viscous friction, resistance torque."""

    inertia_kg_m2: float = 0.0
    viscous_Nm_s: float = 0.0
    resistance_Nm: float = 0.0
    resistance_smoothing_rad_s: float = 0.05


@dataclass(frozen=True)
class MuscleParams:
    """Muscle model (seed 000 eq. 36-48) plus the physiological extras (off by default).

    ``eta`` scales the effective force ratios 84:221:34:30:95:45 (eq. 40-41) [N per unit
    input]. ``activation_tau_s`` (first-order activation, Veltink 1992: 0.26 s),
    ``threshold_mA``/``saturation_mA`` (recruitment), and fatigue are used only when
    ``physiological`` is true; the seed case stays the seed case.
    """

    eta: float = 0.1
    pennation_rad: float = 0.7853981633974483
    moment_arm: float = 1.0
    physiological: bool = False
    activation_tau_s: float = 0.26
    threshold_mA: float = 20.0
    saturation_mA: float = 60.0
    fatigue: bool = False
    fatigue_min: float = 0.2
    fatigue_tau_s: float = 30.0
    recovery_tau_s: float = 50.0


ARTIFACT_RATIO = 50.0
"""The demo patient's stimulation artefact: pulse spike at Cz of the strongest channel over the
patient's upper-beta RMS (issue 23's upper end); the EOG's spikes the same over 1.2 uV
(``scripts/eog_stimulation.py``)."""
