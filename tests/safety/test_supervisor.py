"""The stop bounds of design.md, proved on an injected clock (no sleeps)."""

from __future__ import annotations

from pathlib import Path

import pytest

from safety.clock import ManualClock
from safety.command import SafeStimCommand
from safety.journal import Journal, read_journal
from safety.limits import StimLimits
from safety.phases import Event, Phase
from safety.supervisor import Supervisor

from .helpers import PERIOD_NS, req

LIM = StimLimits()


class Rig:
    """A supervisor on a manual clock with a recording output sink."""

    def __init__(self, journal: Journal | None = None, required: tuple[str, ...] = ("bci",)):
        self.clock = ManualClock(1_000_000_000)
        self.sent: list[tuple[int, SafeStimCommand]] = []
        self.sup = Supervisor(LIM, output=self._sink, journal=journal, clock=self.clock,
                              required_nodes=required)

    def _sink(self, command: SafeStimCommand) -> None:
        self.sent.append((self.clock.monotonic_ns(), command))

    def feed(self) -> None:
        t = self.clock.monotonic_ns()
        self.sup.crank(t, -5.0)
        for node in self.sup.required_nodes:
            self.sup.heartbeat(node, t)

    def tick(self, *, feed: bool = True, amp: float = 20.0) -> SafeStimCommand:
        self.clock.advance_ns(PERIOD_NS)
        if feed:
            self.feed()
        return self.sup.step(req(self.clock.monotonic_ns(), (1, amp, 300.0)))

    def start(self, steps: int = 60) -> None:
        self.feed()
        self.sup.request(Event.ARM, user="clin")
        assert self.sup.request(Event.START).changed
        for _ in range(steps):
            self.tick()
        assert self.sent[-1][1].amplitude(1) > 0


def test_zero_at_start_up_and_start_needs_arm_and_crank() -> None:
    rig = Rig()
    assert rig.sup.phase is Phase.IDLE and rig.sup.last_command.is_zero
    assert rig.tick().is_zero
    assert not rig.sup.request(Event.START).accepted
    rig.sup.request(Event.ARM)
    rig.clock.advance_s(1.0)  # crank state is now stale
    tr = rig.sup.request(Event.START)
    assert not tr.accepted and "crank" in tr.reason


@pytest.mark.parametrize("event", [Event.STOP, Event.ESTOP, Event.PAUSE])
def test_stop_and_estop_zero_at_once(event: Event) -> None:
    rig = Rig()
    rig.start()
    t = rig.clock.monotonic_ns()
    rig.sup.request(event)
    assert rig.sent[-1] == (t, rig.sent[-1][1]) and rig.sent[-1][1].is_zero  # same instant
    assert rig.tick().is_zero


def test_crank_stale_pauses_at_the_next_period() -> None:
    rig = Rig()
    rig.start()
    last_crank = rig.clock.monotonic_ns()
    outs = []
    for _ in range(20):
        rig.clock.advance_ns(PERIOD_NS)
        rig.sup.heartbeat("bci", rig.clock.monotonic_ns())
        outs.append((rig.clock.monotonic_ns(), rig.sup.step(req(rig.clock.monotonic_ns(),
                                                                  (1, 20.0, 300.0)))))
    first_zero = next(t for t, c in outs if c.is_zero)
    assert first_zero - last_crank <= LIM.crank_stale_s * 1e9 + PERIOD_NS
    assert all(not c.is_zero for t, c in outs if t - last_crank <= LIM.crank_stale_s * 1e9)
    assert rig.sup.phase is Phase.PAUSED


def test_required_node_silent_pauses_within_one_period() -> None:
    rig = Rig()
    rig.start()
    last_hb = rig.clock.monotonic_ns()
    first_zero = None
    for _ in range(60):
        rig.clock.advance_ns(PERIOD_NS)
        rig.sup.crank(rig.clock.monotonic_ns(), -5.0)
        c = rig.sup.step(req(rig.clock.monotonic_ns(), (1, 20.0, 300.0)))
        if c.is_zero and first_zero is None:
            first_zero = rig.clock.monotonic_ns()
    assert first_zero is not None
    assert first_zero - last_hb <= LIM.heartbeat_timeout_s * 1e9 + PERIOD_NS
    assert rig.sup.phase is Phase.PAUSED


def test_node_gone_and_link_error_latch_estop_at_once() -> None:
    rig = Rig()
    rig.start()
    assert rig.sup.node_gone("eog") is None  # not required
    tr = rig.sup.node_gone("bci")
    assert tr is not None and tr.after is Phase.ESTOP and rig.sent[-1][1].is_zero
    for ev in (Event.ARM, Event.START, Event.RESUME):
        rig.sup.request(ev)
        assert rig.sup.phase is Phase.ESTOP
    assert rig.tick().is_zero
    rig.sup.request(Event.RESET)
    assert rig.sup.phase is Phase.IDLE


def test_resume_needs_fresh_crank_state() -> None:
    rig = Rig()
    rig.start()
    rig.sup.request(Event.PAUSE)
    rig.clock.advance_s(0.5)
    assert not rig.sup.request(Event.RESUME).accepted
    rig.feed()
    assert rig.sup.request(Event.RESUME).after is Phase.RUNNING
    out = rig.tick()
    assert out.amplitude(1) < 1.0  # the set-point ramps again after a transition


def test_loop_overrun_latches_estop() -> None:
    rig = Rig()
    rig.start()
    rig.clock.advance_s(LIM.loop_watchdog_s + 0.01)
    tr = rig.sup.check_loop()
    assert tr is not None and tr.after is Phase.ESTOP and rig.sent[-1][1].is_zero


def test_journal_order_and_findings(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    with Journal(path) as journal:
        rig = Rig(journal)
        rig.start(steps=60)
        rig.sup.request(Event.ESTOP, user="clin")
    recs = read_journal(path)
    phases = [(r["before"], r["after"]) for r in recs if r["kind"] == "phase"]
    assert phases == [("idle", "armed"), ("armed", "running"), ("running", "estop")]
    starts = [r for r in recs if r["kind"] == "decision_start"]
    assert any(r["reason"] == "slew" and r["ch"] == 1 for r in starts)
    assert len(starts) < 5  # start/end records, not one per clamped step
    assert [r["seq"] for r in recs] == sorted(r["seq"] for r in recs)
