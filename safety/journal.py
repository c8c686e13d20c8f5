"""The safety journal: JSON lines, durable before a transition is reported.

- :meth:`Journal.record` (phase changes, faults, clinician actions) writes, flushes and
  fsyncs before it returns, so a ``kill -9`` right after loses nothing that was reported.
- :meth:`Journal.record_async` (clamp/reject start and end, commands) queues the record for a
  writer thread that fsyncs at least every ``flush_period_s`` (default 50 ms, bound 100 ms),
  so a ``kill -9`` loses at most that much of them.

Each line holds ``seq``, ``wall`` (UTC ISO 8601), ``mono_ns`` and ``kind`` plus the record's
own fields. :func:`read_journal` reads a journal and skips a last line cut by a kill.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TextIO

from safety.clock import SYSTEM_CLOCK, Clock
from safety.errors import ConfigError

__all__ = ["Journal", "format_record", "print_journal", "read_journal"]

log = logging.getLogger(__name__)


class Journal:
    """Append-only JSON-lines journal with durable and batched records.

    Parameters
    ----------
    path : path-like
        The journal file (appended to; created with its folder if missing).
    clock : Clock
        Monotonic clock for ``mono_ns``.
    flush_period_s : float
        Longest time a batched record waits before it is fsynced [s] (<= 0.1).
    """

    def __init__(self, path: str | os.PathLike[str], *, clock: Clock = SYSTEM_CLOCK,
                 flush_period_s: float = 0.05) -> None:
        if not 0 < flush_period_s <= 0.1:
            raise ConfigError(f"flush_period_s must be in (0, 0.1], got {flush_period_s}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._clock = clock
        self._period_s = flush_period_s
        self._file: TextIO = open(self.path, "a", encoding="utf-8")  # noqa: SIM115
        self._lock = threading.Lock()
        self._pending: list[str] = []
        self._cond = threading.Condition()
        self._seq = 0
        self._closed = False
        self._listeners: list[Callable[[str, dict[str, Any]], None]] = []
        self._writer = threading.Thread(target=self._write_loop, name=f"journal:{self.path.name}",
                                        daemon=True)
        self._writer.start()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_listener(self, listener: Callable[[str, dict[str, Any]], None]) -> None:
        """Also hand every record to ``listener(kind, fields)`` (cheap, must not raise)."""
        self._listeners.append(listener)

    def _line(self, kind: str, fields: dict[str, Any]) -> str:
        for listener in self._listeners:
            try:
                listener(kind, fields)
            except Exception:  # a listener never costs a journal record
                log.exception("journal listener failed")
        with self._lock:
            self._seq += 1
            seq = self._seq
        rec = {"seq": seq, "wall": _dt.datetime.now(_dt.UTC).isoformat(timespec="microseconds"),
               "mono_ns": self._clock.monotonic_ns(), "kind": kind, **fields}
        return json.dumps(rec, default=str, allow_nan=False) + "\n"

    def record(self, kind: str, **fields: Any) -> None:
        """Append a record and make it durable (fsync) before returning."""
        line = self._line(kind, fields)
        with self._cond:
            batch, self._pending = self._pending, []
        with self._lock:
            self._check_open()
            self._file.write("".join(batch) + line)
            self._file.flush()
            os.fsync(self._file.fileno())

    def record_async(self, kind: str, **fields: Any) -> None:
        """Queue a record; the writer thread fsyncs it within ``flush_period_s``."""
        line = self._line(kind, fields)
        with self._cond:
            self._check_open()
            self._pending.append(line)
            self._cond.notify()

    def _check_open(self) -> None:
        if self._closed:
            raise ConfigError(f"journal {self.path} is closed")

    def _write_loop(self) -> None:
        while True:
            with self._cond:
                if not self._pending and not self._closed:
                    self._cond.wait(timeout=self._period_s)
                batch, self._pending = self._pending, []
                closing = self._closed
            if batch:
                self._write_batch(batch)
            if closing:
                return
            # let records gather for at most one period: one fsync per period at most
            with self._cond:
                if not self._closed:
                    self._cond.wait(timeout=self._period_s)

    def _write_batch(self, batch: list[str]) -> None:
        with self._lock:
            if self._file.closed:
                return
            try:
                self._file.write("".join(batch))
                self._file.flush()
                os.fsync(self._file.fileno())
            except OSError:
                log.exception("journal %s: write failed", self.path)

    def close(self) -> None:
        """Write what is queued, stop the writer thread and close the file (idempotent)."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        self._writer.join(timeout=5.0)
        with self._lock:
            if self._pending:
                self._file.write("".join(self._pending))
                self._pending = []
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()


def read_journal(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Return the records of a journal; a last line cut by a crash is skipped."""
    return list(iter_journal(path))


def iter_journal(path: str | os.PathLike[str]) -> Iterator[dict[str, Any]]:
    """Yield the records of a journal in order (see :func:`read_journal`)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"journal not found: {p}")
    with open(p, encoding="utf-8", errors="replace") as fh:
        lines = fh.read().split("\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            yield json.loads(line)
        except json.JSONDecodeError:
            if i >= len(lines) - 2:
                log.warning("%s: last line incomplete (cut by a crash), skipped", p)
            else:
                log.warning("%s: line %d is not JSON, skipped", p, i + 1)


def format_record(record: dict[str, Any]) -> str:
    """Return one journal record as a readable line (wall time, kind, fields)."""
    extra = {k: v for k, v in record.items() if k not in ("seq", "wall", "mono_ns", "kind")}
    text = " ".join(f"{k}={v}" for k, v in extra.items() if v is not None)
    return f"{record.get('wall', '?'):<32} {record.get('kind', '?'):<15} {text}"


def print_journal(path: str | os.PathLike[str], *, kinds: list[str] | None = None,
                  as_json: bool = False, stream: TextIO | None = None) -> int:
    """Print a journal (readable lines, or JSON lines); return the number of records."""
    out = stream if stream is not None else sys.stdout
    records = [r for r in read_journal(path) if not kinds or r.get("kind") in kinds]
    for r in records:
        out.write((json.dumps(r) if as_json else format_record(r)) + "\n")
    out.flush()
    return len(records)
