"""Delivery of a key's samples to the intake: a bounded ring in zenoh and one paced thread.

A zenoh *callback* subscriber runs Python, under the GIL, on zenoh's receive task for every
sample: a flood of 50 000 valid messages a second on one key then costs the gateway most of a
core and keeps zenoh's workers waiting for the GIL, and a stop on another key waits behind it
(issue 16 item 2: 51 ms in CI while ``eog`` flooded ``cmd/eog``). A :class:`PacedSubscriber`
has zenoh keep the key's samples in a :class:`zenoh.handlers.RingChannel` (Rust, no GIL; the
oldest are dropped when it is full) and hands them to the intake on its own thread; after a
sample the intake refused (a flood, over its rate, malformed), the thread pauses
``refused_pause_s`` before the next one. A flood then costs Python at most
``1 / refused_pause_s`` samples a second on that key, whatever its rate, and the rest is
dropped in zenoh. A key with nothing refused is delivered as it arrives (the thread blocks in
``recv`` with the GIL released).

Keys whose stops must always be parsed (``cmd/bci``, ``cmd/clinician``) keep callback
subscribers: a ring would drop a stop behind a flood on the same key.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

__all__ = ["REFUSED_PAUSE_S", "RING_CAPACITY", "PacedSubscriber"]

log = logging.getLogger(__name__)

RING_CAPACITY = 256
"""Samples a key's ring holds [samples]: a burst of genuine messages (a crank state at 1 kHz
for a quarter second) fits; beyond it the oldest are dropped."""

REFUSED_PAUSE_S = 0.002
"""Pause of a key's delivery after a refused sample [s]: at most 500 refused samples a second
reach Python on one key (the parse gate's rates are 50-1000/s)."""

Handle = Callable[[str, bytes], bool]
"""The intake: (key, payload) -> whether the sample was accepted."""


class PacedSubscriber:
    """Subscribe ``key`` through a ring and hand its samples to ``handle`` on one thread.

    Parameters
    ----------
    z : zenoh.Session
        The open session.
    key : str
        The key expression.
    handle : callable
        ``handle(key, payload) -> accepted``; an exception is logged and counts as refused.
    skip : frozenset of str
        Keys delivered by another subscriber (not handled here, no pause).
    capacity : int
        Samples the ring holds [samples].
    refused_pause_s : float
        Pause after a refused sample [s].
    """

    def __init__(self, z: zenoh.Session, key: str, handle: Handle, *,
                 skip: frozenset[str] = frozenset(), capacity: int = RING_CAPACITY,
                 refused_pause_s: float = REFUSED_PAUSE_S) -> None:
        self.key = key
        self._handle = handle
        self._skip = skip
        self._pause_s = refused_pause_s
        self._sub = z.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self._ring = self._sub.handler
        self.refused = 0
        self._thread = threading.Thread(target=self._run, name=f"intake {key}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                sample = self._ring.recv()  # the GIL is released while it waits
            except zenoh.ZError:  # undeclared: the ring is closed
                return
            key = str(sample.key_expr)
            if key in self._skip:
                continue
            try:
                accepted = self._handle(key, bytes(sample.payload.to_bytes()))
            except Exception:  # the thread must never die silently
                log.exception("intake failed on %s", key[:80])
                accepted = False
            if not accepted:
                self.refused += 1
                time.sleep(self._pause_s)

    def undeclare(self, timeout_s: float = 2.0) -> None:
        """Undeclare the subscriber and wait for its thread.

        Parameters
        ----------
        timeout_s : float
            Longest wait for the thread [s].
        """
        self._sub.undeclare()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
