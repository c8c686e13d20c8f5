"""The gateway session runs the identification like any controller and keeps its gains.

A session on a manual clock drives a crank whose cadence answers the stimulation the guard
let through (a first-order ergometer: the muscles' torque is the sum of the applied channel
intensities); ``identify`` runs in it, the result is journaled as ``identified`` and the
session's ``pid`` and ``rise`` are built with the patient's gains from then on.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from gateway.cycling.controllers import PidCadence, RiseCycling
from gateway.cycling.identify import SubjectGains
from gateway.service.session import Session
from safety.clock import ManualClock
from safety.command import SafeStimCommand
from safety.errors import ConfigError
from safety.journal import Journal, read_journal
from safety.phases import Phase
from safety.supervisor import Supervisor
from tests.gateway.helpers import RecordingOutbox, session_config

PERIOD_NS = 25_000_000
TAU_S = 1.5
"""The crank's time constant [s] (inertia over friction)."""
TARGET_RPM = 30.0
ASSIST_RPM, ASSIST_S = 15.0, 8.0
"""The ergometer's start-up motor keeps at least this cadence [rpm] this long [s]."""


class Ergometer:
    """A session and a crank driven by what the guard applied."""

    def __init__(self, journal: Journal | None, **cfg: object) -> None:
        self.cfg = session_config(controllers=["identify", "pid", "rise"], controller="identify",
                                  cadence_target_rpm=TARGET_RPM, intensity=1.0,
                                  start_policy="switch", **cfg)
        self.clock = ManualClock(1_000_000_000)
        self.sent: list[SafeStimCommand] = []
        self.sup = Supervisor(self.cfg.limits, output=self.sent.append, clock=self.clock,
                              journal=journal, required_nodes=self.cfg.required_nodes)
        self.s = Session(self.cfg, self.sup, RecordingOutbox(), journal)
        self.s.publish_initial()
        self.angle, self.rpm, self.t_s = 0.0, 0.0, 0.0
        pattern = self.cfg.profile.pattern
        angles = np.linspace(0.0, 2 * math.pi, 73)[:-1]
        per_level = np.mean([sum(pattern.weights(a, -1.0).values()) for a in angles])
        self.gain_rpm = TARGET_RPM / (0.3 * per_level)  # 30 rpm at a level of 0.3

    def tick(self, n: int = 1) -> None:
        dt = PERIOD_NS / 1e9
        for _ in range(n):
            self.clock.advance_ns(PERIOD_NS)
            applied = self.cfg.profile.intensities_of(self.sent[-1]) if self.sent else {}
            drive = self.gain_rpm * sum(applied.values())
            self.rpm += dt * (drive - self.rpm) / TAU_S
            self.t_s += dt
            if self.t_s < ASSIST_S:
                self.rpm = max(self.rpm, ASSIST_RPM)
            cadence = -self.rpm / 60.0 * 2 * math.pi
            self.angle = (self.angle + cadence * dt) % (2 * math.pi)
            self.s.crank(self.clock.monotonic_ns(), self.angle, cadence)
            self.s.control_step()


def test_the_session_identifies_journals_and_builds_pid_and_rise_with_the_gains(
        tmp_path: Path) -> None:
    with Journal(tmp_path / "j.jsonl") as j:
        e = Ergometer(j)
        e.tick()
        e.s.clinician("arm", "dr")
        e.s.switch(1.5)
        assert e.sup.phase is Phase.RUNNING
        assert e.s.gains is None
        for _ in range(int(150 / 0.025) // 400):
            e.tick(400)
            if e.s.gains is not None:
                break
        assert e.s.gains is not None, "no identification in 150 s"
        e.tick(400)  # the identified PI holds the cadence
        assert abs(e.rpm - TARGET_RPM) < 5.0
        e.s.gaze(e.s.t_s() + 1.0, "UL", "short")  # controller_next: pid
        assert e.s.mode.controller == "pid"
        e.tick(40)
    records = [r for r in read_journal(tmp_path / "j.jsonl") if r["kind"] == "identified"]
    assert len(records) == 1  # once, not at every step after
    gains = SubjectGains.from_dict(records[0])
    assert gains == e.s.gains
    ctrl = e.s._ctrl
    assert isinstance(ctrl, PidCadence) and (ctrl.kp, ctrl.ki) == (gains.pid_kp, gains.pid_ki)
    line = tmp_path / "gains.json"  # the record, as `gateway journal --json` prints it
    line.write_text(json.dumps(records[0]))
    again = session_config(gains=str(line), controllers=["rise"], controller="rise")
    assert again.gains == gains
    s2 = Session(again, Supervisor(again.limits, output=lambda c: None, clock=ManualClock(0)),
                 RecordingOutbox())
    assert isinstance(s2._ctrl, RiseCycling) and s2._ctrl.gains == gains.rise()


def test_a_missing_or_broken_gains_file_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="gains"):
        session_config(gains=str(tmp_path / "none.json"))
    (tmp_path / "g.json").write_text('{"pid_kp": 0.02, "pid_ki": 0.02, "rise_scale": 1e9}')
    with pytest.raises(ConfigError, match="gains"):
        session_config(gains=str(tmp_path / "g.json"))
    (tmp_path / "g.json").write_text("[0.02, 0.02, 1.0]")
    with pytest.raises(ConfigError, match="gains must be a JSON object"):
        session_config(gains=str(tmp_path / "g.json"))
    (tmp_path / "g.json").write_bytes(b"0\x00\x82\xff EDF+ header, not JSON")
    with pytest.raises(ConfigError, match="not UTF-8 text"):
        session_config(gains=str(tmp_path / "g.json"))
