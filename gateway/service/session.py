"""One FES-cycling session: start policy, menu, mode and the control step, over the supervisor.

:class:`Session` is what the zenoh service drives: it takes *accepted* messages (decoding,
access and ``seq`` checks are the service's intake), asks :class:`safety.supervisor.Supervisor`
for transitions, keeps the patient's mode, runs the cycling controller once per stimulation
period and tells its :class:`Outbox` what to publish. It opens nothing and holds no clock of its
own (the supervisor's clock gives the time), so every rule is tested on a manual clock.

Rules (``contracts.md``, Phases):

- The brain switch stops a running or paused session at once (never confirmed). In an armed
  session it starts per ``start_policy``: ``switch`` at once; ``switch+confirm`` when the menu's
  ``confirm`` gaze follows within ``confirm_window_s``; ``double_switch`` when a second switch
  follows within it. The window holds in stream time *and* in the gateway's monotonic time (a
  node whose stream time restarted cannot confirm a switch made long ago). A start also needs
  every required node alive and heard within its heartbeat timeout, fresh crank state (the
  supervisor checks that) and a healthy link; so does an arm.
- Stops (a switch while running or paused, the menu's ``pause``, an estop) never wait on a
  slow operation: the supervisor zeroes the output and writes the phase record before the
  session lock is taken, and no device ack is waited for.
- A transition's record is written before ``state`` is published (a ``kill -9`` cannot lose
  a published phase) and fdatasync'd right after the put, before the session lock is let go
  (before the next command and before a started session's first pulse).
- Gaze commands act through ``[menu]``; mode changes (cadence target, intensity, controller)
  are journaled in the journal's next batch (one fsync for many), and published once durable.
- A controller whose output is not finite is a fault (estop), not silence.
- ``state`` is published once per change of phase or mode, after the journal has it;
  ``controller`` once per change of on/off or mode; ``stim`` with every non-zero command and
  once when the output returns to zero (at once when a transition zeroed it), never out of
  order with what the link was sent.
"""

from __future__ import annotations

import logging
import math
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from gateway.cycling.controllers import CyclingController, Mode
from gateway.cycling.identify import SubjectGains
from gateway.cycling.registry import ControllerContext, make_controller
from gateway.service.config import MenuAction, SessionConfig, StartPolicy
from safety.command import SafeStimCommand, StimRequest
from safety.errors import ControllerFault
from safety.guard import zero
from safety.journal import Journal
from safety.phases import TRANSITIONS, Event, Phase, Transition
from safety.supervisor import Supervisor

__all__ = ["CLINICIAN_EVENTS", "Outbox", "Session", "StreamTimes"]

log = logging.getLogger(__name__)

MAX_ALIVE_NODES = 256
"""Most node names kept as alive (liveliness tokens are cheap to declare; memory is not)."""
CLINICIAN_EVENTS = {"arm": Event.ARM, "disarm": Event.DISARM, "estop": Event.ESTOP,
                    "reset": Event.RESET}


@dataclass(frozen=True)
class StreamTimes:
    """A ``stim`` message's times in each live stream's own time [s] (``eeg``, ``eog``)."""

    t_s: dict[str, float]
    """The message's ``t_s`` per stream [s]."""
    train_t0_s: dict[str, float] | None
    """The train's start per stream [s] (None: output zero); fixed when the train began."""


class Outbox(ABC):
    """Where a session's publications go (zenoh in the service, a list in tests)."""

    @abstractmethod
    def state(self, t_s: float, phase: str, mode: dict[str, Any], reason: str) -> None:
        """Publish ``state``.

        Parameters
        ----------
        t_s : float
            Session time [s].
        phase : str
            The phase.
        mode : dict
            Controller, cadence target [rpm] and intensity.
        reason : str
            Why the phase is what it is.
        """

    @abstractmethod
    def controller(self, on: bool, mode: dict[str, Any]) -> None:
        """Publish ``controller``.

        Parameters
        ----------
        on : bool
            Whether the cycling controller runs.
        mode : dict
            Controller, cadence target [rpm] and intensity.
        """

    @abstractmethod
    def stim(self, t_s: float, command: SafeStimCommand, train_t0_s: float | None = None,
             streams: StreamTimes | None = None) -> None:
        """Publish ``stim`` (what went to the link; when its pulse train began [s]).

        Parameters
        ----------
        t_s : float
            Session time [s].
        command : SafeStimCommand
            What the link took.
        train_t0_s : float or None
            When the present pulse train began [s, session time].
        streams : StreamTimes or None
            ``t_s`` and the train's start in each live stream's time [s].
        """


class Session:
    """Session control over one supervisor (see the module docstring).

    Parameters
    ----------
    cfg : SessionConfig
        The session's configuration (policy, menu, profile, initial mode).
    supervisor : Supervisor
        Owner of the phases, the guard and the output.
    outbox : Outbox
        Receives what is to be published.
    journal : Journal, optional
        The supervisor's journal, for mode changes and session commands.
    link_problem : callable, optional
        Returns why the stimulator link cannot stimulate (``None``: healthy); an arm, a start
        and a resume are refused while it says something.
    on_reset : callable, optional
        Called after a clinician's reset (the service re-initialises a faulted link there).
    """

    def __init__(self, cfg: SessionConfig, supervisor: Supervisor, outbox: Outbox,
                 journal: Journal | None = None, *,
                 link_problem: Callable[[], str | None] | None = None,
                 on_reset: Callable[[], None] | None = None,
                 stream_offsets: Callable[[], dict[str, float]] | None = None) -> None:
        self.cfg = cfg
        self.sup = supervisor
        self.outbox = outbox
        self.journal = journal
        self._link_problem = link_problem
        self._on_reset = on_reset
        self.mode: Mode = cfg.mode
        self._durable_mode: Mode = cfg.mode
        self._pattern = cfg.profile.pattern
        self._context = ControllerContext(self._pattern, gains=cfg.gains)
        self._ctrl: CyclingController = make_controller(self.mode.controller, self._context)
        self._identified: dict[str, Any] | None = None
        self._lock = threading.RLock()
        self._t0_ns = supervisor.now_ns()
        self._pending_s: float | None = None
        self._pending_ns = 0
        self._crank: tuple[int, float, float] | None = None
        self._alive: set[str] = set()
        self._last_step_ns: int | None = None
        self._published: tuple[Phase, Mode] | None = None
        self._controller_pub: tuple[bool, Mode] | None = None
        self._train: float | None = None
        """The frequency of the pulse train being published [Hz]; None: output zero."""
        self._train_t0_s = 0.0
        self._stream_offsets = stream_offsets or dict
        self._train_t0_stream_s: dict[str, float] = {}
        self.last_refusal: dict[str, str] | None = None
        self.counters: dict[str, int] = {"switch": 0, "gaze": 0, "clinician": 0, "refused": 0}

    # --- time -----------------------------------------------------------------------
    def t_s(self, t_ns: int | None = None) -> float:
        """Session time [s]: seconds since the session started (``state``/``stim`` ``t_s``).

        Parameters
        ----------
        t_ns : int or None
            A monotonic time [ns] (None: now).

        Returns
        -------
        float
            Seconds since the session started [s].
        """
        t = self.sup.now_ns() if t_ns is None else t_ns
        return round((t - self._t0_ns) / 1e9, 6)

    # --- intake ---------------------------------------------------------------------
    def clinician(self, action: str, user: str) -> Transition:
        """Apply a clinician action (arm, disarm, estop, reset).

        Parameters
        ----------
        action : str
            ``arm``, ``disarm``, ``estop`` or ``reset``.
        user : str
            Who asked (journaled).

        Returns
        -------
        Transition
            The transition, accepted or refused (with its reason).
        """
        event = CLINICIAN_EVENTS[action]
        why = f"clinician {action} by {user}"
        if event is Event.ESTOP:  # first the supervisor (zero output), then the session lock
            tr = self._ask(event, why, user=user)
            with self._lock:
                self.counters["clinician"] += 1
                self._pending_s = None
                self._after(tr)
            return tr
        with self._lock:
            self.counters["clinician"] += 1
            self._pending_s = None
            problem = self._link_problem() if self._link_problem is not None else None
            if event is Event.ARM and problem is not None:
                tr = Transition(event, self.sup.phase, self.sup.phase, False,
                                f"link not ready: {problem}")
                self._refuse("arm", tr.reason, user=user)
                return tr
            tr = self._ask(event, why, user=user)
            self._after(tr)
        if tr.changed and event is Event.RESET and self._on_reset is not None:
            self._on_reset()
        return tr

    def switch_stops(self) -> bool:
        """Whether a brain switch now would be a stop (running or paused)."""
        return self.sup.phase in (Phase.RUNNING, Phase.PAUSED)

    def switch(self, t_s: float, node: str = "bci", *,
               stop_only: bool = False) -> Transition | None:
        """Apply a brain-switch event at stream time ``t_s`` [s].

        ``stop_only``: the message is acted on only as a stop (it bypassed the ordering
        rules, which a stop never needs); in an armed session it then does nothing.

        Parameters
        ----------
        t_s : float
            Stream time of the switch [s].
        node : str
            The node that put it.
        stop_only : bool
            Act only as a stop.

        Returns
        -------
        Transition or None
            The transition it caused (None: none).
        """
        if self.switch_stops():  # the stop goes first, before the session lock
            tr = self._ask(Event.STOP, f"patient switch at {t_s:.3f} s", node=node)
            with self._lock:
                self.counters["switch"] += 1
                self._pending_s = None
                self._after(tr)
            return tr  # meant as a stop: never turned into a start, even if refused
        if stop_only:
            return None
        with self._lock:
            self.counters["switch"] += 1
            phase = self.sup.phase
            if phase is not Phase.ARMED:
                self._refuse("switch", f"switch ignored in {phase.value}", t_s=t_s)
                return None
            policy = self.cfg.start_policy
            if policy is StartPolicy.SWITCH or (policy is StartPolicy.DOUBLE_SWITCH
                                                and self._within(t_s)):
                return self._start(f"patient {policy} at {t_s:.3f} s", node)
            self._pending_s = t_s
            self._pending_ns = self.sup.now_ns()
            self._note("start_pending", policy=policy, t_s=t_s, node=node,
                       window_s=self.cfg.confirm_window_s)
            return None

    def gaze_stops(self, direction: str, size: str | None) -> bool:
        """Whether this gaze command is the menu's ``pause`` (a stop: never ordered out).

        Parameters
        ----------
        direction : str
            The gaze direction.
        size : str or None
            ``short``, ``long`` or None.

        Returns
        -------
        bool
            True when the menu maps it to ``pause``.
        """
        return self.cfg.action(direction, size) is MenuAction.PAUSE

    def gaze(self, t_s: float, direction: str, size: str | None,
             node: str = "eog", *, stop_only: bool = False) -> Transition | None:
        """Apply a gaze command through the menu; return the transition it caused, if any.

        ``stop_only``: act only if the command is the menu's ``pause``.

        Parameters
        ----------
        t_s : float
            Stream time of the command [s].
        direction : str
            The gaze direction.
        size : str or None
            ``short``, ``long`` or None.
        node : str
            The node that put it.
        stop_only : bool
            Act only if it is the menu's ``pause``.

        Returns
        -------
        Transition or None
            The transition it caused (None: none).
        """
        action = self.cfg.action(direction, size)
        if action is MenuAction.PAUSE:  # a stop: the supervisor first, then the session lock
            tr = self._ask(Event.PAUSE, f"menu pause at {t_s:.3f} s", node=node)
            with self._lock:
                self.counters["gaze"] += 1
                self._after(tr)
            return tr
        if stop_only:
            return None
        with self._lock:
            self.counters["gaze"] += 1
            if action is None:
                self._note("gaze_unmapped", direction=direction, size=size, t_s=t_s)
                return None
            return self._act(action, t_s, node)

    def crank(self, t_ns: int, angle_rad: float, cadence_rad_s: float) -> None:
        """Feed crank state received at ``t_ns`` [ns].

        Parameters
        ----------
        t_ns : int
            When it was received [ns, monotonic].
        angle_rad : float
            Right-crank angle [rad].
        cadence_rad_s : float
            Cadence [rad/s], as ``plant/state`` carries it.
        """
        with self._lock:
            self._crank = (t_ns, angle_rad, cadence_rad_s)
        self.sup.crank(t_ns, cadence_rad_s)

    def heartbeat(self, node: str, t_ns: int) -> None:
        """Feed a heartbeat of ``node`` received at ``t_ns`` [ns].

        Parameters
        ----------
        node : str
            The node's name.
        t_ns : int
            When it was received [ns, monotonic].
        """
        self.sup.heartbeat(node, t_ns)

    def node_alive(self, node: str) -> None:
        """Record that ``node`` declared its liveliness token (at most 256 names are kept).

        Parameters
        ----------
        node : str
            The node's name.
        """
        with self._lock:
            if len(self._alive) < MAX_ALIVE_NODES or node in self.cfg.required_nodes:
                self._alive.add(node)

    def node_gone(self, node: str) -> None:
        """Record that ``node`` lost its token; a required node latches estop.

        Parameters
        ----------
        node : str
            The node's name.
        """
        with self._lock:
            self._alive.discard(node)
            tr = self.sup.node_gone(node)
            if tr is not None:
                self._after(tr)

    def shutdown(self, reason: str = "gateway shutdown") -> None:
        """End the session cleanly: stop (zero output) and disarm; estop stays latched.

        Parameters
        ----------
        reason : str
            Journaled with the transitions.
        """
        with self._lock:
            self._pending_s = None
            for event in (Event.STOP, Event.DISARM):
                if (self.sup.phase, event) in TRANSITIONS:
                    self._after(self._ask(event, reason))

    def fault(self, event: Event, reason: str) -> None:
        """Report a link or device error (latches estop).

        Parameters
        ----------
        event : Event
            ``LINK_ERROR``, ``DEVICE_ERROR`` or ``LOOP_OVERRUN``.
        reason : str
            What happened (journaled, in ``state``).
        """
        with self._lock:
            self._after(self._ask(event, reason))

    # --- control --------------------------------------------------------------------
    def control_step(self) -> SafeStimCommand:
        """Run one control period: controller -> profile -> guard -> output; publish.

        A non-finite controller output or state latches estop (``controller_fault``).
        """
        with self._lock:
            try:
                request = self._request(self.sup.now_ns())
            except ControllerFault as err:
                request = None
                self._after(self._ask(Event.CONTROLLER_FAULT, str(err)))
        command = self.sup.step(request)  # outside the session lock: a stop never waits on it
        with self._lock:
            if request is not None:  # the controller tracks what the guard let through
                self._ctrl.observe(self.cfg.profile.intensities_of(command))
                self._take_identification()
            self._sync()
            if command is self.sup.last_command:  # else a transition has zeroed it since
                self._publish_stim(command, self.sup.last_delivered)
        return command

    @property
    def gains(self) -> SubjectGains | None:
        """The patient's gains the session builds ``pid`` and ``rise`` with (None: defaults)."""
        return self._context.gains

    def _take_identification(self) -> None:
        """Journal an ``identify`` run that has measured, and use its gains from now on."""
        found = self._ctrl.identification()
        if found is None or found is self._identified:  # the same dict until a new run
            return
        self._identified = found
        self._context = replace(self._context, gains=SubjectGains.from_dict(found))
        self._note("identified", **found)
        log.info("identified: Ku %.4f level/rpm, Tu %.2f s; gains %s",
                 found["ultimate_gain_level_per_rpm"], found["ultimate_period_s"],
                 found["gains"])

    def _publish_stim(self, command: SafeStimCommand, delivered: bool = True) -> None:
        """Publish what the link accepted: a command it did not take counts as zero."""
        on = delivered and not command.is_zero
        t_s = self.t_s(command.t_ns)
        train = command.frequency_hz if on else None
        if on or self._train is not None:  # stimulating, or the zero that ends it
            mono_s = command.t_ns / 1e9  # + stream time - monotonic time, per live stream
            in_streams = {k: round(mono_s + o, 6) for k, o in self._stream_offsets().items()}
            if train is not None and train != self._train:
                self._train_t0_s = t_s  # output on from zero, or a new frequency
                self._train_t0_stream_s = in_streams
            shown = command if delivered else zero(command.t_ns)
            streams = StreamTimes(in_streams, dict(self._train_t0_stream_s) if on else None)
            self.outbox.stim(t_s, shown, self._train_t0_s if on else None, streams)
        self._train = train

    def _request(self, now: int) -> StimRequest | None:
        dt = 1.0 / self.cfg.profile.frequency_hz
        if self._last_step_ns is not None:
            dt = min(max((now - self._last_step_ns) / 1e9, 0.0), 4 * dt)
        self._last_step_ns = now
        if self.sup.phase is not Phase.RUNNING or self._crank is None:
            return None
        t_ns, angle, cadence = self._crank
        angle = (angle + cadence * max(now - t_ns, 0) / 1e9) % (2 * math.pi)
        levels = self._ctrl.intensities(self.t_s(now), angle, cadence, dt, self.mode,
                                        self._pattern)
        if not all(math.isfinite(v) for v in levels.values()) or not self._ctrl.finite():
            raise ControllerFault(f"controller {self._ctrl.name} produced a non-finite output "
                                  f"or state at {self.t_s(now):.3f} s")
        return self.cfg.profile.request(now, levels)

    # --- menu -----------------------------------------------------------------------
    def _act(self, action: MenuAction, t_s: float, node: str) -> Transition | None:
        phase = self.sup.phase
        if action is MenuAction.CONFIRM:
            if (phase is Phase.ARMED and self.cfg.start_policy is StartPolicy.SWITCH_CONFIRM
                    and self._within(t_s)):
                return self._start(f"patient switch + confirm at {t_s:.3f} s", node)
            self._refuse("confirm", "no switch awaiting confirmation", t_s=t_s)
            return None
        if action is MenuAction.CANCEL:
            self._pending_s = None
            self._note("start_cancelled", t_s=t_s, node=node)
            return None
        if action is MenuAction.RESUME:
            problem = self._link_problem() if self._link_problem is not None else None
            if problem is not None:
                self._refuse("resume", f"link not ready: {problem}", t_s=t_s)
                return None
            tr = self._ask(Event.RESUME, f"menu resume at {t_s:.3f} s", node=node)
            if tr.changed and tr.after is Phase.RUNNING:
                self._restart_controller()
            self._after(tr)
            return tr
        self._set_mode(self._changed_mode(action), f"menu {action}")
        return None

    def _changed_mode(self, action: MenuAction) -> Mode:
        m, c = self.mode, self.cfg
        if action in (MenuAction.CADENCE_UP, MenuAction.CADENCE_DOWN):
            step = c.cadence_step_rpm if action is MenuAction.CADENCE_UP else -c.cadence_step_rpm
            rpm = min(max(m.cadence_target_rpm + step, c.cadence_min_rpm), c.cadence_max_rpm)
            return replace(m, cadence_target_rpm=round(rpm, 9))
        if action in (MenuAction.INTENSITY_UP, MenuAction.INTENSITY_DOWN):
            step = c.intensity_step if action is MenuAction.INTENSITY_UP else -c.intensity_step
            return replace(m, intensity=round(min(max(m.intensity + step, 0.0), 1.0), 9))
        i = c.controllers.index(m.controller) if m.controller in c.controllers else -1
        return replace(m, controller=c.controllers[(i + 1) % len(c.controllers)])

    def _set_mode(self, mode: Mode, why: str) -> None:
        if mode == self.mode:
            self._refuse("mode", f"{why}: already at its bound")
            return
        if mode.controller != self.mode.controller:
            self._ctrl = make_controller(mode.controller, self._context)
        self.mode = mode
        if self.sup.phase is Phase.RUNNING and self._crank is not None:
            self._restart_controller()
        if self.journal is None:
            self._mode_durable(mode, why)
            return
        self.journal.record_async("mode", on_durable=lambda: self._mode_durable(mode, why),
                                  reason=why, **mode.as_dict())

    def _mode_durable(self, mode: Mode, why: str) -> None:
        """Publish a mode once its record is durable (the journal's writer thread calls it)."""
        with self._lock:
            self._durable_mode = mode
            self._sync(why)

    # --- helpers --------------------------------------------------------------------
    def _within(self, t_s: float) -> bool:
        """Whether a switch is pending within the window, in stream and in the gateway's time."""
        p = self._pending_s
        if p is None or not 0.0 <= t_s - p <= self.cfg.confirm_window_s:
            return False
        return (self.sup.now_ns() - self._pending_ns) / 1e9 <= self.cfg.confirm_window_s

    def _start(self, why: str, node: str) -> Transition | None:
        self._pending_s = None
        now = self.sup.now_ns()
        missing = [n for n in self.cfg.required_nodes
                   if n not in self._alive or self.sup.dogs[f"hb/{n}"].expired(now)]
        if missing:
            self._refuse("start", f"required node(s) not alive: {', '.join(missing)}")
            return None
        problem = self._link_problem() if self._link_problem is not None else None
        if problem is not None:
            self._refuse("start", f"link not ready: {problem}")
            return None
        tr = self._ask(Event.START, why, node=node)
        if tr.changed:
            self._restart_controller()
        self._after(tr)
        return tr

    def _restart_controller(self) -> None:
        angle, cadence = (0.0, 0.0) if self._crank is None else self._crank[1:]
        self._ctrl.reset(self.t_s(), angle, cadence, self.mode)

    def _ask(self, event: Event, reason: str, **info: Any) -> Transition:
        """Request a transition; its log line waits until :meth:`_after` has published it."""
        return self.sup.request(event, reason, log_now=False, sync=False, **info)

    def _after(self, tr: Transition) -> None:
        if not tr.accepted:  # the supervisor journaled the refusal
            self._refuse(tr.event.value, tr.reason, journal=False)
        try:
            self._sync()
        finally:  # the record was written; durable before anything else
            if not self.sup.sync_journal():
                self._sync()  # the fdatasync failed: estop latched, published now
        if self._train is not None and self.sup.last_command.is_zero:
            self._publish_stim(self.sup.last_command)  # the zero the transition sent
        self.sup.log_transition(tr)

    def _refuse(self, what: str, reason: str, *, journal: bool = True, **info: Any) -> None:
        self.counters["refused"] += 1
        self.last_refusal = {"what": what, "reason": reason}
        if journal:
            self._note("refused", what=what, reason=reason, **info)
        log.info("refused %s: %s", what, reason)

    def _note(self, kind: str, **fields: Any) -> None:
        if self.journal is not None:
            self.journal.record_async(kind, **fields)

    def _sync(self, why: str | None = None) -> None:
        """Publish ``state`` / ``controller`` if the phase or durable mode changed."""
        phase, mode = self.sup.phase, self._durable_mode
        if self._published != (phase, mode):
            tr = self.sup.last_transition
            reason = why if why is not None else (tr.reason if tr is not None else "start-up")
            self._published = (phase, mode)
            self.outbox.state(self.t_s(), phase.value, mode.as_dict(), reason)
        on = phase is Phase.RUNNING
        if self._controller_pub != (on, mode):
            self._controller_pub = (on, mode)
            self.outbox.controller(on, mode.as_dict())

    def publish_initial(self) -> None:
        """Publish the start-up ``state`` and ``controller``."""
        with self._lock:
            self._sync("start-up")

    def status(self) -> dict[str, Any]:
        """Return the ``state`` fields plus counters and the supervisor snapshot."""
        with self._lock:
            tr = self.sup.last_transition
            return {"t_s": self.t_s(), "phase": self.sup.phase.value, "mode": self.mode.as_dict(),
                    "reason": tr.reason if tr is not None else "start-up",
                    "start_policy": self.cfg.start_policy,
                    "awaiting_confirm": self._pending_s is not None,
                    "alive_nodes": sorted(self._alive), "required_nodes":
                    list(self.cfg.required_nodes), "session_counters": dict(self.counters),
                    "last_refusal": self.last_refusal, "supervisor": self.sup.status()}
