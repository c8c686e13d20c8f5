from __future__ import annotations

import pytest

from safety.phases import Event, Phase, PhaseMachine, next_phase

I, A, R, P, E = Phase.IDLE, Phase.ARMED, Phase.RUNNING, Phase.PAUSED, Phase.ESTOP  # noqa: E741
FAULTS = [Event.ESTOP, Event.LINK_ERROR, Event.DEVICE_ERROR, Event.NODE_GONE, Event.LOOP_OVERRUN,
          Event.CONTROLLER_FAULT, Event.JOURNAL_ERROR]  # the last two: extensions of the table

# The transition table of contracts.md, written out independently of safety.phases.
EXPECTED = {
    (I, Event.ARM): A, (A, Event.START): R, (R, Event.STOP): A,
    (R, Event.PAUSE): P, (R, Event.CRANK_STALE): P, (R, Event.NODE_SILENT): P,
    (P, Event.RESUME): R, (P, Event.STOP): A, (A, Event.DISARM): I, (P, Event.DISARM): I,
    (E, Event.RESET): I,
}
for _p in (I, A, R, P):
    for _e in FAULTS:
        EXPECTED[(_p, _e)] = E


@pytest.mark.parametrize("phase", list(Phase))
@pytest.mark.parametrize("event", list(Event))
def test_every_pair_of_the_table(phase: Phase, event: Event) -> None:
    assert next_phase(phase, event) == EXPECTED.get((phase, event))


def test_resume_needs_fresh_crank_state() -> None:
    assert next_phase(P, Event.RESUME, crank_fresh=False) is None


def test_reset_never_returns_to_running() -> None:
    for start in Phase:
        assert next_phase(start, Event.RESET) in (None, I)


def test_machine_starts_idle_and_latches_estop() -> None:
    m = PhaseMachine()
    assert m.phase is I
    assert m.request(Event.START).accepted is False
    m.request(Event.ARM)
    m.request(Event.START)
    assert m.phase is R
    tr = m.request(Event.LINK_ERROR, "serial unplugged")
    assert tr.changed and m.phase is E and tr.reason == "serial unplugged"
    for ev in (Event.ARM, Event.START, Event.RESUME, Event.DISARM):
        assert not m.request(ev).accepted
        assert m.phase is E
    m.request(Event.RESET)
    assert m.phase is I
