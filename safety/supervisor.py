"""The supervisor: phases, guard, watchdogs and journal behind one lock.

The gateway holds one :class:`Supervisor` per session. It asks for transitions
(:meth:`Supervisor.request`), feeds crank state and heartbeats, and calls :meth:`step` once
per control period with what the controller wants. Every output leaves through the
supervisor's ``output`` sink *under its lock*, so a stop that arrives on another thread can
never be overtaken by a control step already in flight: stop always wins.

Order on every transition (``design.md``): the output goes to zero first (the zero command is
written to the link, which does not wait for the device's ack on this path), then the journal
record is written (and made durable, unless the caller asks ``sync=False`` to publish the new
state first and :meth:`Supervisor.sync_journal` right after), then the caller may publish.
The phase is read and written under one lock, so nobody sees (or publishes) a phase whose
record is not yet in the journal, whichever thread made the transition.

The ``output`` sink returns whether the link accepted the command (``False``: a failed or
faulted link); :attr:`Supervisor.last_delivered` keeps that, so that ``stim`` reports only what
the link accepted.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from typing import Any

from safety.clock import SYSTEM_CLOCK, Clock
from safety.command import SafeStimCommand, StimRequest
from safety.guard import Decision, Finding, GuardState, Verdict, check, zero
from safety.journal import Journal
from safety.limits import StimLimits
from safety.phases import FAULT_EVENTS, Event, Phase, PhaseMachine, Transition
from safety.watchdog import WatchdogSet

__all__ = ["CRANK", "Supervisor"]

log = logging.getLogger(__name__)

CRANK = "crank"
"""Name of the crank-state watchdog."""


class Supervisor:
    """Owns a session's phase, guard state and watchdogs; the only path to the output.

    Parameters
    ----------
    limits : StimLimits
        The limits in force.
    output : callable, optional
        Called with every :class:`SafeStimCommand` that should reach the device (under the
        supervisor's lock; it must not block for long); returns whether the link accepted it
        (``None`` counts as accepted).
    journal : Journal, optional
        Where phase changes, faults and guard decisions are recorded.
    clock : Clock
        Monotonic clock for deadlines.
    required_nodes : iterable of str
        Nodes whose heartbeat silence pauses and whose loss latches estop.
    """

    def __init__(self, limits: StimLimits, *,
                 output: Callable[[SafeStimCommand], bool | None] | None = None,
                 journal: Journal | None = None, clock: Clock = SYSTEM_CLOCK,
                 required_nodes: Iterable[str] = ()) -> None:
        self.limits = limits
        self._output = output
        self._journal = journal
        self._clock = clock
        self._lock = threading.RLock()
        self._phase_unsynced = False  # a phase record written with sync=False, fdatasync owed
        self._phases = PhaseMachine()
        self._guard = GuardState()
        self._cadence_rad_s: float | None = None
        self._active: dict[tuple[str, int | None], Finding] = {}
        self._last_step_ns: int | None = None
        self.required_nodes = tuple(required_nodes)
        self.dogs = WatchdogSet()
        self.dogs.add(CRANK, round(limits.crank_stale_s * 1e9))
        for node in self.required_nodes:
            self.dogs.add(f"hb/{node}", round(limits.heartbeat_timeout_s * 1e9))
        self.last_command: SafeStimCommand = zero(clock.monotonic_ns())
        self.last_delivered = True
        """Whether the link accepted :attr:`last_command`."""
        self.last_transition: Transition | None = None
        """The last transition that changed the phase (its reason is the state's reason)."""
        self.counters: dict[str, int] = {"steps": 0, "clamped": 0, "rejected": 0}

    @property
    def phase(self) -> Phase:
        """The current phase (read under the lock: never ahead of its journal record)."""
        with self._lock:
            return self._phases.phase

    def now_ns(self) -> int:
        """Return the supervisor's clock [ns]."""
        return self._clock.monotonic_ns()

    def crank_fresh(self, t_ns: int | None = None) -> bool:
        """Whether crank state arrived within ``crank_stale_s``.

        Parameters
        ----------
        t_ns : int or None
            Monotonic time now [ns] (None: the supervisor's clock).

        Returns
        -------
        bool
            True when the crank watchdog has been kicked within ``crank_stale_s``.
        """
        return not self.dogs[CRANK].expired(self.now_ns() if t_ns is None else t_ns)

    def request(self, event: Event, reason: str = "", *, log_now: bool = True,
                sync: bool = True, **info: Any) -> Transition:
        """Ask for a transition; on a change the output is zeroed and journaled first.

        ``log_now=False``: the caller logs it with :meth:`log_transition` once it has told
        the others (a log line's cost is then not on the way to the published state).
        ``sync=False``: the phase record is written (a ``kill -9`` cannot lose it) but its
        fdatasync is left to the caller's :meth:`sync_journal`, after it has published the
        change; no stimulation pulse is emitted before it is durable (:meth:`step` syncs).

        Parameters
        ----------
        event : Event
            What is asked (arm, start, stop, pause, resume, estop, a fault...).
        reason : str
            Why, for the journal and the ``state`` message.
        log_now : bool
            Log the transition before returning (see above).
        sync : bool
            Make the phase record durable before returning (see above).
        **info
            More fields for the journal record (e.g. ``node``, ``user``).

        Returns
        -------
        Transition
            What happened: before, after, accepted, reason.
        """
        with self._lock:
            t = self.now_ns()
            fresh = self.crank_fresh(t)
            if event is Event.START and not fresh:
                tr = Transition(event, self.phase, self.phase, False, "no fresh crank state")
            else:
                tr = self._phases.request(event, reason, crank_fresh=fresh)
            if tr.changed:
                self._enter(tr, t)
                try:
                    self._record("phase", sync=sync, event=event.value,
                                 before=tr.before.value, after=tr.after.value,
                                 reason=tr.reason, **info)
                except OSError as err:  # no record, no session: estop, whatever was asked
                    tr = self._journal_failed(err, t)
                else:
                    self._phase_unsynced = not sync
                    if event is Event.RESET and self._journal is not None:
                        self._journal.error = None  # the reset's record went in: writable again
            elif event in FAULT_EVENTS:
                self._emit(zero(t))
                # already latched: nothing changed, so no fsync (a flood of estops stays cheap)
                self._record_async("fault", event=event.value, phase=tr.after.value,
                                   reason=reason or event.value, **info)
            else:
                self._record_async("refused", event=event.value, phase=tr.before.value,
                                   reason=tr.reason, **info)
        if log_now:  # after the lock: a log handler's write never delays the next stop
            self.log_transition(tr)
        return tr

    @staticmethod
    def log_transition(tr: Transition) -> None:
        """Log a transition: a fault as a warning, a change of phase as info.

        Parameters
        ----------
        tr : Transition
            The transition :meth:`request` returned.
        """
        if tr.event in FAULT_EVENTS:
            log.warning("fault %s: phase %s -> %s (%s)", tr.event.value, tr.before.value,
                        tr.after.value, tr.reason)
        elif tr.changed:
            log.info("phase %s -> %s on %s (%s)", tr.before.value, tr.after.value,
                     tr.event.value, tr.reason)

    def crank(self, t_ns: int, cadence_rad_s: float) -> None:
        """Feed crank state received at ``t_ns`` [ns] (monotonic receive time).

        Parameters
        ----------
        t_ns : int
            Monotonic receive time [ns].
        cadence_rad_s : float
            Crank angular velocity [rad/s] (negative = forward).
        """
        with self._lock:
            self.dogs.kick(CRANK, t_ns)
            self._cadence_rad_s = cadence_rad_s

    def heartbeat(self, node: str, t_ns: int) -> None:
        """Feed a heartbeat of ``node`` received at ``t_ns`` [ns].

        Parameters
        ----------
        node : str
            The node's name.
        t_ns : int
            Monotonic receive time [ns].
        """
        with self._lock:
            self.dogs.kick(f"hb/{node}", t_ns)

    def node_gone(self, node: str) -> Transition | None:
        """Report that ``node`` lost its liveliness; latches estop if it is required.

        Parameters
        ----------
        node : str
            The node whose liveliness token disappeared.

        Returns
        -------
        Transition or None
            The estop transition for a required node, else None.
        """
        if node not in self.required_nodes:
            return None
        return self.request(Event.NODE_GONE, f"required node {node} gone")

    def step(self, request: StimRequest | None) -> SafeStimCommand:
        """Run one control period: watchdogs, then the guard; emit and return the command.

        Parameters
        ----------
        request : StimRequest or None
            What the controller would like (None: nothing, e.g. not running).

        Returns
        -------
        SafeStimCommand
            The sealed command sent to the output (zero unless running and every check passed).
        """
        with self._lock:
            t = self.now_ns()
            if self._journal is not None and self._journal.error is not None:
                self._journal_failed(self._journal.error, t)  # a batch the writer lost
            self._watch(t)
            cadence = self._cadence_rad_s if self.crank_fresh(t) else None
            decision = check(request, self._guard, self.limits, t,
                             running=self.phase is Phase.RUNNING, cadence_rad_s=cadence)
            self._commit(decision, t)
            command = decision.command
            if not command.is_zero and self._phase_unsynced and not self.sync_journal():
                command = zero(t)  # no pulse before the start's record is durable
            self._emit(command)
            return command

    def check_loop(self, t_ns: int | None = None) -> Transition | None:
        """Latch estop if the control loop has not stepped within ``loop_watchdog_s``.

        Meant for a monitor thread independent of the control loop.

        Parameters
        ----------
        t_ns : int or None
            Monotonic time now [ns] (None: the supervisor's clock).

        Returns
        -------
        Transition or None
            The estop transition when the loop watchdog expired, else None.
        """
        with self._lock:
            t = self.now_ns() if t_ns is None else t_ns
            if (self.phase is Phase.RUNNING and self._last_step_ns is not None
                    and t - self._last_step_ns > self.limits.loop_watchdog_s * 1e9):
                late_ms = (t - self._last_step_ns) / 1e6
                return self.request(Event.LOOP_OVERRUN, f"control loop late by {late_ms:.0f} ms")
            return None

    def _watch(self, t: int) -> None:
        self.check_loop(t)
        if self.phase is not Phase.RUNNING:
            return
        if self.dogs[CRANK].expired(t):
            age = self.dogs[CRANK].age_ns(t)
            shown = "never" if age is None else f"{age / 1e6:.0f} ms ago"
            self.request(Event.CRANK_STALE, f"crank state stale (last {shown})")
            return
        silent = [n for n in self.required_nodes if self.dogs[f"hb/{n}"].expired(t)]
        if silent:
            self.request(Event.NODE_SILENT, f"required node(s) silent: {', '.join(silent)}")

    def _commit(self, decision: Decision, t: int) -> None:
        self._guard = decision.state
        self._last_step_ns = t
        self.counters["steps"] += 1
        if decision.verdict is Verdict.CLAMP:
            self.counters["clamped"] += 1
        elif decision.verdict is Verdict.REJECT:
            self.counters["rejected"] += 1
        now = {f.key: f for f in decision.findings}
        for key, f in now.items():
            if key not in self._active:
                self._record_async("decision_start", verdict=decision.verdict.value,
                                   reason=f.reason, ch=f.ch, limit=f.limit, value=f.value)
                log.info("guard %s: %s ch=%s limit=%s value=%s", decision.verdict.value,
                         f.reason, f.ch, f.limit, f.value)
        for key, f in self._active.items():
            if key not in now:
                self._record_async("decision_end", reason=f.reason, ch=f.ch)
        self._active = now

    def _enter(self, tr: Transition, t: int) -> None:
        """Take a change of phase: its zero first (:meth:`_output_is_zero`), the guard stopped."""
        if not self._output_is_zero(tr.after):
            self._emit(zero(t))  # the output first
        self.last_transition = tr
        self._guard = self._guard.stopped(t)

    def _output_is_zero(self, after: Phase) -> bool:
        """Whether a change into ``after`` may skip re-sending zero.

        Only into ``running`` from an output the link already took as zero: a start has
        nothing to stop. Every other change, a stop above all, sends its zero first.
        """
        return after is Phase.RUNNING and self.last_command.is_zero and self.last_delivered

    def _emit(self, command: SafeStimCommand) -> None:
        self.last_command = command
        if self._output is not None:
            self.last_delivered = self._output(command) is not False

    def _record(self, kind: str, *, sync: bool = True, **fields: Any) -> None:
        if self._journal is not None:
            self._journal.record(kind, sync=sync, **fields)

    def sync_journal(self) -> bool:
        """Make every journal record written so far durable (after ``request(sync=False)``).

        Returns
        -------
        bool
            False when the fdatasync failed: estop is then latched (zero output).
        """
        if self._journal is None:
            return True
        with self._lock:  # a phase record written after this is owed again (request sets it)
            self._phase_unsynced = False
        try:
            self._journal.sync()
        except OSError as err:
            with self._lock:
                self._journal_failed(err, self.now_ns())
            return False
        return True

    def _journal_failed(self, err: OSError, t: int) -> Transition:
        """Latch estop and zero the output: the journal cannot be written (caller holds the lock).

        A session whose records cannot be kept must not stimulate (``docs/hazards.md`` H25);
        the estop is logged (its record could not be written either), and every later
        transition fails the same way until the journal is writable again (a reset too).
        """
        reason = f"journal write failed: {err}"
        if self._phases.phase is Phase.ESTOP:
            return Transition(Event.JOURNAL_ERROR, Phase.ESTOP, Phase.ESTOP, True, reason)
        tr = self._phases.request(Event.JOURNAL_ERROR, reason)
        self._enter(tr, t)
        log.error("fault journal_error: phase %s -> estop (%s)", tr.before.value, reason)
        return tr

    def _record_async(self, kind: str, **fields: Any) -> None:
        if self._journal is not None:
            self._journal.record_async(kind, **fields)

    def status(self) -> dict[str, Any]:
        """Return a JSON-ready snapshot: phase, counters, watchdog ages, active findings."""
        with self._lock:
            t = self.now_ns()
            ages = {n: (None if (a := d.age_ns(t)) is None else a / 1e9)
                    for n, d in self.dogs.dogs.items()}
            return {"phase": self.phase.value, "counters": dict(self.counters),
                    "watchdog_age_s": ages,
                    "active_findings": [f.reason for f in self._active.values()]}
