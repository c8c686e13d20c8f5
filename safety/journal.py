"""The safety journal: JSON lines, durable before a transition is reported.

- :meth:`Journal.record` (phase changes, faults, clinician actions) writes the record with
  one system call, so a ``kill -9`` right after loses nothing, and fsyncs it before it returns;
  with ``sync=False`` the fsync is owed to the caller's :meth:`Journal.sync` (the gateway
  publishes a phase between the two: written is what a killed process needs; durable, what a
  power cut needs, follows before the session acts on anything else).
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

_sync = getattr(os, "fdatasync", os.fsync)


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
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self._fd_open = True
        self._lock = threading.Lock()
        self._sync_lock = threading.Lock()
        self.error: OSError | None = None
        """The last write or fdatasync that failed (None: none); the supervisor latches estop."""
        self._written = 0  # writes made (under _lock)
        self._synced = 0  # of those, made durable (under _sync_lock)
        self._pending: list[str] = []
        self._callbacks: list[Callable[[], None]] = []
        self._notes: list[tuple[str, dict[str, Any]]] = []
        self._drain_lock = threading.RLock()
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
        """Also hand every record to ``listener(kind, fields)`` (must not raise).

        Listeners run on the writer thread, in record order, after the record is written:
        never in the caller's thread (a stop does not wait for a recording's annotation).

        Parameters
        ----------
        listener : callable
            Called as ``listener(kind, fields)`` for every record.
        """
        self._listeners.append(listener)

    def _line(self, kind: str, fields: dict[str, Any]) -> str:
        if self._listeners:
            with self._cond:
                self._wake_if_idle()
                self._notes.append((kind, fields))
        with self._lock:
            self._seq += 1
            seq = self._seq
        rec = {"seq": seq, "wall": _dt.datetime.now(_dt.UTC).isoformat(timespec="microseconds"),
               "mono_ns": self._clock.monotonic_ns(), "kind": kind, **fields}
        return json.dumps(rec, default=str, allow_nan=False) + "\n"

    def record(self, kind: str, *, sync: bool = True, **fields: Any) -> None:
        """Append a record (one write: a ``kill -9`` after it loses nothing) and fsync it.

        Parameters
        ----------
        kind : str
            The record's kind (``phase``, ``fault``, ``command``...).
        sync : bool
            Make it durable before returning; False: the caller owes a :meth:`sync`.
        **fields
            JSON-ready fields of the record.
        """
        line = self._line(kind, fields)
        with self._cond:
            batch, self._pending = self._pending, []
            callbacks, self._callbacks = self._callbacks, []
        with self._lock:
            self._check_open()
            self._append("".join(batch) + line)
        if sync:
            self.sync()
        if callbacks:  # the writer thread syncs, then calls them (never under a caller's lock)
            with self._cond:
                self._callbacks[:0] = callbacks
                self._cond.notify()

    def sync(self) -> None:
        """Make every record written so far durable (``fdatasync``; returns at once if none).

        ``fdatasync`` where the system has it: the data and the file size (what a reader needs)
        reach the disk, without the other metadata ``fsync`` also writes.
        """
        if self._synced >= self._written:
            return
        with self._sync_lock:
            target = self._written
            if self._synced >= target or not self._fd_open:
                return
            try:
                _sync(self._fd)
            except OSError as err:
                self.error = err
                raise
            self._synced = target

    def record_async(self, kind: str, *, on_durable: Callable[[], None] | None = None,
                     **fields: Any) -> None:
        """Queue a record; the writer thread fsyncs it within ``flush_period_s``.

        ``on_durable`` is called by the writer thread once the record is on disk (group
        commit: many records share one fsync); it must not block for long.

        Parameters
        ----------
        kind : str
            The record's kind.
        on_durable : callable or None
            Called once the record is on disk.
        **fields
            JSON-ready fields of the record.
        """
        line = self._line(kind, fields)
        with self._cond:
            self._check_open()
            self._wake_if_idle()  # the first of a batch only: the writer then gathers a period
            self._pending.append(line)
            if on_durable is not None:
                self._callbacks.append(on_durable)

    def _append(self, text: str) -> None:
        """Write ``text`` with one system call, not yet durable (caller holds ``_lock``)."""
        data = text.encode("utf-8")
        try:
            while data:
                n = os.write(self._fd, data)
                data = data[n:]
        except OSError as err:
            self.error = err
            raise
        self._written += 1

    def _check_open(self) -> None:
        if self._closed:
            raise ConfigError(f"journal {self.path} is closed")

    def flush(self) -> None:
        """Write what is queued, tell the listeners and run the callbacks, in this thread.

        For a clean end (the recorder's last annotations before it closes its files).
        """
        with self._cond:
            self._check_open()
        self._drain()

    def _drain(self) -> None:
        """One round of the writer's work (serialised: the writer thread or :meth:`flush`)."""
        with self._drain_lock:
            with self._cond:
                batch, self._pending = self._pending, []
                callbacks, self._callbacks = self._callbacks, []
                notes, self._notes = self._notes, []
            durable = self._write_batch(batch) if batch else True
            try:
                self.sync()  # also what a record(sync=False) left: callbacks mean durable
            except OSError:
                durable = False
                log.exception("journal %s: fdatasync failed", self.path)
            self._tell_listeners(notes)
            if not durable and callbacks:  # what waits for durability is never told it
                log.error("journal %s: %d record(s) not durable, not reported as such",
                          self.path, len(callbacks))
                callbacks = []
            for done in callbacks:
                try:
                    done()
                except Exception:  # a caller's callback never stops the journal
                    log.exception("journal callback failed")

    def _has_work(self) -> bool:
        return bool(self._pending or self._callbacks or self._notes or self._closed)

    def _wake_if_idle(self) -> None:
        """Wake the writer for the first record of a batch (caller holds ``_cond``)."""
        if not self._has_work():
            self._cond.notify()

    def _write_loop(self) -> None:
        """Write batches: one fsync per period at most, no wake-up while nothing is queued.

        Idle wake-ups would compete with a stop for the interpreter; from the first queued
        record the writer gathers one period, then writes the batch with one fsync.
        """
        while True:
            with self._cond:
                while not self._has_work():
                    self._cond.wait()
                if not self._closed:  # a durable record() meanwhile takes the batch along
                    self._cond.wait(timeout=self._period_s)
                closing = self._closed
            self._drain()
            if closing:
                return

    def _tell_listeners(self, notes: list[tuple[str, dict[str, Any]]]) -> None:
        for kind, fields in notes:
            for listener in self._listeners:
                try:
                    listener(kind, fields)
                except Exception:  # a listener never costs a journal record
                    log.exception("journal listener failed")

    def _write_batch(self, batch: list[str]) -> bool:
        """Write a batch; return False when the write failed (logged, kept in ``error``)."""
        with self._lock:
            if not self._fd_open:
                return True
            try:
                self._append("".join(batch))
            except OSError:
                log.exception("journal %s: write failed", self.path)
                return False
        return True

    def close(self) -> None:
        """Write what is queued, stop the writer thread and close the file (idempotent)."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        self._writer.join(timeout=5.0)
        with self._cond:
            notes, self._notes = self._notes, []
        self._tell_listeners(notes)
        with self._lock, self._sync_lock:
            try:
                self._append("".join(self._pending))
                _sync(self._fd)
            except OSError as err:  # the file is closed all the same
                self.error = err
                log.exception("journal %s: last write failed", self.path)
            self._pending = []
            os.close(self._fd)
            self._fd_open = False


def read_journal(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Return the records of a journal; a last line cut by a crash is skipped.

    Parameters
    ----------
    path : str or os.PathLike
        The journal file (JSON lines).

    Returns
    -------
    list of dict
        The records in order, each with ``seq``, ``wall``, ``mono_ns`` and ``kind``.
    """
    return list(iter_journal(path))


def iter_journal(path: str | os.PathLike[str]) -> Iterator[dict[str, Any]]:
    """Yield the records of a journal in order (see :func:`read_journal`).

    Parameters
    ----------
    path : str or os.PathLike
        The journal file (JSON lines).

    Returns
    -------
    iterator of dict
        The records, one at a time (a journal of any length in constant memory).
    """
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
    """Return one journal record as a readable line (wall time, kind, fields).

    Parameters
    ----------
    record : dict
        One record as :func:`read_journal` returns it.

    Returns
    -------
    str
        One line, without a newline.
    """
    extra = {k: v for k, v in record.items() if k not in ("seq", "wall", "mono_ns", "kind")}
    text = " ".join(f"{k}={v}" for k, v in extra.items() if v is not None)
    return f"{record.get('wall', '?'):<32} {record.get('kind', '?'):<15} {text}"


def print_journal(path: str | os.PathLike[str], *, kinds: list[str] | None = None,
                  as_json: bool = False, stream: TextIO | None = None) -> int:
    """Print a journal (readable lines, or JSON lines); return the number of records.

    Parameters
    ----------
    path : str or os.PathLike
        The journal file.
    kinds : list of str or None
        Only these kinds (None: all).
    as_json : bool
        JSON lines instead of readable lines.
    stream : file-like or None
        Where to write (default: ``sys.stdout``).

    Returns
    -------
    int
        The number of records printed.
    """
    out = stream if stream is not None else sys.stdout
    records = [r for r in read_journal(path) if not kinds or r.get("kind") in kinds]
    for r in records:
        out.write((json.dumps(r) if as_json else format_record(r)) + "\n")
    out.flush()
    return len(records)
