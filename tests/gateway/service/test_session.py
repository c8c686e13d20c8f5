"""Session control on a manual clock: start policies, menu, stops, watchdogs, publication."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import pytest

from gateway.service.session import Session
from safety.clock import ManualClock
from safety.command import SafeStimCommand
from safety.journal import Journal, read_journal
from safety.phases import Event, Phase
from safety.supervisor import Supervisor
from tests.gateway.helpers import RecordingOutbox, session_config

PERIOD_NS = 25_000_000


class Rig:
    """A session on a manual clock with a crank turning forward at 48 rpm."""

    def __init__(self, journal: Journal | None = None, **cfg: Any) -> None:
        self.cfg = session_config(**cfg)
        self.clock = ManualClock(1_000_000_000)
        self.sent: list[SafeStimCommand] = []
        self.sup = Supervisor(self.cfg.limits, output=self.sent.append, clock=self.clock,
                              journal=journal, required_nodes=self.cfg.required_nodes)
        self.out = RecordingOutbox()
        self.s = Session(self.cfg, self.sup, self.out, journal)
        self.s.publish_initial()
        self.angle = 1.0
        self.cadence = -48 * 2 * math.pi / 60

    def tick(self, n: int = 1, *, crank: bool = True, beats: tuple[str, ...] = ()) -> None:
        for _ in range(n):
            self.clock.advance_ns(PERIOD_NS)
            if crank:
                self.angle = (self.angle + self.cadence * PERIOD_NS / 1e9) % (2 * math.pi)
                self.s.crank(self.clock.monotonic_ns(), self.angle, self.cadence)
            for b in beats:
                self.s.heartbeat(b, self.clock.monotonic_ns())
            self.s.control_step()

    def armed(self) -> Rig:
        self.tick()
        self.s.clinician("arm", "dr")
        return self

    @property
    def phase(self) -> Phase:
        return self.sup.phase


def test_switch_alone_does_not_start_under_switch_confirm() -> None:
    r = Rig().armed()
    r.s.switch(10.0)
    r.tick(20)
    assert r.phase is Phase.ARMED
    assert all(c.is_zero for c in r.sent)
    r.s.gaze(10.5 + r.cfg.confirm_window_s, "U", "short")  # too late
    assert r.phase is Phase.ARMED
    r.s.switch(20.0)
    r.s.gaze(21.0, "U", "long")
    assert r.phase is Phase.RUNNING
    assert r.out.phases == ["idle", "armed", "running"]


def test_confirm_without_a_switch_and_cancel() -> None:
    r = Rig().armed()
    r.s.gaze(5.0, "U", None)
    assert r.phase is Phase.ARMED and r.s.last_refusal is not None
    r.s.switch(6.0)
    r.s.gaze(6.5, "D", "short")  # cancel
    r.s.gaze(7.0, "U", "short")
    assert r.phase is Phase.ARMED


@pytest.mark.parametrize(("policy", "starts_after_one"), [("switch", True),
                                                          ("double_switch", False)])
def test_other_policies(policy: str, starts_after_one: bool) -> None:
    r = Rig(start_policy=policy).armed()
    r.s.switch(3.0)
    assert (r.phase is Phase.RUNNING) is starts_after_one
    if not starts_after_one:
        r.s.switch(3.0 + r.cfg.confirm_window_s + 0.1)  # too late: becomes the first again
        assert r.phase is Phase.ARMED
        r.s.switch(3.0 + r.cfg.confirm_window_s + 1.0)
        assert r.phase is Phase.RUNNING


def test_switch_stops_at_once_without_confirmation() -> None:
    r = Rig(start_policy="switch").armed()
    r.s.switch(1.0)
    r.tick(80)  # 2 s: the ramp brings channels on
    assert any(not c.is_zero for c in r.sent)
    n = len(r.sent)
    r.s.switch(3.0)
    assert r.phase is Phase.ARMED
    assert r.sent[n].is_zero  # the very next output, in the same call
    r.tick(5)
    assert all(c.is_zero for c in r.sent[n:])
    assert r.out.stims[-1].is_zero


def test_stimulation_follows_the_pattern_and_profile() -> None:
    r = Rig(start_policy="switch", controller="open_loop", intensity=1.0).armed()
    r.s.switch(1.0)
    r.tick(240)  # 6 s at 48 rpm: several revolutions
    on = [c for c in r.sent if not c.is_zero]
    assert on
    prof = r.cfg.profile
    for c in on:
        for o in c.channels:
            ch = prof.channels[o.ch]
            assert o.amplitude_mA <= ch.max_mA + 1e-9
            assert o.pulse_width_us <= ch.pulse_width_us + 1e-9
    seen = {o.ch for c in on for o in c.channels}
    assert seen == set(prof.channels)  # every channel's arc is crossed in a revolution


def test_menu_changes_mode_and_publishes_once_per_change(tmp_path: Path) -> None:
    with Journal(tmp_path / "j.jsonl") as j:
        r = Rig(journal=j)
        journaled: list[int] = []  # mode records on disk when each state is put
        r.out.on_state = lambda phase: journaled.append(
            sum(x.get("kind") == "mode" for x in read_journal(tmp_path / "j.jsonl")))
        r.s.gaze(1.0, "R", "short")
        r.s.gaze(2.0, "R", "long")
        r.s.gaze(3.0, "UL", "short")
        r.tick(3)
    modes = [s["mode"] for s in r.out.states]
    assert [m["cadence_target_rpm"] for m in modes] == [48.0, 53.0, 53.0, 53.0]
    assert [m["intensity"] for m in modes] == [0.5, 0.5, 0.55, 0.55]
    assert [m["controller"] for m in modes] == ["rise", "rise", "rise", "open_loop"]
    # each change is on disk before it is published (changes in one batch share one fsync)
    assert len(journaled) == 3 and all(n >= k + 1 for k, n in enumerate(journaled))
    assert len(r.out.controllers) == 4


def test_cadence_and_intensity_bounds() -> None:
    r = Rig(cadence_target_rpm=58.0, intensity=1.0)
    r.s.gaze(1.0, "R", "short")
    r.s.gaze(2.0, "R", "short")
    r.s.gaze(3.0, "R", "long")
    assert r.s.mode.cadence_target_rpm == 60.0 and r.s.mode.intensity == 1.0
    assert len(r.out.states) == 2  # only the first change was one


def test_pause_resume_and_stale_crank() -> None:
    r = Rig(start_policy="switch").armed()
    r.s.switch(1.0)
    r.s.gaze(2.0, "DL", None)
    assert r.phase is Phase.PAUSED
    r.s.gaze(3.0, "DR", None)
    assert r.phase is Phase.RUNNING
    r.tick(int(0.2 / 0.025) + 2, crank=False)
    assert r.phase is Phase.PAUSED and "crank" in r.out.states[-1]["reason"]
    r.s.gaze(4.0, "DR", None)  # no fresh crank state
    assert r.phase is Phase.PAUSED
    r.tick()
    r.s.gaze(5.0, "DR", None)
    assert r.phase is Phase.RUNNING


def test_required_nodes_gate_the_start_and_their_loss_latches_estop() -> None:
    r = Rig(start_policy="switch", required_nodes=["bci"]).armed()
    r.s.switch(1.0)
    assert r.phase is Phase.ARMED and "bci" in r.s.last_refusal["reason"]  # type: ignore[index]
    r.s.node_alive("bci")
    r.tick(beats=("bci",))
    r.s.switch(2.0)
    assert r.phase is Phase.RUNNING
    r.tick(int(1.0 / 0.025) + 2)  # no heartbeats for more than 1 s
    assert r.phase is Phase.PAUSED
    r.s.node_gone("bci")
    assert r.phase is Phase.ESTOP and r.sent[-1].is_zero
    r.s.node_gone("someone_else")
    r.s.clinician("reset", "dr")
    assert r.out.phases[-2:] == ["estop", "idle"]


def test_fault_and_clinician_estop() -> None:
    r = Rig(start_policy="switch").armed()
    r.s.switch(1.0)
    r.s.fault(Event.LINK_ERROR, "port lost")
    assert r.phase is Phase.ESTOP and r.out.states[-1]["reason"] == "port lost"
    r.s.switch(2.0)  # the patient cannot leave estop
    r.s.clinician("arm", "dr")
    assert r.phase is Phase.ESTOP
    r.s.clinician("reset", "dr")
    r.s.clinician("arm", "dr")
    r.s.clinician("estop", "dr")
    assert r.out.phases == ["idle", "armed", "running", "estop", "idle", "armed", "estop"]


@pytest.mark.parametrize(("start", "end"), [("running", "idle"), ("armed", "idle"),
                                            ("estop", "estop"), ("idle", "idle")])
def test_shutdown_zeroes_and_disarms(start: str, end: str) -> None:
    r = Rig(start_policy="switch").armed()
    if start == "running":
        r.s.switch(1.0)
        r.tick(40)
    elif start == "estop":
        r.s.clinician("estop", "dr")
    elif start == "idle":
        r.s.clinician("disarm", "dr")
    r.s.shutdown()
    assert r.phase.value == end and r.sent[-1].is_zero


def test_the_state_is_published_before_the_phase_is_logged(
        caplog: pytest.LogCaptureFixture) -> None:
    """The log line of a transition is not on the way to the published state (issue 16/11)."""
    r = Rig(start_policy="switch").armed()
    r.tick(2)
    order: list[str] = []
    r.out.on_state = lambda phase: order.append(f"state {phase}")

    class Spy(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if record.getMessage().startswith("phase "):
                order.append("log")

    spy = Spy()
    logging.getLogger("safety.supervisor").addHandler(spy)
    try:
        with caplog.at_level(logging.INFO, "safety.supervisor"):
            r.s.switch(1.0)
            r.s.switch(2.0)
    finally:
        logging.getLogger("safety.supervisor").removeHandler(spy)
    assert order == ["state running", "log", "state armed", "log"]


def test_a_start_sends_no_second_zero_but_a_stop_does() -> None:
    """A start from a delivered zero has nothing to stop; a stop always sends its zero."""
    r = Rig(start_policy="switch").armed()
    r.tick(2)
    n = len(r.sent)
    r.s.switch(1.0)
    assert r.phase is Phase.RUNNING and len(r.sent) == n and r.sent[-1].is_zero
    r.tick(10)
    n = len(r.sent)
    r.s.switch(2.0)
    assert r.phase is Phase.ARMED and len(r.sent) == n + 1 and r.sent[-1].is_zero


def test_stim_tells_when_its_pulse_train_began() -> None:
    """``train_t0_s`` (issue 23): constant while the output is on at one frequency (channels
    come and go in their arcs, the channel list keeps its period), None at zero; the same in
    each stream's time, offset as the gateway estimates it, fixed for the train."""
    r = Rig(start_policy="switch", controller="open_loop").armed()
    offsets = {"eeg": 100.0}
    r.s._stream_offsets = lambda: dict(offsets)
    r.tick(2)
    r.s.switch(1.0)
    r.tick(100)
    offsets["eeg"] = 100.002  # the estimate moves: t_stream_s follows, the train's start not
    r.tick(100)
    on = [(c, t, st) for c, t, st in zip(r.out.stims, r.out.trains, r.out.streams,
                                         strict=True) if not c.is_zero]
    assert on, "the session never stimulated"
    assert len({tuple(o.ch for o in c.channels) for c, _, _ in on}) > 1, "arcs never moved"
    assert len({t for _, t, _ in on}) == 1 and on[0][1] is not None and on[0][1] >= 0
    first = on[0][2]
    assert first is not None and first.train_t0_s is not None
    assert first.train_t0_s["eeg"] == pytest.approx(first.t_s["eeg"])
    assert all(st is not None and st.train_t0_s == first.train_t0_s for _, _, st in on)
    last = on[-1][2]
    elapsed_s = (on[-1][0].t_ns - on[0][0].t_ns) / 1e9
    assert last is not None
    assert last.t_s["eeg"] - first.t_s["eeg"] == pytest.approx(elapsed_s + 0.002, abs=1e-5)
    r.s.switch(2.0)
    assert r.out.stims[-1].is_zero and r.out.trains[-1] is None
