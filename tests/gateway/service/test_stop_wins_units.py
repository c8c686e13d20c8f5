"""Stop always wins, on a manual clock (issue 16): ordering, rates, instances, bounds, ranges.

Each test here failed on the code before issue 16 (the note says how); the process drills are
in tests/test_stop_drills.py.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from gateway import keys
from gateway.cycling.controllers import OpenLoop
from gateway.messages import (
    BciCommand,
    ClinicianCommand,
    EogCommand,
    Heartbeat,
    PlantState,
    SeqTracker,
)
from gateway.node import new_epoch
from gateway.service.admission import InstanceRegistry, RateLimiter
from gateway.service.config import build_config
from gateway.service.intake import Intake
from gateway.service.session import Session
from safety import journal as journal_module
from safety.clock import ManualClock
from safety.command import SafeStimCommand
from safety.errors import ConfigError, MessageError
from safety.journal import Journal, read_journal
from safety.limits import StimLimits
from safety.phases import Event, Phase
from safety.supervisor import Supervisor
from tests.gateway.helpers import EXAMPLES, RecordingOutbox, session_config
from tests.gateway.service.test_session import PERIOD_NS, Rig
from tests.safety.helpers import req

SID = "t"


def _bytes(cls: type, node: str, epoch: int, seq: int, **fields: Any) -> bytes:
    return bytes(cls(node, epoch, seq, **fields).to_bytes())


class IntakeRig(Rig):
    """A session behind an intake, on the rig's manual clock."""

    def __init__(self, journal: Journal | None = None, **cfg: Any) -> None:
        super().__init__(journal, **cfg)
        self.acks: list[tuple[str, dict[str, Any]]] = []
        self.intake = Intake(self.s, self.cfg.allowed_nodes, clock_ns=self.clock.monotonic_ns,
                             journal=journal, ack=lambda n, f: self.acks.append((n, f)))

    def put(self, tail: str, payload: bytes) -> bool:
        return self.intake.on_sample(f"fes/{SID}/{tail}", payload)

    def running(self) -> IntakeRig:
        self.tick()
        assert self.put("cmd/clinician", _bytes(ClinicianCommand, "console", 7, 1, action="arm",
                                                user="dr"))
        assert self.put("cmd/bci", _bytes(BciCommand, "bci", 9, 1, t_s=10.0, kind="switch"))
        assert self.put("cmd/eog", _bytes(EogCommand, "eog", 9, 1, t_s=11.0, onset_s=10.8,
                                          direction="U", size="short"))
        self.tick(4)
        assert self.phase is Phase.RUNNING
        return self


# --- 1. ordering: a stop is never lost to an epoch or a seq ---------------------------------
def test_a_lower_epoch_is_a_new_instance_not_a_stale_one() -> None:
    t = SeqTracker()
    absurd = BciCommand("console", 2**62, 1, 1.0, "switch")
    behind = BciCommand("console", 1_000, 1, 1.0, "switch")  # a clock 60 s behind
    assert t.accept("k", absurd)
    assert t.accept("k", behind)  # was rejected forever: epochs were compared by size
    assert not t.accept("k", behind)  # the same message twice: once only
    assert t.accept("k", BciCommand("console", 5, 1, 1.0, "switch"))  # the next console


def test_the_tracker_is_bounded() -> None:
    t = SeqTracker(max_entries=100, max_retired=4)
    for k in range(1000):
        t.accept("k", Heartbeat(f"n{k}", 1, 1, 0.0))
        t.accept("j", Heartbeat("one", k, 1, 0.0))
    assert len(t) == 100
    assert len(t._retired[("one", "j")]) == 4


def test_epochs_do_not_come_from_the_wall_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    a = new_epoch()
    monkeypatch.setattr(time, "time_ns", lambda: 5)  # the wall clock stepped back
    b = new_epoch()
    assert a != b and 0 <= a < 2**63 and 0 <= b < 2**63 and abs(a - b) < 2**16


@pytest.mark.parametrize("epoch", [1, 2**62])
def test_an_estop_from_a_console_with_any_epoch_is_applied(epoch: int) -> None:
    r = IntakeRig().running()
    # the real console's last message had epoch 7; this one's clock is behind (or absurd)
    assert r.put("cmd/clinician", _bytes(ClinicianCommand, "console", epoch, 1, action="estop",
                                         user="nurse"))
    assert r.phase is Phase.ESTOP
    assert r.sent[-1].is_zero
    assert r.acks[-1][1]["fate"] == "applied"


def test_a_repeated_stop_is_still_a_stop_but_a_repeated_start_is_refused() -> None:
    r = IntakeRig().running()
    old_switch = _bytes(BciCommand, "bci", 9, 1, t_s=10.0, kind="switch")  # seq 1 again
    assert r.put("cmd/bci", old_switch)
    assert r.phase is Phase.ARMED  # the stop was not lost to the seq rule
    assert r.intake.stops_out_of_order == 1
    assert not r.put("cmd/bci", old_switch)  # as a start it needs fresh ordering
    assert r.intake.rejected["seq"] == 1
    r.tick(4)
    assert r.phase is Phase.ARMED and not r.s._pending_s


def test_a_pause_gaze_is_a_stop_whatever_its_seq() -> None:
    r = IntakeRig().running()
    assert r.put("cmd/eog", _bytes(EogCommand, "eog", 9, 1, t_s=12.0, onset_s=11.8,
                                   direction="DL", size="short"))  # seq 1 again
    assert r.phase is Phase.PAUSED


# --- 2. rates: a flood of valid messages is cut before it costs anything --------------------
def test_a_flood_of_valid_gaze_commands_is_rate_limited_and_journaled_once(
        tmp_path: Path) -> None:
    with Journal(tmp_path / "j.jsonl") as j:
        r = IntakeRig(journal=j).running()
        for k in range(2, 5002):  # 5000 valid, distinct commands within 0.1 s
            r.clock.advance_ns(20_000)
            r.put("cmd/eog", _bytes(EogCommand, "eog", 9, k, t_s=12.0, onset_s=11.9,
                                    direction="R", size="short"))
        assert r.intake.accepted["cmd/eog"] <= 1 + 10 + 1
        assert r.intake.rejected["rate"] + r.intake.rejected["flood"] >= 4980
        assert r.intake.rejected["flood"] > 0  # most never parsed (the per-key gate)
        assert r.put("cmd/bci", _bytes(BciCommand, "bci", 9, 2, t_s=13.0, kind="switch"))
        assert r.phase is Phase.ARMED
    recs = read_journal(tmp_path / "j.jsonl")
    assert sum(x["kind"] == "rate_limited" for x in recs) <= 2
    assert sum(x["kind"] == "mode" for x in recs) <= 11
    assert len(recs) < 60


def test_rate_limiter_bucket_and_report() -> None:
    rl = RateLimiter({"x": (10.0, 2.0)}, max_entries=3, report_s=1.0)
    t = 0
    got = [rl.allow("a", "x", t) for _ in range(5)]
    assert [ok for ok, _ in got] == [True, True, False, False, False]
    assert [n for _, n in got] == [0, 0, 1, 0, 0]
    t += 100_000_000  # 0.1 s: one token back
    assert rl.allow("a", "x", t)[0] and not rl.allow("a", "x", t)[0]
    assert rl.allow("b", "x", t)[0] and rl.allow("c", "x", t)[0]
    assert not rl.allow("d", "x", t)[0] and rl.refused_new == 1  # bounded


# --- 3. a phase is never seen before its record is durable ----------------------------------
def test_a_phase_read_waits_for_its_journal_record(tmp_path: Path) -> None:
    """A transition from another thread is invisible until its record is in the journal."""
    gate = threading.Event()
    entered = threading.Event()

    def slow_output(cmd: SafeStimCommand) -> bool:
        if cmd.is_zero and sup._phases.phase is Phase.PAUSED:
            entered.set()
            gate.wait(5)  # the zero output is slow on this path (before: the device's ack)
        return True

    clock = ManualClock(1_000_000_000)
    with Journal(tmp_path / "j.jsonl") as j:
        sup = Supervisor(StimLimits(), output=slow_output, journal=j, clock=clock)
        sup.crank(clock.monotonic_ns(), -5.0)
        for e in (Event.ARM, Event.START):
            sup.request(e)
        t = threading.Thread(target=sup.request, args=(Event.PAUSE, "menu pause"))
        t.start()
        assert entered.wait(5)
        seen: list[Phase] = []
        reader = threading.Thread(target=lambda: seen.append(sup.phase))
        reader.start()
        reader.join(0.3)
        assert not seen  # before issue 16: seen == [PAUSED] with no record yet
        gate.set()
        t.join(5)
        reader.join(5)
        assert seen == [Phase.PAUSED]
        assert read_journal(tmp_path / "j.jsonl")[-1]["after"] == "paused"


def _note_fdatasyncs(monkeypatch: pytest.MonkeyPatch, events: list[str]) -> None:
    """Append ``"fdatasync"`` to ``events`` after each of the journal's fdatasyncs."""
    real_sync = journal_module._sync

    def noted_sync(fd: int) -> None:
        real_sync(fd)
        events.append("fdatasync")

    monkeypatch.setattr(journal_module, "_sync", noted_sync)


def test_a_published_phase_is_written_before_its_put_and_durable_before_the_next_command(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 16 item 11: the record's fdatasync follows the ``state`` put, inside the call.

    Written before the put is what a ``kill -9`` needs (item 3); the fdatasync (a power cut)
    follows before the call returns. Before item 11 the fdatasync came before the put.
    """
    path = tmp_path / "j.jsonl"
    events: list[str] = []
    _note_fdatasyncs(monkeypatch, events)
    with Journal(path) as j:
        r = Rig(j, start_policy="switch", required_nodes=[]).armed()

        def on_state(phase: str) -> None:
            after = [x["after"] for x in read_journal(path) if x["kind"] == "phase"]
            events.append(f"state {phase} (journal has it: {after[-1] == phase})")

        r.out.on_state = on_state
        for t_s, phase in ((1.0, "running"), (2.0, "armed")):
            events.clear()
            r.s.switch(t_s)
            assert events == [f"state {phase} (journal has it: True)", "fdatasync"]
            r.tick(3)


def test_no_pulse_leaves_before_the_start_record_is_durable(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A start whose fdatasync was left to its caller is synced by the first pulse's step."""
    events: list[str] = []
    _note_fdatasyncs(monkeypatch, events)
    clock = ManualClock(1_000_000_000)
    with Journal(tmp_path / "j.jsonl") as j:
        sup = Supervisor(StimLimits(), output=lambda c: events.append(
            "zero" if c.is_zero else "pulse") is None, journal=j, clock=clock)
        sup.crank(clock.monotonic_ns(), -5.0)
        sup.request(Event.ARM)
        events.clear()
        assert sup.request(Event.START, sync=False).changed
        assert events == []  # written, not yet durable
        clock.advance_ns(25_000_000)
        sup.step(req(clock.monotonic_ns(), (1, 5.0, 200.0)))
        assert events == ["fdatasync", "pulse"]
        sup.step(req(clock.monotonic_ns() + 25_000_000, (1, 5.0, 200.0)))
        assert events == ["fdatasync", "pulse", "pulse"]  # nothing owed: no second sync


def test_a_mode_is_published_only_once_its_record_is_durable(tmp_path: Path) -> None:
    with Journal(tmp_path / "j.jsonl") as j:
        r = IntakeRig(journal=j).running()
        published: list[float] = []

        def on_state(phase: str) -> None:
            recs = read_journal(tmp_path / "j.jsonl")
            published.append(sum(x["kind"] == "mode" for x in recs))

        r.out.on_state = on_state
        assert r.put("cmd/eog", _bytes(EogCommand, "eog", 9, 2, t_s=12.0, onset_s=11.9,
                                       direction="R", size="short"))
        assert r.s.mode.cadence_target_rpm == 53.0
        deadline = time.monotonic() + 5
        while not published and time.monotonic() < deadline:
            time.sleep(0.005)
        assert published == [1]
        assert r.out.states[-1]["mode"]["cadence_target_rpm"] == 53.0


# --- 4. a faulted link is never armed, started or reported as stimulating -------------------
def test_arm_and_start_need_a_healthy_link() -> None:
    problem: list[str | None] = ["sciencemode2:/dev/pts/9: port lost"]
    cfg = session_config(start_policy="switch")
    clock = ManualClock(1_000_000_000)
    sup = Supervisor(cfg.limits, clock=clock)
    out = RecordingOutbox()
    s = Session(cfg, sup, out, link_problem=lambda: problem[0])
    s.crank(clock.monotonic_ns(), 1.0, -5.0)
    tr = s.clinician("arm", "dr")
    assert not tr.accepted and "port lost" in tr.reason and sup.phase is Phase.IDLE
    problem[0] = None
    assert s.clinician("arm", "dr").accepted
    problem[0] = "sciencemode2: device fault latched"
    assert s.switch(1.0) is None and sup.phase is Phase.ARMED
    assert "link not ready" in (s.last_refusal or {})["reason"]


def test_stim_reports_only_what_the_link_accepted() -> None:
    accepted = [True]
    cfg = session_config(start_policy="switch", controller="open_loop", intensity=1.0)
    clock = ManualClock(1_000_000_000)
    sup = Supervisor(cfg.limits, clock=clock, output=lambda c: accepted[0])
    out = RecordingOutbox()
    s = Session(cfg, sup, out)
    angle = 1.0
    for k in range(400):
        clock.advance_ns(PERIOD_NS)
        angle = (angle - 5.0 * PERIOD_NS / 1e9) % (2 * math.pi)
        s.crank(clock.monotonic_ns(), angle, -5.0)
        if k == 1:
            s.clinician("arm", "dr")
            s.switch(1.0)
        if k == 200:
            accepted[0] = False  # the link stops taking commands (its sink records why)
            n_before = len(out.stims)
        s.control_step()
    assert any(not c.is_zero for c in out.stims[:n_before]), "it stimulated while accepted"
    after = out.stims[n_before:]
    assert after and all(c.is_zero for c in after)  # before: 29.8 mA at 40 Hz on a dead link


# --- 5. one instance per required node ----------------------------------------------------
def test_a_second_instance_cannot_mask_the_first_ones_death() -> None:
    reg = InstanceRegistry(("bci",), heartbeat_timeout_ns=1_000_000_000)
    assert not reg.token("bci", 11)
    assert reg.token("bci", 22)  # a second holder: refused
    assert reg.admit("bci", 11, 0) is None
    assert "second instance" in (reg.admit("bci", 22, 0) or "")
    assert reg.token_gone("bci", 11)  # the real one died: the node is gone
    assert reg.bound["bci"] == 22  # the survivor is the one now (the session is in estop)
    assert reg.token_gone("bci", 22) and "bci" not in reg.bound


def test_heartbeats_of_a_second_instance_do_not_feed_the_watchdog() -> None:
    r = IntakeRig(required_nodes=["bci"])
    r.intake.instance_token("bci", 11, True)
    assert r.put("hb/bci", _bytes(Heartbeat, "bci", 11, 1, t_s=0.0))
    assert not r.put("hb/bci", _bytes(Heartbeat, "bci", 22, 1, t_s=0.0))
    assert r.intake.rejected["second_instance"] == 1
    assert r.intake.instance_token("bci", 11, False)  # the caller then reports node gone


def test_the_examples_require_the_nodes_that_can_stop_a_session() -> None:
    for name in ("gateway.toml", "gateway-secure.toml"):
        doc = (EXAMPLES / name).read_text()
        assert 'required_nodes = ["bci", "eog"]' in doc, name
    cfg = session_config(required_nodes=["bci", "eog"])
    assert "pause" in cfg.menu.values()  # eog can stop (pause) the session: it is required


# --- 6. bounds ----------------------------------------------------------------------------
def test_oversize_payloads_and_long_strings_are_refused_before_use(tmp_path: Path) -> None:
    with Journal(tmp_path / "j.jsonl") as j:
        r = IntakeRig(journal=j)
        huge_user = json.dumps({"v": 1, "node": "console", "epoch": 1, "seq": 1,
                                "action": "arm", "user": "x" * 5_000_000}).encode()
        for _ in range(10):
            assert not r.put("cmd/clinician", huge_user)
        long_user = _bytes(ClinicianCommand, "console", 1, 1, action="arm", user="y" * 300)
        assert not r.put("cmd/clinician", long_user)
        for k in range(15_000):
            r.put(f"hb/{'n' * 10_000}{k}", _bytes(Heartbeat, "n" * 10_000, 1, 1, t_s=0.0))
        for k in range(3000):
            r.put(f"hb/n{k}", _bytes(Heartbeat, f"n{k}", 1, 1, t_s=0.0))
        assert r.intake.counters()["tracked"]["seq"] <= 512
        assert r.phase is Phase.IDLE
    assert (tmp_path / "j.jsonl").stat().st_size < 100_000


@pytest.mark.parametrize("payload", [
    b"[" * 200_000 + b"]" * 200_000,
    b'{"v":1,"node":"bci","epoch":1,"seq":' + b"9" * 5000 + b',"t_s":1.0,"kind":"switch"}',
    b'{"v":true,"node":"bci","epoch":1,"seq":1,"t_s":1.0,"kind":"switch"}',
    b'{"v":1.0,"node":"bci","epoch":1,"seq":1,"t_s":1.0,"kind":"switch"}',
    b'{"v":1,"node":"bci","epoch":-1,"seq":1,"t_s":1.0,"kind":"switch"}',
    b'{"v":1,"node":"bci","epoch":1,"seq":' + str(2**63).encode() + b',"t_s":1.0,"kind":"s"}',
    b'{"v":1,"node":"b/c","epoch":1,"seq":1,"t_s":1.0,"kind":"switch"}',
])
def test_hostile_json_is_a_counted_rejection(payload: bytes) -> None:
    with pytest.raises(MessageError):
        BciCommand.from_bytes(payload)
    r = IntakeRig()
    assert not r.put("cmd/bci", payload)
    assert r.intake.counters()["rejected_total"] == 1


# --- 7. physical ranges and finite controllers ----------------------------------------------
@pytest.mark.parametrize(("angle", "cadence"), [(1e308, -5.0), (1.0, 1e308), (-0.5, -5.0),
                                                 (7.0, -5.0), (1.0, -200.0)])
def test_crank_state_outside_its_physical_range_is_refused(angle: float, cadence: float) -> None:
    with pytest.raises(MessageError):
        PlantState.from_bytes(_bytes(PlantState, "ergo", 1, 1, t_s=1.0, crank_angle_rad=angle,
                                     cadence_rad_s=cadence))


class NanController(OpenLoop):
    name = "open_loop"

    def __init__(self) -> None:
        self.state = 0.0

    def step(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
             mode: Any) -> float:
        self.state = math.nan if t_s > 1.5 else 0.5
        return 0.0 if t_s > 1.5 else 0.5  # the output stays finite: the state is the fault


def test_a_controller_that_turns_non_finite_latches_estop() -> None:
    r = Rig(start_policy="switch", controller="open_loop").armed()
    r.s._ctrl = NanController()
    r.s.switch(1.0)
    r.tick(10)
    assert r.phase is Phase.RUNNING
    r.tick(80)
    assert r.phase is Phase.ESTOP
    assert "non-finite" in (r.sup.last_transition.reason if r.sup.last_transition else "")
    assert r.sent[-1].is_zero


# --- 8. limits have safe ranges -------------------------------------------------------------
@pytest.mark.parametrize(("name", "value"), [
    ("crank_stale_s", 200), ("heartbeat_timeout_s", 1000), ("loop_watchdog_s", 250),
    ("slew_up_mA_per_s", 600), ("burst_max_s", 3000), ("forced_rest_s", 0.005)])
def test_a_limit_outside_its_safe_range_is_refused(name: str, value: float) -> None:
    with pytest.raises(ConfigError, match=name):
        StimLimits.from_mapping({name: value})


# --- 9. the confirm window holds in the gateway's own time too -------------------------------
def test_a_confirm_long_after_the_switch_does_not_start() -> None:
    r = Rig().armed()
    r.s.switch(10.0)
    r.tick(800, beats=())  # 20 s of the gateway's time pass; the eog's stream time did not
    r.s.gaze(11.0, "U", "short")  # within 3 s in stream time only
    r.tick(4)
    assert r.phase is Phase.ARMED
    r.s.switch(30.0)
    r.tick(40)
    r.s.gaze(31.0, "U", "short")
    r.tick(4)
    assert r.phase is Phase.RUNNING


# --- 10. configuration values that made tracebacks or silent nonsense -----------------------
@pytest.mark.parametrize(("override", "words"), [
    ({"limits": {"device_cap_mA": 200}}, "device_cap_mA"),
    ({"controllers": []}, "at least one"),
    ({"allowed_nodes": {"cmd/clinician": []}}, "no stop or estop"),
    ({"confirm_window_s": 1e300}, "confirm_window_s"),
])
def test_bad_configuration_values_are_one_clean_error(override: dict[str, Any],
                                                      words: str) -> None:
    doc = {"session": SID, "link": "sciencemode2+emulator://",
           "profile": str(EXAMPLES / "profile.toml"), "menu": {"U": "confirm"}, **override}
    with pytest.raises(ConfigError, match=words):
        build_config(doc)


def test_keys_for_instances_and_acks() -> None:
    assert keys.instance("s", "bci", 12) == "fes/s/instance/bci/12"
    assert keys.ack("s", "console") == "fes/s/ack/console"
