"""A journal that cannot be written (disk full, I/O error) is a fault: estop, never a pulse.

The disk is made full for real: the journal's file descriptor is pointed at ``/dev/full``
(every write fails with ENOSPC, every fdatasync with EINVAL), then pointed back.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from safety import journal as journal_module
from safety.clock import ManualClock
from safety.command import SafeStimCommand
from safety.journal import Journal, read_journal
from safety.limits import StimLimits
from safety.phases import Event, Phase
from safety.supervisor import Supervisor
from tests.safety.helpers import req

PERIOD_NS = 25_000_000


@contextmanager
def disk_full(j: Journal) -> Iterator[None]:
    """Point the journal's descriptor at ``/dev/full`` for the block, then back."""
    saved = os.dup(j._fd)
    full = os.open("/dev/full", os.O_WRONLY)
    try:
        os.dup2(full, j._fd)
        yield
    finally:
        os.dup2(saved, j._fd)
        os.close(saved)
        os.close(full)


def failing_fdatasyncs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make every later fdatasync of the journal fail with EIO (a disk that errs)."""
    def failing_sync(fd: int) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(journal_module, "_sync", failing_sync)


class Rig:
    """A supervisor with a real journal, a crank turning and the output recorded."""

    def __init__(self, path: Path) -> None:
        self.clock = ManualClock(1_000_000_000)
        self.sent: list[SafeStimCommand] = []
        self.j = Journal(path)
        self.sup = Supervisor(StimLimits(), output=self.sent.append, journal=self.j,
                              clock=self.clock)
        self.sup.crank(self.clock.monotonic_ns(), -5.0)

    def step(self) -> SafeStimCommand:
        self.clock.advance_ns(PERIOD_NS)
        self.sup.crank(self.clock.monotonic_ns(), -5.0)
        return self.sup.step(req(self.clock.monotonic_ns(), (1, 5.0, 200.0)))


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path / "j.jsonl")
    yield r
    r.j.close()


def test_a_start_whose_record_cannot_be_written_latches_estop(rig: Rig) -> None:
    rig.sup.request(Event.ARM)
    with disk_full(rig.j):
        tr = rig.sup.request(Event.START, "patient switch")
        assert tr.event is Event.JOURNAL_ERROR and tr.after is Phase.ESTOP
        assert "journal write failed" in tr.reason and "No space left" in tr.reason
        assert all(rig.step().is_zero for _ in range(5))
    assert rig.sup.phase is Phase.ESTOP and all(c.is_zero for c in rig.sent)
    assert "running" not in [r.get("after") for r in read_journal(rig.j.path)]


def test_a_batch_the_writer_could_not_write_latches_estop_at_the_next_step(rig: Rig) -> None:
    for e in (Event.ARM, Event.START):
        rig.sup.request(e)
    assert not rig.step().is_zero  # running, pulses
    with disk_full(rig.j):
        rig.j.record_async("command", key="cmd/eog")
        rig.j.flush()  # the writer's batch fails (logged), the journal keeps the error
        assert isinstance(rig.j.error, OSError) and rig.j.error.errno == errno.ENOSPC
        assert rig.step().is_zero
    assert rig.sup.phase is Phase.ESTOP
    assert rig.sup.last_transition is not None
    assert rig.sup.last_transition.event is Event.JOURNAL_ERROR


def test_a_failed_fdatasync_before_the_first_pulse_stops_it(
        rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    rig.sup.request(Event.ARM)
    assert rig.sup.request(Event.START, sync=False).changed  # written, fdatasync owed
    failing_fdatasyncs(monkeypatch)
    assert rig.step().is_zero  # the owed fdatasync failed: no pulse
    assert rig.sup.phase is Phase.ESTOP and all(c.is_zero for c in rig.sent)


def test_a_reset_needs_a_writable_journal(rig: Rig) -> None:
    rig.sup.request(Event.ARM)
    with disk_full(rig.j):
        rig.sup.request(Event.START)
        assert rig.sup.request(Event.RESET, "clinician reset").after is Phase.ESTOP
    assert rig.sup.request(Event.RESET, "clinician reset").after is Phase.IDLE  # writable
    assert rig.j.error is None
    for e in (Event.ARM, Event.START):
        rig.sup.request(e)
    assert not rig.step().is_zero
    kinds = [(r["kind"], r.get("event")) for r in read_journal(rig.j.path)]
    assert ("phase", "reset") in kinds and kinds[-1] == ("phase", "start")
