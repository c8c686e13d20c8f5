"""Message intake of the gateway: decode, access check, ``seq`` check, count, dispatch.

Runs on zenoh's callback threads (non-blocking callbacks, never an undrained FIFO: a STOP
always gets through). A message is acted on only when it parses, has ``v`` = 1, comes from a
node ``allowed_nodes`` admits for its key, and has a ``seq`` above the last one of its node,
epoch and key; anything else is rejected, logged and counted by reason, and changes no state
(not even the last accepted ``seq``). Accepted commands and rejections are journaled (batched;
a flood only by its first ten and then every thousandth per reason).
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import asdict
from typing import Any

from gateway import keys
from gateway.messages import (
    BciCommand,
    ClinicianCommand,
    EogCommand,
    Heartbeat,
    Message,
    PlantState,
    SeqTracker,
)
from gateway.session import Session
from safety.errors import MessageError
from safety.journal import Journal

__all__ = ["Intake"]

log = logging.getLogger(__name__)

TYPES: dict[str, type[Message]] = {"cmd/bci": BciCommand, "cmd/eog": EogCommand,
                                   "cmd/clinician": ClinicianCommand, "plant/state": PlantState,
                                   "hb": Heartbeat}


class Intake:
    """Validate and dispatch the messages of one session (see the module docstring)."""

    def __init__(self, session: Session, allowed: Mapping[str, tuple[str, ...]],
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 journal: Journal | None = None) -> None:
        self.session = session
        self.journal = journal
        self.allowed = allowed
        self._clock_ns = clock_ns
        self._prefix = keys.session_prefix(session.cfg.session) + "/"
        self._seq = SeqTracker()
        self.rejected: Counter[str] = Counter()
        self.accepted: Counter[str] = Counter()

    def tail(self, key: str) -> str:
        """Return the key without the session prefix, ``hb/<node>`` as ``hb``."""
        tail = key.removeprefix(self._prefix)
        return "hb" if tail.startswith("hb/") else tail

    def on_sample(self, key: str, payload: bytes) -> bool:
        """Handle one sample; return whether it was accepted."""
        t_ns = self._clock_ns()
        tail = self.tail(key)
        cls = TYPES.get(tail)
        if cls is None:
            return self._reject("unknown_key", key, f"no handler for {key}")
        try:
            msg = cls.from_bytes(payload)
        except MessageError as err:
            return self._reject("version" if "version" in str(err) else "malformed", key,
                                str(err))
        names = self.allowed.get(tail)
        if names is not None and msg.node not in names:
            return self._reject("not_allowed", key, f"node {msg.node!r} may not put on {tail}")
        if tail == "hb" and key.rsplit("/", 1)[-1] != msg.node:
            return self._reject("not_allowed", key, f"heartbeat of {msg.node!r} on {key}")
        if not self._seq.accept(key, msg):
            return self._reject("seq", key, f"seq {msg.seq} of {msg.node!r} (epoch {msg.epoch}) "
                                "not above the last one")
        self.accepted[tail] += 1
        if tail.startswith("cmd/") and self.journal is not None:
            self.journal.record_async("command", key=tail, message=asdict(msg))
        self._dispatch(msg, t_ns)
        return True

    def _dispatch(self, msg: Any, t_ns: int) -> None:
        s = self.session
        if isinstance(msg, ClinicianCommand):
            s.clinician(msg.action, msg.user)
        elif isinstance(msg, BciCommand):
            s.switch(msg.t_s, msg.node)
        elif isinstance(msg, EogCommand):
            s.gaze(msg.t_s, msg.direction, msg.size, msg.node)
        elif isinstance(msg, PlantState):
            s.crank(t_ns, msg.crank_angle_rad, msg.cadence_rad_s)
        elif isinstance(msg, Heartbeat):
            s.heartbeat(msg.node, t_ns)

    def _reject(self, reason: str, key: str, text: str) -> bool:
        self.rejected[reason] += 1
        n = self.rejected[reason]
        if n <= 10 or n % 1000 == 0:  # a flood must not flood the log (or the journal) too
            log.warning("rejected on %s (%s, #%d): %s", key, reason, n, text)
            if self.journal is not None:
                self.journal.record_async("rejected", key=key, reason=reason, count=n,
                                          text=text[:200])
        return False

    def counters(self) -> dict[str, Any]:
        """Return the accepted count per key and rejected per reason (``status``)."""
        return {"accepted": dict(self.accepted), "rejected": dict(self.rejected),
                "rejected_total": sum(self.rejected.values())}
