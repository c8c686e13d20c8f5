"""Every cycling controller by name, built from what the session knows (pattern, torque map)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from gateway.cycling.c2c import C2CFuzzy, C2CPid
from gateway.cycling.controllers import CyclingController, OpenLoop, PidCadence, RiseCycling
from gateway.cycling.fuzzy import FuzzyCycling, FuzzyGains
from gateway.cycling.identify import RelayIdentification, SubjectGains
from gateway.cycling.ilc import PidChannelLearning
from gateway.cycling.pattern import StimPattern
from gateway.cycling.torque_map import TorqueMap
from safety.errors import ConfigError

__all__ = ["CONTROLLERS", "ControllerContext", "make_controller"]


@dataclass(frozen=True)
class ControllerContext:
    """What a controller may be built from: the pattern, a torque map, the patient's gains.

    The torque map and the gains are optional; ``pid`` and ``rise`` use identified gains
    (:mod:`gateway.cycling.identify`), the others keep their own.
    """

    pattern: StimPattern
    torque_map: TorqueMap | None = None
    gains: SubjectGains | None = None

    def torques(self) -> TorqueMap:
        """Return the model's torque map, or one from the pattern (``TorqueMap.from_pattern``)."""
        return self.torque_map or TorqueMap.from_pattern(self.pattern)


CONTROLLERS: dict[str, Callable[[ControllerContext], CyclingController]] = {
    "rise": lambda c: RiseCycling(c.gains.rise()) if c.gains else RiseCycling(),
    "open_loop": lambda c: OpenLoop(),
    "pid": lambda c: PidCadence(c.gains.pid_kp, c.gains.pid_ki) if c.gains else PidCadence(),
    "fuzzy": lambda c: FuzzyCycling(c.torques()),
    "fuzzy_table1": lambda c: FuzzyCycling(c.torques(), FuzzyGains()),
    "c2c": lambda c: C2CFuzzy(c.pattern, adjust=True),
    "c2c_fixed": lambda c: C2CFuzzy(c.pattern, adjust=False),
    "c2c_pid": lambda c: C2CPid(c.pattern),
    "identify": lambda c: RelayIdentification(),
    "pid_ilc": lambda c: (PidChannelLearning(kp=c.gains.pid_kp, ki=c.gains.pid_ki) if c.gains
                          else PidChannelLearning()),
}
"""Controller name -> factory (``[menu]`` ``controller_next`` walks the configured ones)."""


def make_controller(name: str, context: ControllerContext) -> CyclingController:
    """Return a new controller by name; raise :class:`ConfigError` for an unknown one.

    Parameters
    ----------
    name : str
        A name of :data:`CONTROLLERS` (``pid``, ``rise``, ...).
    context : ControllerContext
        The stimulation pattern and, if known, a torque map.

    Returns
    -------
    CyclingController
        A fresh controller.
    """
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise ConfigError(f"unknown controller {name!r}: known {sorted(CONTROLLERS)}") from None
    return factory(context)
