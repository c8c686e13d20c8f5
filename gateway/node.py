"""zenoh node helpers: configuration, liveliness, heartbeats, numbered puts (``contracts.md``).

Every fesgate node (bci, eog, replay, console, plant) declares ``alive/<node>`` and
``instance/<node>/<epoch>`` (which instance it is: a second holder of ``alive/<node>`` cannot
mask this one's death), puts ``hb/<node>`` at 4 Hz, and numbers its puts per key (``seq``
increasing per key). The ``epoch`` does not come from the wall clock, which may be wrong or
stepped back: it is a random boot id drawn once per process plus a per-process counter
(:func:`new_epoch`), so every node instance has its own. Sessions are opened by the caller
with ``with zenoh.open(conf)``; a :class:`Node` is itself a context manager that undeclares
everything it declared.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import re
import secrets
import signal
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from gateway import keys
from gateway.messages import Heartbeat, Message
from safety.cli import POSITIVE
from safety.errors import ConfigError, LinkConfigError, LinkError, LinkTimeout

__all__ = ["Node", "add_client_arguments", "client_config", "new_epoch", "serve",
           "zenoh_config"]

log = logging.getLogger(__name__)

_BOOT_ID = secrets.randbits(46)
"""Random per process: epochs of two processes differ whatever their clocks say."""
_INSTANCES = itertools.count(1)


def new_epoch() -> int:
    """Return a new epoch: the process's random boot id and a per-process counter (< 2^63)."""
    return (_BOOT_ID << 16) | (next(_INSTANCES) & 0xFFFF)


def zenoh_config(*, mode: str = "peer", listen: Sequence[str] = (),
                 connect: Sequence[str] = (), multicast: bool = False,
                 lease_ms: int = 1000, base_file: str | None = None,
                 connect_timeout_s: float = 10.0) -> zenoh.Config:
    """Return a zenoh configuration (explicit endpoints, multicast scouting off by default).

    ``lease_ms`` is the transport lease: a hung peer is declared gone after about that long
    (``domain.md`` section 6). ``base_file`` is a zenoh JSON5 configuration to start from
    (TLS certificates, user/password: ``docs/security.md``); the arguments override it. A
    client keeps trying to reach its router for ``connect_timeout_s`` before ``zenoh.open``
    fails (nodes may start before the gateway).

    Parameters
    ----------
    mode : str
        ``peer``, ``client`` or ``router``.
    listen : sequence of str
        Endpoints to listen on, e.g. ``tcp/127.0.0.1:7447``.
    connect : sequence of str
        Endpoints to connect to.
    multicast : bool
        Multicast scouting (off: explicit endpoints only).
    lease_ms : int
        Transport lease [ms].
    base_file : str or None
        A zenoh JSON5 configuration to start from.
    connect_timeout_s : float
        How long a client keeps trying to reach a router [s].

    Returns
    -------
    zenoh.Config
        The configuration.
    """
    if base_file is not None:
        try:
            conf = zenoh.Config.from_file(base_file)
        except Exception as err:  # zenoh raises its own ZError for a missing or bad file
            raise ConfigError(f"zenoh configuration {base_file}: {err}") from err
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
    conf.insert_json5("transport/link/tx/lease", json.dumps(lease_ms))
    if mode == "client":
        conf.insert_json5("connect/timeout_ms", json.dumps(round(connect_timeout_s * 1000)))
    return conf


def add_client_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--connect`` and ``--zenoh-config`` (the options of every client node).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        A subcommand's parser.
    """
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447",
                        help="gateway endpoint (default tcp/127.0.0.1:7447; tls/... if secured)")
    parser.add_argument("--zenoh-config", metavar="JSON5",
                        help="zenoh client configuration (certificates, user/password)")
    parser.add_argument("--connect-timeout-s", type=POSITIVE, default=10.0,
                        help="how long to keep trying to reach the gateway [s]")


def open_session(conf: zenoh.Config, *, what: str = "client") -> zenoh.Session:
    """``zenoh.open(conf)`` with zenoh's errors translated (``docs/errors.md``).

    A client that reaches no router names the endpoints and how to start a gateway; an
    endpoint that cannot be listened on (in use, malformed) says so. Use the result with
    ``with`` as the session itself.

    Parameters
    ----------
    conf : zenoh.Config
        The session's configuration.
    what : str
        Who opens it, for the error message (``client``, ``gateway``...).

    Returns
    -------
    zenoh.Session
        The open session (close it with ``with``).
    """
    try:
        return zenoh.open(conf)
    except zenoh.ZError as err:
        raise _translated(conf, str(err), what) from err


def _endpoints(conf: zenoh.Config, section: str) -> str:
    try:
        got = json.loads(conf.get_json(f"{section}/endpoints"))
    except Exception:  # a config without the section
        return "?"
    if isinstance(got, dict):  # per-mode endpoints
        got = [e for v in got.values() for e in (v or [])]
    return ", ".join(str(e) for e in got) or "none"


def _translated(conf: zenoh.Config, text: str, what: str) -> LinkError:
    first = re.sub(r" at /\S+\.rs:\d+\.?", "", text.strip().splitlines()[0] if text.strip()
                   else "unknown zenoh error")
    if "Unable to connect" in text or "Timeout" in text:
        return LinkTimeout(
            f"{what}: no zenoh router or gateway answers at {_endpoints(conf, 'connect')}: "
            "start the gateway first (python -m gateway run --config examples/gateway.toml) "
            "or give the right --connect ENDPOINT")
    if "listener" in text or "bound to" in text or "in use" in text:
        return LinkConfigError(
            f"{what}: cannot listen on {_endpoints(conf, 'listen')} (port in use or a bad "
            f"endpoint): {first}")
    if any(w in text.lower() for w in ("endpoint", "locator", "invalid socket address")):
        return LinkConfigError(f"{what}: bad zenoh endpoint: {first}")
    return LinkError(f"{what}: zenoh could not open a session: {first}")


def client_config(args: argparse.Namespace) -> zenoh.Config:
    """Return the client configuration of :func:`add_client_arguments`' options.

    Parameters
    ----------
    args : argparse.Namespace
        Options of :func:`add_client_arguments`.

    Returns
    -------
    zenoh.Config
        A client configuration.
    """
    return zenoh_config(mode="client", connect=[args.connect], base_file=args.zenoh_config,
                        connect_timeout_s=getattr(args, "connect_timeout_s", 10.0))


class Node:
    """A named node of one session on an open zenoh session."""

    def __init__(self, session: zenoh.Session, session_id: str, name: str, *,
                 heartbeat_period_s: float = 0.25) -> None:
        self.session = session
        self.session_id = session_id
        self.name = name
        self.epoch = new_epoch()
        self._t0 = time.monotonic()
        self._seq: dict[str, int] = {}
        self._lock = threading.Lock()
        self._pubs: dict[str, Any] = {}
        self._token = session.liveliness().declare_token(keys.alive(session_id, name))
        self._instance = session.liveliness().declare_token(
            keys.instance(session_id, name, self.epoch))
        self._stop = threading.Event()
        self._period = heartbeat_period_s
        self._beat = threading.Thread(target=self._beat_loop, name=f"hb:{name}", daemon=True)
        self._beat.start()

    def _publisher(self, key: str) -> Any:
        with self._lock:
            pub = self._pubs.get(key)
            if pub is None:
                # reliable and blocking: nothing is dropped under load (contracts.md, replay),
                # and a command (a stop) is never dropped either; commands and the gateway's
                # answers go ahead of data and unbatched (a stop and its `state` must not wait
                # behind a signal chunk)
                urgent = keys.is_urgent(key)
                pub = self._pubs[key] = self.session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE,
                    priority=zenoh.Priority.INTERACTIVE_HIGH if urgent else zenoh.Priority.DATA,
                    express=urgent)
            return pub

    def wait_matching(self, key: str, timeout_s: float = 10.0) -> bool:
        """Wait until a subscriber matches ``key``: puts before that can be lost (domain.md).

        Parameters
        ----------
        key : str
            The key expression this node puts on.
        timeout_s : float
            How long to wait [s].

        Returns
        -------
        bool
            True when a subscriber matched, False on the timeout.
        """
        pub = self._publisher(key)
        deadline = time.monotonic() + timeout_s
        while not pub.matching_status.matching:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def put(self, key: str, msg_type: type[Message], **fields: Any) -> Message:
        """Build the next message on ``key`` (numbered) and put it.

        Parameters
        ----------
        key : str
            The key expression to put on.
        msg_type : type
            The message class.
        **fields
            The message's own fields (``node``, ``epoch`` and ``seq`` are filled in).

        Returns
        -------
        Message
            The message that was put.
        """
        pub = self._publisher(key)
        with self._lock:
            seq = self._seq.get(key, 0) + 1
            self._seq[key] = seq
        msg = msg_type(self.name, self.epoch, seq, **fields)
        pub.put(msg.to_bytes())
        return msg

    def _beat_loop(self) -> None:
        key = keys.hb(self.session_id, self.name)
        due = time.monotonic()
        while not self._stop.is_set():
            self.put(key, Heartbeat, t_s=round(time.monotonic() - self._t0, 6))
            due += self._period  # absolute due times: no drift
            self._stop.wait(max(0.0, due - time.monotonic()))

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until the router has taken every message put so far; False on a timeout.

        zenoh has no flush, and closing a session drops what still waits in its transmit
        queue (a replay at max speed lost its last 58 chunks to a slow subscriber). A query
        on :func:`gateway.keys.barrier` (served by nobody) goes out behind the puts, at their
        priority and with their congestion control; the router answers it, empty, once it has
        taken everything queued before it. Without a router it returns at once.

        Parameters
        ----------
        timeout_s : float
            How long to wait for the router [s].

        Returns
        -------
        bool
            True when the router took everything, False on the timeout.
        """
        t0 = time.monotonic()
        replies = self.session.get(keys.barrier(self.session_id, self.name), timeout=timeout_s,
                                   congestion_control=zenoh.CongestionControl.BLOCK,
                                   priority=zenoh.Priority.DATA)
        for _ in replies:
            pass
        done = time.monotonic() - t0 < timeout_s
        if not done:
            log.warning("node %r: the router did not confirm delivery within %.1f s",
                        self.name, timeout_s)
        return done

    def close(self) -> None:
        """Stop the heartbeat, flush, undeclare the token and publishers (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._beat.join(timeout=2.0)
        self.flush()
        for pub in self._pubs.values():
            pub.undeclare()
        self._instance.undeclare()
        self._token.undeclare()

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def announce_calibration(kind: str, usable: bool, quality: dict[str, Any],
                         summary: str) -> None:
    """Log a node's calibration at start: INFO when usable, WARNING (with the verdict) if not.

    Parameters
    ----------
    kind : str
        ``bci`` or ``eog``.
    usable : bool
        The calibration's verdict.
    quality : dict
        Its quality report (``verdict`` is shown).
    summary : str
        One line on what was calibrated.
    """
    log = logging.getLogger(f"{kind}.run")
    if usable:
        log.info("%s calibration: %s; usable", kind, summary)
    else:
        log.warning("%s calibration is NOT usable (%s): %s", kind, summary,
                    quality.get("verdict", "no verdict recorded"))


def serve(session_id: str, name: str, conf: zenoh.Config, attach: Callable[[Node], Any]) -> int:
    """Run a node until SIGTERM/SIGINT: open a client session, ``attach`` the work, clean up.

    ``attach(node)`` returns an object with ``close()`` (e.g. a subscriber-owning node).

    Parameters
    ----------
    session_id : str
        The session id.
    name : str
        The node's name.
    conf : zenoh.Config
        A client configuration.
    attach : callable
        Builds the node's work on the open :class:`Node`.

    Returns
    -------
    int
        The exit status (0 after a clean stop).
    """
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with open_session(conf, what=name) as session, Node(session, session_id, name) as node:
        work = attach(node)
        log.info("node %r on session %r", name, session_id)
        try:
            while not done.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass
        work.close()
    return 0
