from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from safety import journal as journal_module
from safety.__main__ import main as safety_main
from safety.errors import ConfigError
from safety.journal import Journal, read_journal


def test_durable_and_batched_records(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    with Journal(path) as j:
        j.record("phase", before="idle", after="armed")
        assert read_journal(path)[-1]["after"] == "armed"  # on disk when record() returns
        j.record_async("decision_start", reason="slew")
    recs = read_journal(path)
    assert [r["kind"] for r in recs] == ["phase", "decision_start"]
    assert {"seq", "wall", "mono_ns", "kind"} <= set(recs[0])
    with pytest.raises(ConfigError):
        j.record("phase")


def test_a_record_left_unsynced_is_readable_and_synced_once(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``record(sync=False)``: in the file at once, durable at the next ``sync()`` only."""
    syncs: list[int] = []
    real_sync = journal_module._sync
    monkeypatch.setattr(journal_module, "_sync", lambda fd: (syncs.append(fd), real_sync(fd)))
    path = tmp_path / "j.jsonl"
    done: list[int] = []
    with Journal(path, flush_period_s=0.1) as j:  # the writer waits; record() takes the mode
        j.record_async("mode", on_durable=lambda: done.append(len(syncs)), cadence_rpm=50)
        j.record("phase", sync=False, after="running")
        assert [r["kind"] for r in read_journal(path)] == ["mode", "phase"]  # written
        j.sync()
        j.sync()  # nothing new: no second fdatasync
        assert len(syncs) == 1
        deadline = time.monotonic() + 5
        while not done and time.monotonic() < deadline:
            time.sleep(0.01)
        assert done and done[0] >= 1  # the mode's callback ran only once it was durable
        j.record("phase", after="armed")  # sync=True: durable before it returns
        assert len(syncs) == 2


def test_truncated_last_line_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    path.write_text('{"seq": 1, "kind": "phase"}\n{"seq": 2, "ki')
    assert [r["seq"] for r in read_journal(path)] == [1]


CHILD = textwrap.dedent("""
    import sys, time
    from safety.journal import Journal
    j = Journal(sys.argv[1], flush_period_s=0.05)
    i = 0
    while True:
        i += 1
        j.record("phase", n=i)
        j.record_async("decision_start", n=i, t=time.monotonic())
        print(i, time.monotonic(), flush=True)
        time.sleep(0.002)
""")


def test_kill_9_loses_no_phase_change(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    acked = []
    deadline = time.monotonic() + 60
    while len(acked) < 200 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line:
            acked.append(line.split())
    os.kill(proc.pid, signal.SIGKILL)
    killed_at = time.monotonic()
    proc.wait(timeout=30)
    proc.stdout.close()
    recs = read_journal(path)
    phase_ns = {r["n"] for r in recs if r["kind"] == "phase"}
    assert {int(n) for n, _ in acked} <= phase_ns  # every reported phase change is on disk
    batched = {r["n"] for r in recs if r["kind"] == "decision_start"}
    # batched records queued well before the kill (>> 100 ms, generous for VM stalls) survive
    old = {int(n) for n, t in acked if killed_at - float(t) > 1.0}
    assert old <= batched


def test_reader_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "j.jsonl"
    with Journal(path) as j:
        j.record("phase", before="idle", after="armed", reason="arm")
        j.record_async("decision_start", reason="slew", ch=1)
    assert safety_main(["journal", str(path)]) == 0
    out = capsys.readouterr().out
    assert "phase" in out and "after=armed" in out and "slew" in out
    assert safety_main(["journal", str(path), "--json", "--kind", "phase"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["after"] == "armed"
    assert safety_main(["journal", str(tmp_path / "missing.jsonl")]) == 1


def test_a_record_queued_after_a_long_idle_is_written_within_a_period(tmp_path: Path) -> None:
    """The writer sleeps without a timeout while idle: the first record must wake it."""
    j = Journal(tmp_path / "j.jsonl", flush_period_s=0.05)
    try:
        time.sleep(0.2)
        assert j._writer.is_alive()
        t0 = time.monotonic()
        j.record_async("note", n=1)
        while not read_journal(tmp_path / "j.jsonl"):
            assert time.monotonic() - t0 < 1.0, "the queued record was never written"
            time.sleep(0.005)
        assert time.monotonic() - t0 < 0.5
    finally:
        j.close()
