"""Session phases and the only transitions between them (``contracts.md``, Phases).

| from | event | to |
|---|---|---|
| idle | clinician ``arm`` | armed |
| armed | patient start (per start policy) | running |
| running | patient switch (stop) | armed |
| running | menu pause, crank state stale, required node silent | paused |
| paused | menu resume, with fresh crank state | running |
| paused | patient switch (stop) | armed |
| armed, paused | clinician ``disarm`` | idle |
| any | estop, link/device error, node gone, loop overrun, controller fault | estop |
| estop | clinician ``reset`` | idle |

Output is zero in every phase but ``running`` and at every transition; :mod:`safety.supervisor`
enforces that. The gateway asks for transitions; this module decides.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

__all__ = ["FAULT_EVENTS", "TRANSITIONS", "Event", "Phase", "PhaseMachine", "Transition",
           "next_phase"]


class Phase(Enum):
    """Session phase."""

    IDLE = "idle"
    ARMED = "armed"
    RUNNING = "running"
    PAUSED = "paused"
    ESTOP = "estop"


class Event(Enum):
    """Something that asks for a phase transition."""

    ARM = "arm"
    DISARM = "disarm"
    START = "start"
    STOP = "stop"
    PAUSE = "pause"
    CRANK_STALE = "crank_stale"
    NODE_SILENT = "node_silent"
    RESUME = "resume"
    ESTOP = "estop"
    LINK_ERROR = "link_error"
    DEVICE_ERROR = "device_error"
    NODE_GONE = "node_gone"
    LOOP_OVERRUN = "loop_overrun"
    CONTROLLER_FAULT = "controller_fault"
    JOURNAL_ERROR = "journal_error"
    RESET = "reset"


FAULT_EVENTS = frozenset({Event.ESTOP, Event.LINK_ERROR, Event.DEVICE_ERROR, Event.NODE_GONE,
                          Event.LOOP_OVERRUN, Event.CONTROLLER_FAULT, Event.JOURNAL_ERROR})
"""Events that latch estop from any phase."""

TRANSITIONS: dict[tuple[Phase, Event], Phase] = {
    (Phase.IDLE, Event.ARM): Phase.ARMED,
    (Phase.ARMED, Event.START): Phase.RUNNING,
    (Phase.RUNNING, Event.STOP): Phase.ARMED,
    (Phase.RUNNING, Event.PAUSE): Phase.PAUSED,
    (Phase.RUNNING, Event.CRANK_STALE): Phase.PAUSED,
    (Phase.RUNNING, Event.NODE_SILENT): Phase.PAUSED,
    (Phase.PAUSED, Event.RESUME): Phase.RUNNING,
    (Phase.PAUSED, Event.STOP): Phase.ARMED,
    (Phase.ARMED, Event.DISARM): Phase.IDLE,
    (Phase.PAUSED, Event.DISARM): Phase.IDLE,
    (Phase.ESTOP, Event.RESET): Phase.IDLE,
    **{(p, e): Phase.ESTOP for p in Phase for e in FAULT_EVENTS if p is not Phase.ESTOP},
}
"""The complete transition table; any pair not listed is refused."""


@dataclass(frozen=True)
class Transition:
    """The answer to a transition request."""

    event: Event
    before: Phase
    after: Phase
    accepted: bool
    reason: str

    @property
    def changed(self) -> bool:
        """Whether the phase changed."""
        return self.accepted and self.before is not self.after


def next_phase(phase: Phase, event: Event, *, crank_fresh: bool = True) -> Phase | None:
    """Return the phase after ``event``, or ``None`` if the table refuses it.

    ``resume`` is refused without fresh crank state (``crank_fresh=False``).

    Parameters
    ----------
    phase : Phase
        The present phase.
    event : Event
        What is asked.
    crank_fresh : bool
        Whether crank state is fresh (a resume needs it).

    Returns
    -------
    Phase or None
        The next phase, or None if the transition table refuses the event.
    """
    if event is Event.RESUME and not crank_fresh:
        return None
    return TRANSITIONS.get((phase, event))


class PhaseMachine:
    """Holds the current phase and applies the transition table."""

    def __init__(self) -> None:
        self._phase = Phase.IDLE

    @property
    def phase(self) -> Phase:
        """The current phase (``idle`` at start-up)."""
        return self._phase

    def request(self, event: Event, reason: str = "", *, crank_fresh: bool = True) -> Transition:
        """Ask for a transition; return what happened (never raises for a refusal).

        Parameters
        ----------
        event : Event
            What is asked.
        reason : str
            Why (kept in the transition).
        crank_fresh : bool
            Whether crank state is fresh (a resume needs it).

        Returns
        -------
        Transition
            Before, after, accepted and reason; ``changed`` when the phase moved.
        """
        before = self._phase
        after = next_phase(before, event, crank_fresh=crank_fresh)
        if after is None:
            why = ("no fresh crank state" if event is Event.RESUME and not crank_fresh
                   and before is Phase.PAUSED else f"{event.value} not allowed in {before.value}")
            return Transition(event, before, before, False, why)
        self._phase = after
        return Transition(event, before, after, True, reason or event.value)
