"""A session whose journal cannot be written publishes estop and never stimulates."""

from __future__ import annotations

from pathlib import Path

import pytest

from safety.journal import Journal
from safety.phases import Phase
from tests.gateway.service.test_session import Rig
from tests.safety.test_journal_failure import disk_full, failing_fdatasyncs


def test_a_start_on_a_full_disk_is_an_estop_the_clinician_sees(tmp_path: Path) -> None:
    with Journal(tmp_path / "j.jsonl") as j:
        r = Rig(j, start_policy="switch", required_nodes=[]).armed()
        with disk_full(j):
            r.s.switch(1.0)
            r.tick(10)
        assert r.phase is Phase.ESTOP
        assert r.out.phases[-1] == "estop" and "running" not in r.out.phases
        assert all(c.is_zero for c in r.sent)


def test_a_failed_fdatasync_after_the_put_is_published_as_estop(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with Journal(tmp_path / "j.jsonl") as j:
        r = Rig(j, start_policy="switch", required_nodes=[]).armed()
        failing_fdatasyncs(monkeypatch)
        r.s.switch(1.0)  # written and published as running; its fdatasync fails
        assert r.out.phases[-2:] == ["running", "estop"]
        r.tick(10)
        assert all(c.is_zero for c in r.sent)


def test_a_mode_change_the_full_disk_lost_is_never_published(tmp_path: Path) -> None:
    """A mode is published once its record is durable: a lost batch publishes none."""
    with Journal(tmp_path / "j.jsonl") as j:
        r = Rig(j, start_policy="switch", required_nodes=[]).armed()
        r.s.switch(1.0)
        r.tick(3)
        cadences = {s["mode"]["cadence_target_rpm"] for s in r.out.states}
        with disk_full(j):
            r.s.gaze(5.0, "R", "short")  # cadence up: the session's mode, its record queued
            j.flush()  # the writer's batch fails
            r.tick()
        assert {s["mode"]["cadence_target_rpm"] for s in r.out.states} == cadences
        assert r.phase is Phase.ESTOP and r.out.phases[-1] == "estop"
