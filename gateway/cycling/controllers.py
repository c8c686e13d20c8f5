"""Cycling controllers behind one interface, and the registry ``controller_next`` walks.

A controller turns crank state into one normalised stimulation level in [0, 1]; the
:class:`~gateway.cycling.pattern.StimPattern` spreads it over the channels by crank angle and
the patient's profile turns it into mA and us. Controllers are step functions of the time they
are given (no clock of their own). ``mode.intensity`` is the level itself for ``open_loop`` and
the ceiling of the level for closed-loop controllers (the clinician's "not stronger than").

- ``rise``: seed 000's RISE cadence tracking (:mod:`gateway.cycling.rise`), re-based on every
  start and target change so that the desired cadence ramps (4 s) from the present cadence.
- ``open_loop``: a constant level (the classic fixed-pattern FES cycling).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any

from gateway.cycling.rise import U_SATURATION, RiseController, RiseGains
from safety.errors import ConfigError

__all__ = ["CONTROLLERS", "CyclingController", "Mode", "OpenLoop", "RiseCycling",
           "make_controller"]

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True)
class Mode:
    """What the patient selected: controller, cadence target [rpm] and intensity [0, 1]."""

    controller: str = "rise"
    cadence_target_rpm: float = 48.0
    intensity: float = 0.5

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (the ``mode`` field of ``state`` and ``controller``)."""
        return asdict(self)


class CyclingController(ABC):
    """A cycling control law at the control rate."""

    name = "controller"

    @abstractmethod
    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Start afresh at time ``t_s`` [s] from the present crank state."""

    @abstractmethod
    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the stimulation level in [0, 1] at ``t_s`` [s]."""


class OpenLoop(CyclingController):
    """A constant level: ``mode.intensity``."""

    name = "open_loop"

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Nothing to forget."""

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return ``mode.intensity`` clipped to [0, 1]."""
        return min(max(mode.intensity, 0.0), 1.0)


class RiseCycling(CyclingController):
    """RISE cadence tracking; level = clip(u / u_saturation) capped by ``mode.intensity``.

    The crank angle arrives wrapped to [0, 2 pi); RISE needs it continuous, so it is unwrapped
    here (steps of less than half a turn per control period, i.e. below 800 rpm at 40 Hz).
    """

    name = "rise"

    def __init__(self, gains: RiseGains = RiseGains()) -> None:
        self.gains = gains
        self._law: RiseController | None = None
        self._t0_s = 0.0
        self._target_rpm: float | None = None
        self._last_wrapped: float | None = None
        self._turns = 0

    def _unwrap(self, angle_rad: float) -> float:
        if self._last_wrapped is not None:
            d = angle_rad - self._last_wrapped
            if d > math.pi:
                self._turns -= 1
            elif d < -math.pi:
                self._turns += 1
        self._last_wrapped = angle_rad
        return angle_rad + 2.0 * math.pi * self._turns

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Re-base the desired trajectory at the present angle and cadence."""
        self._last_wrapped, self._turns = None, 0
        q = self._unwrap(angle_rad)
        self._t0_s = t_s
        self._target_rpm = mode.cadence_target_rpm
        self._law = RiseController(self.gains, q0_rad=q,
                                   target_rad_s=-mode.cadence_target_rpm / RPM_PER_RAD_S,
                                   start_rad_s=cadence_rad_s)

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Mode) -> float:
        """Return the level; a new cadence target re-bases the trajectory first."""
        if self._law is None or mode.cadence_target_rpm != self._target_rpm:
            self.reset(t_s, angle_rad, cadence_rad_s, mode)
        assert self._law is not None
        u = self._law.step(t_s - self._t0_s, self._unwrap(angle_rad), cadence_rad_s, dt_s)
        level = min(max(u, 0.0), U_SATURATION) / U_SATURATION
        return min(level, max(mode.intensity, 0.0))


CONTROLLERS: dict[str, type[CyclingController]] = {"rise": RiseCycling, "open_loop": OpenLoop}
"""Controller name -> class (``[menu]`` ``controller_next`` cycles through the configured ones)."""


def make_controller(name: str) -> CyclingController:
    """Return a new controller by name; raise :class:`ConfigError` for an unknown one."""
    try:
        return CONTROLLERS[name]()
    except KeyError:
        raise ConfigError(f"unknown controller {name!r}: known {sorted(CONTROLLERS)}") from None
