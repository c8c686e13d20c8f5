"""Message intake of the gateway: decode, access check, ordering, instance, rate, dispatch.

Runs on zenoh's callback threads (non-blocking callbacks, never an undrained FIFO), one
subscriber per key so that a flood on one key is handled apart from the others. A message is
acted on only when it is within its byte bound and parses, has ``v`` = 1, comes from a node
``allowed_nodes`` admits for its key, and then:

- **Stops** (an ``estop``; a brain switch while running or paused; the menu's ``pause``) are
  acted on whatever their ``epoch``/``seq``, instance or rate: they are idempotent, and a stop
  lost to an ordering rule is stimulation that goes on. They are dispatched as stops only (a
  switch that came out of order never starts a session) and journaled.
- Everything else needs a ``seq`` above the last one of its node, epoch and key
  (:class:`~gateway.messages.SeqTracker`), the bound instance of a required node
  (:class:`~gateway.service.admission.InstanceRegistry`) and room in its node's rate
  (:class:`~gateway.service.admission.RateLimiter`).

Before any of that, a token bucket per key (:class:`~gateway.service.admission.KeyGate`) drops a
flood unparsed (a payload that may be a stop, an ``estop`` or a switch while running, is
always parsed). Anything refused is counted by reason, logged (the first ten and every
thousandth per reason) and journaled the same way (rate and flood excess once per second per
node or key), and changes no state. The fate of every clinician command, accepted or not,
goes back to its console on ``ack/<node>``.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable, Mapping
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
from gateway.service.admission import InstanceRegistry, KeyGate, RateLimiter
from gateway.service.session import Session
from safety.errors import MessageError
from safety.journal import Journal
from safety.phases import Phase, Transition

__all__ = ["TYPES", "Intake"]

log = logging.getLogger(__name__)

TYPES: dict[str, type[Message]] = {"cmd/bci": BciCommand, "cmd/eog": EogCommand,
                                   "cmd/clinician": ClinicianCommand, "plant/state": PlantState,
                                   "hb": Heartbeat}
AckSink = Callable[[str, dict[str, Any]], None]
"""Where acks go: (node, fields of :class:`~gateway.messages.Ack`)."""


class Intake:
    """Validate and dispatch the messages of one session (see the module docstring)."""

    def __init__(self, session: Session, allowed: Mapping[str, tuple[str, ...]],
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 journal: Journal | None = None, *, ack: AckSink | None = None,
                 rates: RateLimiter | None = None) -> None:
        self.session = session
        self.journal = journal
        self.allowed = allowed
        self._clock_ns = clock_ns
        self._ack = ack
        self._prefix = keys.session_prefix(session.cfg.session) + "/"
        self._seq = SeqTracker()
        self.rates = rates or RateLimiter()
        self.gate = KeyGate(protected=tuple(keys.hb(session.cfg.session, n)
                                            for n in session.cfg.required_nodes))
        limits = session.cfg.limits
        self.instances = InstanceRegistry(session.cfg.required_nodes,
                                          round(limits.heartbeat_timeout_s * 1e9))
        self.rejected: Counter[str] = Counter()
        self.accepted: Counter[str] = Counter()
        self.stops_out_of_order = 0

    def tail(self, key: str) -> str:
        """Return the key without the session prefix, ``hb/<node>`` as ``hb``.

        Parameters
        ----------
        key : str
            A key of this session.

        Returns
        -------
        str
            The tail (``cmd/bci``, ``plant/state``, ``hb``...).
        """
        tail = key.removeprefix(self._prefix)
        return "hb" if tail.startswith("hb/") else tail

    def on_sample(self, key: str, payload: bytes) -> bool:
        """Handle one sample; return whether it was accepted.

        Parameters
        ----------
        key : str
            The sample's key expression.
        payload : bytes
            Its payload (JSON).

        Returns
        -------
        bool
            Whether it was accepted (a refusal is counted by reason).
        """
        t_ns = self._clock_ns()
        tail = self.tail(key)
        cls = TYPES.get(tail)
        if cls is None:
            return self._reject("unknown_key", key, f"no handler for {key[:80]}")
        if not self._may_parse(key, tail, payload, t_ns):
            return False
        try:
            msg = cls.from_bytes(payload)
        except MessageError as err:
            return self._reject("version" if "version" in str(err) else "malformed", key,
                                str(err))
        names = self.allowed.get(tail)
        if names is not None and msg.node not in names:
            return self._reject("not_allowed", key, f"node {msg.node!r} may not put on {tail}",
                                msg)
        if tail == "hb" and key.rsplit("/", 1)[-1] != msg.node:
            return self._reject("not_allowed", key, f"heartbeat of {msg.node!r} on {key[:80]}")
        if self._is_stop(msg):
            return self._accept_stop(key, tail, msg, t_ns)
        order = self._seq.verdict(key, msg)
        if order is not None:
            return self._reject("seq", key, f"{order} (node {msg.node!r})", msg)
        if tail != "cmd/clinician" and tail != "plant/state":
            why = self.instances.admit(msg.node, msg.epoch, t_ns)
            if why is not None:
                return self._reject("second_instance", key, why, msg)
        ok, excess = self.rates.allow(msg.node, tail, t_ns)
        if not ok:
            return self._over_rate(key, msg, excess)
        self._seq.commit(key, msg)
        self.accepted[tail] += 1
        self._dispatch(key, msg, t_ns)
        if tail.startswith("cmd/") and self.journal is not None:  # after: the reaction waits
            self.journal.record_async("command", key=tail, message=msg.as_fields())
        return True

    def _may_parse(self, key: str, tail: str, payload: bytes, t_ns: int) -> bool:
        """Cut a flood on one key before decoding; a possible stop is always parsed."""
        if (tail == "cmd/clinician" and b'"estop"' in payload) or \
                (tail == "cmd/bci" and self.session.switch_stops()):
            return True
        ok, excess = self.gate.allow(key, tail, t_ns)
        if not ok:
            self.rejected["flood"] += 1
            if excess:
                log.warning("flood: %d message(s) on %s dropped unparsed", excess, key[:80])
                if self.journal is not None:
                    self.journal.record_async("flood", key=key[:120], dropped=excess)
        return ok

    # --- stops ----------------------------------------------------------------------
    def _is_stop(self, msg: Message) -> bool:
        s = self.session
        if isinstance(msg, ClinicianCommand):
            return msg.action == "estop"
        if isinstance(msg, BciCommand):
            return s.switch_stops()
        if isinstance(msg, EogCommand):
            return s.gaze_stops(msg.direction, msg.size)
        return False

    def _accept_stop(self, key: str, tail: str, msg: Message, t_ns: int) -> bool:
        """Act on a stop whatever its ordering; journal it (within its node's rate).

        Over its node's rate, a stop that has nothing left to stop (an estop while latched)
        is counted and dropped: a flood of estops costs no journal records.
        """
        order = self._seq.verdict(key, msg)
        if order is None:
            self._seq.commit(key, msg)
        else:
            self.stops_out_of_order += 1
        self.accepted[tail] += 1
        ok, _ = self.rates.allow(msg.node, tail, t_ns)
        s = self.session
        if not ok and isinstance(msg, ClinicianCommand) and s.sup.phase is Phase.ESTOP:
            self.rejected["rate"] += 1
            return True
        if isinstance(msg, BciCommand):
            tr = s.switch(msg.t_s, msg.node, stop_only=True)
        elif isinstance(msg, EogCommand):
            tr = s.gaze(msg.t_s, msg.direction, msg.size, msg.node, stop_only=True)
        else:
            assert isinstance(msg, ClinicianCommand)
            tr = s.clinician(msg.action, msg.user)
        if ok and self.journal is not None:  # after the stop: it waited for nothing
            self.journal.record_async("command", key=tail, message=msg.as_fields(), stop=True,
                                      ordering=order or "in order")
        if isinstance(msg, ClinicianCommand):
            self._ack_fate(key, msg, tr, t_ns)
        return True

    # --- dispatch -------------------------------------------------------------------
    def _dispatch(self, key: str, msg: Any, t_ns: int) -> None:
        s = self.session
        if isinstance(msg, ClinicianCommand):
            self._ack_fate(key, msg, s.clinician(msg.action, msg.user), t_ns)
        elif isinstance(msg, BciCommand):
            s.switch(msg.t_s, msg.node)
        elif isinstance(msg, EogCommand):
            s.gaze(msg.t_s, msg.direction, msg.size, msg.node)
        elif isinstance(msg, PlantState):
            s.crank(t_ns, msg.crank_angle_rad, msg.cadence_rad_s)
        elif isinstance(msg, Heartbeat):
            s.heartbeat(msg.node, t_ns)

    def _ack_fate(self, key: str, msg: Message, tr: Transition | None, t_ns: int) -> None:
        if tr is None:
            return
        fate = "applied" if tr.accepted else "refused"
        self._send_ack(key, msg, fate, tr.reason, tr.after.value, t_ns)

    def _send_ack(self, key: str, msg: Message, fate: str, reason: str, phase: str,
                  t_ns: int) -> None:
        if self._ack is None or not self.rates.allow(msg.node, "ack", t_ns)[0]:
            return
        self._ack(msg.node, {"of_key": self.tail(key), "of_epoch": msg.epoch, "of_seq": msg.seq,
                             "fate": fate, "reason": reason[:200], "phase": phase})

    # --- refusals -------------------------------------------------------------------
    def _over_rate(self, key: str, msg: Message, excess: int) -> bool:
        self.rejected["rate"] += 1
        if excess:
            log.warning("rate: %d message(s) of %r on %s over its rate dropped", excess, msg.node,
                        key[:80])
            if self.journal is not None:
                self.journal.record_async("rate_limited", key=self.tail(key), node=msg.node,
                                          dropped=excess)
        return False

    def _reject(self, reason: str, key: str, text: str, msg: Message | None = None) -> bool:
        self.rejected[reason] += 1
        n = self.rejected[reason]
        if n <= 10 or n % 1000 == 0:  # a flood must not flood the log (or the journal) too
            log.warning("rejected on %s (%s, #%d): %s", key[:80], reason, n, text)
            if self.journal is not None:
                self.journal.record_async("rejected", key=key[:120], reason=reason, count=n,
                                          text=text[:200])
        if isinstance(msg, ClinicianCommand):
            self._send_ack(key, msg, "rejected", f"{reason}: {text}", self.session.sup.phase.value,
                           self._clock_ns())
        return False

    # --- instances ------------------------------------------------------------------
    def instance_token(self, node: str, epoch: int, present: bool) -> bool:
        """Note an ``instance/<node>/<epoch>`` token; return whether a bound one went.

        ``True`` means the bound instance of a required node is gone (the caller reports the
        node gone).

        Parameters
        ----------
        node : str
            The node's name.
        epoch : int
            The instance's epoch.
        present : bool
            True: the token was declared; False: it went.

        Returns
        -------
        bool
            True when the bound instance of a required node went.
        """
        if present:
            if self.instances.token(node, epoch):
                log.warning("second instance of %r (epoch %d) refused while another lives",
                            node, epoch)
                if self.journal is not None:
                    self.journal.record_async("second_instance", node=node, epoch=epoch,
                                              bound=self.instances.bound.get(node))
            return False
        return self.instances.token_gone(node, epoch)

    def counters(self) -> dict[str, Any]:
        """Return the accepted count per key and rejected per reason (``status``)."""
        return {"accepted": dict(self.accepted), "rejected": dict(self.rejected),
                "rejected_total": sum(self.rejected.values()),
                "stops_out_of_order": self.stops_out_of_order,
                "tracked": {"seq": len(self._seq), "rate": len(self.rates)}}
