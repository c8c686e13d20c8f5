"""One FES-cycling session: start policy, menu, mode and the control step, over the supervisor.

:class:`Session` is what the zenoh service drives: it takes *accepted* messages (decoding,
access and ``seq`` checks are the service's intake), asks :class:`safety.supervisor.Supervisor`
for transitions, keeps the patient's mode, runs the cycling controller once per stimulation
period and tells its :class:`Outbox` what to publish. It opens nothing and holds no clock of its
own (the supervisor's clock gives the time), so every rule is tested on a manual clock.

Rules (``contracts.md``, Phases):

- The brain switch stops a running or paused session at once (never confirmed). In an armed
  session it starts per ``start_policy``: ``switch`` at once; ``switch+confirm`` when the menu's
  ``confirm`` gaze follows within ``confirm_window_s`` (stream time); ``double_switch`` when a
  second switch follows within it. A start also needs every required node alive and heard
  within its heartbeat timeout, and fresh crank state (the supervisor checks that).
- Gaze commands act through ``[menu]``; mode changes (cadence target, intensity, controller)
  are journaled durably, then published.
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
from dataclasses import replace
from typing import Any

from gateway.config import SessionConfig
from gateway.cycling.controllers import CyclingController, Mode
from gateway.cycling.registry import ControllerContext, make_controller
from safety.command import SafeStimCommand, StimRequest
from safety.journal import Journal
from safety.phases import TRANSITIONS, Event, Phase, Transition
from safety.supervisor import Supervisor

__all__ = ["CLINICIAN_EVENTS", "Outbox", "Session"]

log = logging.getLogger(__name__)

CLINICIAN_EVENTS = {"arm": Event.ARM, "disarm": Event.DISARM, "estop": Event.ESTOP,
                    "reset": Event.RESET}


class Outbox(ABC):
    """Where a session's publications go (zenoh in the service, a list in tests)."""

    @abstractmethod
    def state(self, t_s: float, phase: str, mode: dict[str, Any], reason: str) -> None:
        """Publish ``state``."""

    @abstractmethod
    def controller(self, on: bool, mode: dict[str, Any]) -> None:
        """Publish ``controller``."""

    @abstractmethod
    def stim(self, t_s: float, command: SafeStimCommand) -> None:
        """Publish ``stim`` (what went to the link)."""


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
    """

    def __init__(self, cfg: SessionConfig, supervisor: Supervisor, outbox: Outbox,
                 journal: Journal | None = None) -> None:
        self.cfg = cfg
        self.sup = supervisor
        self.outbox = outbox
        self.journal = journal
        self.mode: Mode = cfg.mode
        self._pattern = cfg.profile.pattern
        self._context = ControllerContext(self._pattern)
        self._ctrl: CyclingController = make_controller(self.mode.controller, self._context)
        self._lock = threading.RLock()
        self._t0_ns = supervisor.now_ns()
        self._pending_s: float | None = None
        self._crank: tuple[int, float, float] | None = None
        self._alive: set[str] = set()
        self._last_step_ns: int | None = None
        self._published: tuple[Phase, Mode] | None = None
        self._controller_pub: tuple[bool, Mode] | None = None
        self._stim_nonzero = False
        self.last_refusal: dict[str, str] | None = None
        self.counters: dict[str, int] = {"switch": 0, "gaze": 0, "clinician": 0, "refused": 0}

    # --- time -----------------------------------------------------------------------
    def t_s(self, t_ns: int | None = None) -> float:
        """Session time [s]: seconds since the session started (``state``/``stim`` ``t_s``)."""
        t = self.sup.now_ns() if t_ns is None else t_ns
        return round((t - self._t0_ns) / 1e9, 6)

    # --- intake ---------------------------------------------------------------------
    def clinician(self, action: str, user: str) -> Transition:
        """Apply a clinician action (arm, disarm, estop, reset)."""
        with self._lock:
            self.counters["clinician"] += 1
            self._pending_s = None
            tr = self.sup.request(CLINICIAN_EVENTS[action], f"clinician {action} by {user}",
                                  user=user)
            self._after(tr)
            return tr

    def switch(self, t_s: float, node: str = "bci") -> Transition | None:
        """Apply a brain-switch event at stream time ``t_s`` [s]."""
        with self._lock:
            self.counters["switch"] += 1
            phase = self.sup.phase
            if phase in (Phase.RUNNING, Phase.PAUSED):
                self._pending_s = None
                tr = self.sup.request(Event.STOP, f"patient switch at {t_s:.3f} s", node=node)
                self._after(tr)
                return tr
            if phase is not Phase.ARMED:
                self._refuse("switch", f"switch ignored in {phase.value}", t_s=t_s)
                return None
            policy = self.cfg.start_policy
            if policy == "switch" or (policy == "double_switch" and self._within(t_s)):
                return self._start(f"patient {policy} at {t_s:.3f} s", node)
            self._pending_s = t_s
            self._note("start_pending", policy=policy, t_s=t_s, node=node,
                       window_s=self.cfg.confirm_window_s)
            return None

    def gaze(self, t_s: float, direction: str, size: str | None,
             node: str = "eog") -> Transition | None:
        """Apply a gaze command through the menu; return the transition it caused, if any."""
        with self._lock:
            self.counters["gaze"] += 1
            action = self.cfg.action(direction, size)
            if action is None:
                self._note("gaze_unmapped", direction=direction, size=size, t_s=t_s)
                return None
            return self._act(action, t_s, node)

    def crank(self, t_ns: int, angle_rad: float, cadence_rad_s: float) -> None:
        """Feed crank state received at ``t_ns`` [ns]."""
        with self._lock:
            self._crank = (t_ns, angle_rad, cadence_rad_s)
        self.sup.crank(t_ns, cadence_rad_s)

    def heartbeat(self, node: str, t_ns: int) -> None:
        """Feed a heartbeat of ``node`` received at ``t_ns`` [ns]."""
        self.sup.heartbeat(node, t_ns)

    def node_alive(self, node: str) -> None:
        """Record that ``node`` declared its liveliness token."""
        with self._lock:
            self._alive.add(node)

    def node_gone(self, node: str) -> None:
        """Record that ``node`` lost its token; a required node latches estop."""
        with self._lock:
            self._alive.discard(node)
            tr = self.sup.node_gone(node)
            if tr is not None:
                self._after(tr)

    def shutdown(self, reason: str = "gateway shutdown") -> None:
        """End the session cleanly: stop (zero output) and disarm; estop stays latched."""
        with self._lock:
            self._pending_s = None
            for event in (Event.STOP, Event.DISARM):
                if (self.sup.phase, event) in TRANSITIONS:
                    self._after(self.sup.request(event, reason))

    def fault(self, event: Event, reason: str) -> None:
        """Report a link or device error (latches estop)."""
        with self._lock:
            self._after(self.sup.request(event, reason))

    # --- control --------------------------------------------------------------------
    def control_step(self) -> SafeStimCommand:
        """Run one control period: controller -> profile -> guard -> output; publish."""
        with self._lock:
            request = self._request(self.sup.now_ns())
        command = self.sup.step(request)  # outside the session lock: a stop never waits on it
        with self._lock:
            self._sync()
            if command is self.sup.last_command:  # else a transition has zeroed it since
                self._publish_stim(command)
        return command

    def _publish_stim(self, command: SafeStimCommand) -> None:
        if not command.is_zero or self._stim_nonzero:
            self.outbox.stim(self.t_s(command.t_ns), command)
        self._stim_nonzero = not command.is_zero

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
        return self.cfg.profile.request(now, levels)

    # --- menu -----------------------------------------------------------------------
    def _act(self, action: str, t_s: float, node: str) -> Transition | None:
        phase = self.sup.phase
        if action == "confirm":
            if (phase is Phase.ARMED and self.cfg.start_policy == "switch+confirm"
                    and self._within(t_s)):
                return self._start(f"patient switch + confirm at {t_s:.3f} s", node)
            self._refuse("confirm", "no switch awaiting confirmation", t_s=t_s)
            return None
        if action == "cancel":
            self._pending_s = None
            self._note("start_cancelled", t_s=t_s, node=node)
            return None
        if action in ("pause", "resume"):
            event = Event.PAUSE if action == "pause" else Event.RESUME
            tr = self.sup.request(event, f"menu {action} at {t_s:.3f} s", node=node)
            if tr.changed and tr.after is Phase.RUNNING:
                self._restart_controller()
            self._after(tr)
            return tr
        self._set_mode(self._changed_mode(action), f"menu {action}")
        return None

    def _changed_mode(self, action: str) -> Mode:
        m, c = self.mode, self.cfg
        if action in ("cadence_up", "cadence_down"):
            step = c.cadence_step_rpm if action == "cadence_up" else -c.cadence_step_rpm
            rpm = min(max(m.cadence_target_rpm + step, c.cadence_min_rpm), c.cadence_max_rpm)
            return replace(m, cadence_target_rpm=round(rpm, 9))
        if action in ("intensity_up", "intensity_down"):
            step = c.intensity_step if action == "intensity_up" else -c.intensity_step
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
        if self.journal is not None:
            self.journal.record("mode", reason=why, **mode.as_dict())
        self._sync(why)

    # --- helpers --------------------------------------------------------------------
    def _within(self, t_s: float) -> bool:
        p = self._pending_s
        return p is not None and 0.0 <= t_s - p <= self.cfg.confirm_window_s

    def _start(self, why: str, node: str) -> Transition | None:
        self._pending_s = None
        now = self.sup.now_ns()
        missing = [n for n in self.cfg.required_nodes
                   if n not in self._alive or self.sup.dogs[f"hb/{n}"].expired(now)]
        if missing:
            self._refuse("start", f"required node(s) not alive: {', '.join(missing)}")
            return None
        tr = self.sup.request(Event.START, why, node=node)
        if tr.changed:
            self._restart_controller()
        self._after(tr)
        return tr

    def _restart_controller(self) -> None:
        angle, cadence = (0.0, 0.0) if self._crank is None else self._crank[1:]
        self._ctrl.reset(self.t_s(), angle, cadence, self.mode)

    def _after(self, tr: Transition) -> None:
        if not tr.accepted:  # the supervisor journaled the refusal
            self._refuse(tr.event.value, tr.reason, journal=False)
        self._sync()
        if self._stim_nonzero and self.sup.last_command.is_zero:
            self._publish_stim(self.sup.last_command)  # the zero the transition sent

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
        """Publish ``state`` / ``controller`` if the phase or mode changed since last time."""
        phase, mode = self.sup.phase, self.mode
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
