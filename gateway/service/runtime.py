"""``python -m gateway run``: the zenoh service serving one or more sessions.

Per session: a safety journal, the stimulator link, a :class:`~safety.supervisor.Supervisor`
whose output sink is the link, a :class:`~gateway.service.session.Session`, an
:class:`~gateway.service.intake.Intake` on one subscriber per key (callbacks for ``cmd/bci`` and
``cmd/clinician``, paced rings for ``cmd/eog``, ``plant/state`` and ``hb/*``: see
:mod:`gateway.service.delivery`; liveliness ``alive/*``), the ``status`` queryable, and a
control thread stepping at the profile's stimulation frequency. One monitor thread checks
every loop's watchdog and every link's latched fault. The gateway node (``alive/gateway``,
``hb/gateway``) is declared last, when the session is ready for commands.

Link errors never raise through the supervisor: the sink records them and the control or
monitor thread turns them into ``link_error`` / ``device_error`` (estop) within one period.
While a failure is recorded or the link has a latched fault, the session refuses to arm,
start or resume; a clinician's reset re-initialises the link (:meth:`StimLink.reinit`) and
clears the failure only when the device answers again. ``stim`` reports what the link took.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from gateway import keys
from gateway.links.base import StimLink, open_link
from gateway.messages import (
    CHANNEL_LIST_INTER_PULSE_S,
    STREAMS,
    Ack,
    ControllerMsg,
    SeqTracker,
    SignalChunk,
    StateMsg,
    StimMsg,
)
from gateway.node import Node, zenoh_config
from gateway.service.config import GatewayConfig, SecurityConfig, SessionConfig, journal_path
from gateway.service.delivery import PacedSubscriber
from gateway.service.intake import Intake
from gateway.service.recorder import SessionRecorder
from gateway.service.session import Outbox, Session, StreamTimes
from gateway.streams import StreamOffset
from safety.command import SafeStimCommand
from safety.errors import ConfigError, DeviceFault, FesError, LinkError, MessageError
from safety.journal import Journal
from safety.phases import Event
from safety.supervisor import Supervisor

__all__ = ["Gateway", "apply_security", "gateway_zenoh_config"]

log = logging.getLogger(__name__)

MONITOR_PERIOD_S = 0.01
SERVED_QUERY_S = 1.0
"""How long a starting gateway waits for the network to say whether its session id is
already served [s] (a liveliness query: a router answers from its table at once)."""
DeviceEvents = Callable[[str, dict[str, Any]], None]
"""Hook for an in-process emulator's events: (session id, event) (benchmarks, the demo)."""


def gateway_zenoh_config(cfg: GatewayConfig) -> zenoh.Config:
    """Return the zenoh configuration: mode, endpoints, TLS, user/password, access control.

    Parameters
    ----------
    cfg : GatewayConfig
        The gateway's configuration.

    Returns
    -------
    zenoh.Config
        The configuration of the gateway's zenoh session.
    """
    conf = zenoh_config(mode=cfg.mode, listen=cfg.listen, connect=cfg.connect)
    apply_security(conf, cfg.security)
    return conf


def apply_security(conf: zenoh.Config, sec: SecurityConfig) -> None:
    """Put TLS / mTLS, user/password and access control into a zenoh configuration.

    Parameters
    ----------
    conf : zenoh.Config
        The configuration to change (in place).
    sec : SecurityConfig
        The files and settings (``[security]`` of a gateway configuration).
    """
    if sec.tls_root_ca is not None:
        tls = {"root_ca_certificate": str(sec.tls_root_ca),
               "listen_certificate": str(sec.tls_cert), "listen_private_key": str(sec.tls_key),
               "connect_certificate": str(sec.tls_cert), "connect_private_key": str(sec.tls_key),
               "enable_mtls": sec.mtls}
        for k, v in tls.items():
            conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    if sec.usrpwd_dictionary is not None:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file",
                          json.dumps(str(sec.usrpwd_dictionary)))
    if sec.user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(sec.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(sec.password))
    if sec.access_control is not None:
        conf.insert_json5("access_control", sec.access_control.read_text(encoding="utf-8"))


class ZenohOutbox(Outbox):
    """Publishes a session's ``state``, ``controller`` and ``stim`` through its gateway node."""

    def __init__(self, session_id: str) -> None:
        self.sid = session_id
        self.node: Node | None = None
        self._pending: list[tuple[str, type, dict[str, Any]]] = []

    def _put(self, key: str, cls: type, **fields: Any) -> None:
        if self.node is None:  # before the node exists (start-up): keep for later
            self._pending.append((key, cls, fields))
            return
        self.node.put(key, cls, **fields)

    def attach(self, node: Node) -> None:
        """Start publishing through ``node`` (what came before goes out first).

        Parameters
        ----------
        node : Node
            The gateway node of the session.
        """
        self.node = node
        for key, cls, fields in self._pending:
            node.put(key, cls, **fields)
        self._pending.clear()

    def state(self, t_s: float, phase: str, mode: dict[str, Any], reason: str) -> None:
        """Put ``state``.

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
        self._put(keys.state(self.sid), StateMsg, t_s=t_s, phase=phase, mode=mode, reason=reason)

    def controller(self, on: bool, mode: dict[str, Any]) -> None:
        """Put ``controller``.

        Parameters
        ----------
        on : bool
            Whether the cycling controller runs.
        mode : dict
            Controller, cadence target [rpm] and intensity.
        """
        self._put(keys.controller(self.sid), ControllerMsg, on=on, mode=mode)

    def ack(self, node: str, fields: dict[str, Any]) -> None:
        """Put ``ack/<node>``: the fate of one of that node's commands.

        Parameters
        ----------
        node : str
            The node whose command it was.
        fields : dict
            The fields of :class:`~gateway.messages.Ack`.
        """
        self._put(keys.ack(self.sid, node), Ack, **fields)

    def stim(self, t_s: float, command: SafeStimCommand, train_t0_s: float | None = None,
             streams: StreamTimes | None = None) -> None:
        """Put ``stim``.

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
        chans = [{"ch": o.ch, "amplitude_mA": round(o.amplitude_mA, 3),
                  "pulse_width_us": round(o.pulse_width_us, 1)} for o in command.channels]
        timing: dict[str, Any] = {}
        if train_t0_s is not None:
            timing["inter_pulse_s"] = CHANNEL_LIST_INTER_PULSE_S
        if streams is not None and streams.t_s:
            timing["t_stream_s"] = streams.t_s
            timing["train_t0_stream_s"] = streams.train_t0_s
        self._put(keys.stim(self.sid), StimMsg, t_s=t_s, frequency_hz=command.frequency_hz,
                  channels=chans, train_t0_s=train_t0_s, **timing)


@dataclass
class _LinkFailure:
    event: Event
    reason: str


class SessionRuntime:
    """Everything one session owns while the gateway runs."""

    def __init__(self, cfg: SessionConfig, gw: GatewayConfig,
                 device_events: DeviceEvents | None = None) -> None:
        self.cfg = cfg
        self._device_events = device_events
        self.journal = Journal(journal_path(cfg.session, gw.journal_dir))
        self._failure: _LinkFailure | None = None
        self._other_gateways: set[int] = set()  # instances of another gateway on this id
        self._failure_reported = False
        self._failure_lock = threading.Lock()
        try:
            self.link: StimLink = open_link(cfg.link, cfg.limits, **self._link_kwargs())
        except BaseException:
            self.journal.close()
            raise
        self.journal.record("session_start", session=cfg.session, link=self.link.name,
                            start_policy=cfg.start_policy, limits=cfg.limits.as_dict(),
                            profile=cfg.profile.as_dict())
        self.outbox = ZenohOutbox(cfg.session)
        self.sup = Supervisor(cfg.limits, output=self._sink, journal=self.journal,
                              required_nodes=cfg.required_nodes)
        self._offsets = {k: StreamOffset() for k in STREAMS}
        self._offsets_lock = threading.Lock()
        self.session = Session(cfg, self.sup, self.outbox, self.journal,
                               link_problem=self.link_problem, on_reset=self.reinit_link,
                               stream_offsets=self.stream_offsets)
        self.intake = Intake(self.session, cfg.allowed_nodes, journal=self.journal,
                             ack=self.outbox.ack)
        self.recorder = SessionRecorder(gw.record_dir, cfg.session) if cfg.record else None
        if self.recorder is not None:
            self.journal.add_listener(self.recorder.on_journal)
        self._stop = threading.Event()
        self._signal_seq = SeqTracker()
        self._unrecorded: set[str] = set()
        self._decls: list[Any] = []
        self.node: Node | None = None
        self._thread = threading.Thread(target=self._loop, name=f"control:{cfg.session}",
                                        daemon=True)
        self.overruns = 0

    def _link_kwargs(self) -> dict[str, Any]:
        if "+emulator" not in self.cfg.link:
            return {}
        sid, hook = self.cfg.session, self._device_events

        def on_event(ev: dict[str, Any]) -> None:
            log.debug("emulator %s: %s", sid, ev)
            if hook is not None:
                hook(sid, ev)

        return {"on_event": on_event}

    # --- output ---------------------------------------------------------------------
    def _sink(self, command: SafeStimCommand) -> bool:
        """Send to the link (the supervisor output, under its lock); record failures.

        Returns whether the link accepted the command.
        """
        if self._failure is not None and not command.is_zero:
            return False
        try:
            self.link.send(command)
            return True
        except DeviceFault as err:
            self._failure = self._failure or _LinkFailure(Event.DEVICE_ERROR, str(err))
        except (LinkError, OSError) as err:
            self._failure = self._failure or _LinkFailure(Event.LINK_ERROR, str(err))
        except FesError as err:  # a SafetyViolation from verify(): never bytes
            self._failure = self._failure or _LinkFailure(Event.DEVICE_ERROR, str(err))
        return False

    def link_problem(self) -> str | None:
        """Why the session may not stimulate now.

        A recorded failure, the link's fault, or another gateway serving the same session id.
        """
        failure = self._failure
        if failure is not None:
            return failure.reason
        with self._failure_lock:  # the set changes on zenoh's callback thread
            other = min(self._other_gateways, default=None)
        if other is not None:
            return _served_twice(self.cfg.session, other)
        return self.link.problem()

    def reinit_link(self) -> None:
        """After a reset: re-initialise a faulted link; clear the failure only if it answers."""
        if self.link_problem() is None:
            return
        try:
            self.link.reinit()  # under the link's lock: no output while it runs
        except (LinkError, OSError) as err:
            self.journal.record("link_reinit", ok=False, reason=str(err))
            log.warning("%s: link not re-initialised: %s", self.cfg.session, err)
            return
        with self._failure_lock:
            self._failure = None
            self._failure_reported = False
        self.journal.record("link_reinit", ok=True, link=self.link.name)
        log.warning("%s: link %s re-initialised", self.cfg.session, self.link.name)

    def check_link(self) -> None:
        """Turn a recorded or latched link failure into estop (once)."""
        with self._failure_lock:  # the control and the monitor thread both call this
            if self._failure is None and self.link.fault is not None:
                event = Event.LINK_ERROR if self.link.link_lost else Event.DEVICE_ERROR
                self._failure = _LinkFailure(event, f"{self.link.name}: {self.link.fault}")
            if self._failure is None or self._failure_reported:
                return
            self._failure_reported = True
            failure = self._failure
        self.session.fault(failure.event, failure.reason)

    # --- zenoh ----------------------------------------------------------------------
    def declare(self, z: zenoh.Session) -> None:
        """Declare subscribers, the queryable and then the gateway node (ready).

        Parameters
        ----------
        z : zenoh.Session
            The gateway's open session.
        """
        sid = self.cfg.session
        # one subscriber per key: a flood on one is delivered apart from a stop on another;
        # the keys whose stops are always parsed on callbacks, the others through a ring
        # (gateway.service.delivery), each required node's heartbeat in a ring of its own
        own_hb = frozenset(keys.hb(sid, n) for n in self.cfg.required_nodes)
        handle = self.intake.on_sample
        self._decls = [
            *(z.declare_subscriber(k, self._on_sample)
              for k in (keys.cmd_clinician(sid), keys.cmd_bci(sid))),
            *(PacedSubscriber(z, k, handle) for k in (keys.cmd_eog(sid), keys.plant_state(sid),
                                                      *sorted(own_hb))),
            PacedSubscriber(z, keys.heartbeats(sid), handle, skip=own_hb),
            z.liveliness().declare_subscriber(keys.alive_all(sid), self._on_alive, history=True),
            z.declare_queryable(keys.status(sid), self._on_query),
        ]
        # always: the streams' time goes into ``stim`` (issue 23); recorded if configured
        self._decls += [z.declare_subscriber(keys.signal_eeg(sid), self._on_signal),
                        z.declare_subscriber(keys.signal_eog(sid), self._on_signal)]
        self.session.publish_initial()
        self.node = Node(z, sid, "gateway", heartbeat_period_s=self.cfg.limits.heartbeat_period_s)
        # after the node: its own instance token is then known for its own (history=True
        # still delivers every node instance present, another gateway's among them)
        self._decls.append(z.liveliness().declare_subscriber(
            keys.instances(sid), self._on_instance, history=True))
        self.outbox.attach(self.node)
        self._thread.start()
        log.info("session %r ready: link %s, policy %s, required nodes %s", sid,
                 self.link.name, self.cfg.start_policy, list(self.cfg.required_nodes))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self.intake.on_sample(str(sample.key_expr), bytes(sample.payload.to_bytes()))
        except Exception:  # a callback must never die silently
            log.exception("intake failed on %s", sample.key_expr)

    def stream_offsets(self) -> dict[str, float]:
        """Return stream time - monotonic time [s] of each live stream seen so far."""
        with self._offsets_lock:
            return {k: o.offset_s for k, o in self._offsets.items() if o.offset_s is not None}

    def _on_signal(self, sample: zenoh.Sample) -> None:
        """Follow a stream's time, record its chunk (never acted on: the nodes decide)."""
        arrival_s = time.monotonic()
        key = str(sample.key_expr)
        try:
            chunk = SignalChunk.from_bytes(bytes(sample.payload.to_bytes()))
            if not self._signal_seq.accept(key, chunk):
                raise MessageError(f"repeated or old seq {chunk.seq} from {chunk.node}")
            kind = key.rsplit("/", 1)[-1]
            with self._offsets_lock:
                self._offsets[kind].observe(chunk.t0_s + len(chunk.data[0]) / chunk.fs_hz,
                                            arrival_s)
            if self.recorder is not None:
                self.recorder.chunk(kind, chunk)
        except MessageError as err:
            self.intake.rejected["signal"] += 1
            reason = str(err)
            kind = re.sub(r"\d+(\.\d+)?", "#", reason)[:80]
            if kind not in self._unrecorded and len(self._unrecorded) < 64:
                self._unrecorded.add(kind)  # once per kind of reason, not once per chunk
                log.warning("signal chunk not recorded: %s (further ones counted in "
                            "rejected['signal'])", reason)
        except Exception:
            log.exception("recording failed on %s", key)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        node = str(sample.key_expr).rsplit("/", 1)[-1]
        if node == "gateway":
            return
        if sample.kind == zenoh.SampleKind.PUT:
            self.session.node_alive(node)
            log.info("node %r alive on %r", node, self.cfg.session)
        else:
            level = logging.WARNING if node in self.cfg.required_nodes else logging.INFO
            log.log(level, "node %r gone from %r", node, self.cfg.session)
            self.session.node_gone(node)

    def _on_instance(self, sample: zenoh.Sample) -> None:
        *_, node, epoch_text = str(sample.key_expr).rsplit("/", 2)
        try:
            epoch = int(epoch_text)
        except ValueError:
            return
        present = sample.kind == zenoh.SampleKind.PUT
        if node == "gateway":
            self._on_gateway_instance(epoch, present)
            return
        if self.intake.instance_token(node, epoch, present):
            log.warning("instance %d of required node %r gone from %r", epoch, node,
                        self.cfg.session)
            self.session.node_gone(node)
        elif present and self.intake.instances.bound.get(node) == epoch:
            self.session.node_alive(node)

    def _on_gateway_instance(self, epoch: int, present: bool) -> None:
        """Another gateway on this session id latches estop and blocks arm/start until gone.

        Two gateways with one session id (two ergometers configured alike on one network,
        or two islands of a network joined) would both act on one patient's commands.
        """
        if self.node is not None and epoch == self.node.epoch:
            return
        with self._failure_lock:
            if not present:
                self._other_gateways.discard(epoch)
                return
            self._other_gateways.add(epoch)
        reason = _served_twice(self.cfg.session, epoch)
        log.error("%s", reason)
        self.session.fault(Event.ESTOP, reason)

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            query.reply(keys.status(self.cfg.session), json.dumps(self.status()).encode())
        except Exception:
            log.exception("status query failed")

    def status(self) -> dict[str, Any]:
        """``status``: the state fields, limits, link health and counters."""
        node = self.node
        return {"v": 1, "node": "gateway", "epoch": node.epoch if node else 0, "seq": 0,
                **self.session.status(), "limits": self.cfg.limits.as_dict(),
                "link": self.link.health(), "counters": self.intake.counters(),
                "loop_overruns": self.overruns}

    # --- control loop ---------------------------------------------------------------
    def _loop(self) -> None:
        period = 1.0 / self.cfg.profile.frequency_hz
        due = time.monotonic()
        while not self._stop.is_set():
            try:
                self.session.control_step()
                self.check_link()
            except Exception:
                log.exception("control step failed on %r", self.cfg.session)
                self.session.fault(Event.LOOP_OVERRUN, "control step failed (see the log)")
            due += period
            delay = due - time.monotonic()
            if delay < -period:  # late by more than a period: do not try to catch up
                self.overruns += 1
                due = time.monotonic()
                delay = 0.0
            self._stop.wait(max(delay, 0.0))

    def monitor(self) -> None:
        """Independent checks: the loop watchdog and the link's latched fault."""
        tr = self.sup.check_loop()
        if tr is not None:
            self.session.fault(Event.LOOP_OVERRUN, tr.reason)
        self.check_link()

    def close(self) -> None:
        """Zero the output, stop the loop, undeclare, close the link and the journal."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.session.shutdown()
        for d in self._decls:
            d.undeclare()
        if self.node is not None:
            self.node.close()
        self.link.close()
        if self.recorder is not None:
            self.journal.flush()  # the last annotations reach the recording before it closes
            files = self.recorder.close()
            self.journal.record("recording", files=[str(f) for f in files])
        self.journal.record("session_end", session=self.cfg.session)
        self.journal.close()


def _served_twice(session_id: str, epoch: int) -> str:
    return (f"another gateway serves session {session_id!r} on this zenoh network (instance "
            f"{epoch}): give each ergometer its own session id")


def refuse_if_served(z: zenoh.Session, session_id: str,
                     timeout_s: float = SERVED_QUERY_S) -> None:
    """Raise if a gateway already serves ``session_id`` on the network ``z`` reaches.

    Parameters
    ----------
    z : zenoh.Session
        The gateway's open session.
    session_id : str
        The session about to be served.
    timeout_s : float
        How long to wait for the network's answer [s].

    Raises
    ------
    ConfigError
        A gateway's instance token is on the network (one line: the session and the fix).
    """
    for reply in z.liveliness().get(keys.instances(session_id, "gateway"), timeout=timeout_s):
        if reply.ok is not None:
            epoch = str(reply.ok.key_expr).rsplit("/", 1)[1]
            raise ConfigError(_served_twice(session_id, int(epoch)) + "; if that gateway "
                              "has just stopped, start again in a few seconds")


class Gateway:
    """The service over one open zenoh session (see the module docstring).

    Use as ``with zenoh.open(conf) as z, Gateway(cfg, z) as gw: ...``; ``device_events``
    receives the events of in-process emulators (``sciencemode2+emulator://``).
    """

    def __init__(self, cfg: GatewayConfig, z: zenoh.Session, *,
                 device_events: DeviceEvents | None = None) -> None:
        self.cfg = cfg
        self.z = z
        self.runtimes: list[SessionRuntime] = []
        self._stop = threading.Event()
        try:
            for s in cfg.sessions:  # before any link opens: no device is touched
                refuse_if_served(z, s.session)
            for s in cfg.sessions:
                self.runtimes.append(SessionRuntime(s, cfg, device_events))
            for rt in self.runtimes:
                rt.declare(z)
        except BaseException:
            self.close()
            raise
        self._monitor = threading.Thread(target=self._monitor_loop, name="gateway-monitor",
                                         daemon=True)
        self._monitor.start()

    def _monitor_loop(self) -> None:
        while not self._stop.wait(MONITOR_PERIOD_S):
            for rt in self.runtimes:
                try:
                    rt.monitor()
                except Exception:
                    log.exception("monitor failed on %r", rt.cfg.session)

    def runtime(self, session_id: str) -> SessionRuntime:
        """Return the runtime of a session.

        Parameters
        ----------
        session_id : str
            The session's id.

        Returns
        -------
        SessionRuntime
            Its runtime (a :class:`KeyError` for an unknown id).
        """
        for rt in self.runtimes:
            if rt.cfg.session == session_id:
                return rt
        raise KeyError(session_id)

    def close(self) -> None:
        """Shut every session down (zero output first); idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        monitor = getattr(self, "_monitor", None)
        if monitor is not None:
            monitor.join(timeout=2.0)
        for rt in self.runtimes:
            try:
                rt.close()
            except Exception:
                log.exception("closing session %r", rt.cfg.session)

    def __enter__(self) -> Gateway:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
