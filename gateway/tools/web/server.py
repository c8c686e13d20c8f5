"""``python -m gateway web``: the live page for the patient and the therapist.

A small bridge: zenoh callbacks update a snapshot (phase, mode, the brain switch's bar, the
last switch and gaze command, the current cue, what is stimulated) and push it to every open
page through server-sent events; the page (``page.html``, no external resources) shows the
band power as a bar against the threshold with the dwell progress and the refractory time, the
gaze menu with the last selection, the cue, and the session phase. It needs no keyboard and
reconnects by itself. Served on 127.0.0.1 only. A slow page never slows zenoh: each page has a
bounded queue and drops its oldest updates.

``--all`` serves the clinic's page instead (``clinic.html``, issue 22): every session reachable
on the network (``fes/*/alive/gateway``), one row each with its phase, cadence, total output and
alarm, from :class:`~gateway.tools.monitor.ClinicMonitor` (``/clinic`` as JSON).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import queue
import signal
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import zenoh

from gateway import keys
from gateway.node import add_client_arguments, client_config, open_session
from gateway.service.config import load_config
from gateway.tools.console import query_status, status_lines
from gateway.tools.monitor import ClinicMonitor
from safety.cli import TCP_PORT
from safety.errors import LinkError

__all__ = ["FeedbackHub", "add_parser", "serve_page"]

log = logging.getLogger(__name__)
PAGE = Path(__file__).with_name("page.html")
CLINIC_PAGE = Path(__file__).with_name("clinic.html")
STIM_PERIOD_S = 0.1


class FeedbackHub:
    """The latest of everything a page shows, and the open pages' queues."""

    def __init__(self, session_id: str, menu: dict[str, str] | None = None, *,
                 clinic: ClinicMonitor | None = None) -> None:
        self.session_id = session_id
        self.menu = dict(menu or {})
        self.clinic = clinic
        self.snapshot: dict[str, Any] = {}
        self._clients: list[queue.Queue[str]] = []
        self._lock = threading.Lock()
        self._last_stim = 0.0

    def update(self, part: str, value: dict[str, Any]) -> None:
        """Set one part of the snapshot and push it to every page (never blocks).

        Parameters
        ----------
        part : str
            ``state``, ``stim``, ``feedback``, ...
        value : dict
            Its new value.
        """
        if part == "stim":
            now = time.monotonic()
            if now - self._last_stim < STIM_PERIOD_S and value.get("channels"):
                return
            self._last_stim = now
        with self._lock:
            self.snapshot[part] = value
            data = json.dumps({part: value})
            for q in self._clients:
                if q.full():
                    q.get_nowait()
                q.put_nowait(data)

    def subscribe(self) -> queue.Queue[str]:
        """Return a new page's queue."""
        q: queue.Queue[str] = queue.Queue(maxsize=256)
        with self._lock:
            self._clients.append(q)
        return q

    def unsubscribe(self, q: queue.Queue[str]) -> None:
        """Forget a closed page.

        Parameters
        ----------
        q : queue.Queue
            The page's queue.
        """
        with self._lock:
            if q in self._clients:
                self._clients.remove(q)

    def page(self) -> bytes:
        """Return the HTML page with the current snapshot in it."""
        with self._lock:
            snap = json.dumps(self.snapshot)
        html = (PAGE.read_text(encoding="utf-8").replace("__SESSION__", self.session_id)
                .replace("__MENU__", json.dumps(self.menu)).replace("__SNAPSHOT__", snap))
        return html.encode("utf-8")

    def declare(self, z: zenoh.Session) -> list[Any]:
        """Subscribe to what the page shows; return the subscribers (undeclare them).

        Parameters
        ----------
        z : zenoh.Session
            The page server's session.

        Returns
        -------
        list
            The subscribers.
        """
        sid = self.session_id
        parts = {keys.state(sid): "state", keys.feedback_bci(sid): "bci",
                 keys.cmd_bci(sid): "switch", keys.cmd_eog(sid): "gaze", keys.cue(sid): "cue",
                 keys.stim(sid): "stim", keys.controller(sid): "controller"}

        def make(part: str) -> Any:
            def on(sample: zenoh.Sample) -> None:
                try:
                    self.update(part, json.loads(bytes(sample.payload.to_bytes())))
                except (ValueError, TypeError) as err:
                    log.warning("page: bad %s payload: %s", part, err)
            return on

        return [z.declare_subscriber(k, make(p)) for k, p in parts.items()]


def _handler(hub: FeedbackHub, stop: threading.Event) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, fmt: str, *args: Any) -> None:
            log.debug("page: " + fmt, *args)

        def do_GET(self) -> None:
            clinic = hub.clinic
            if clinic is not None and self.path in ("/", "/clinic.html"):
                self._send(200, "text/html; charset=utf-8", CLINIC_PAGE.read_bytes())
            elif clinic is not None and self.path == "/clinic":
                self._send(200, "application/json", json.dumps(clinic.table()).encode())
            elif self.path in ("/", "/index.html"):
                self._send(200, "text/html; charset=utf-8", hub.page())
            elif self.path == "/snapshot":
                self._send(200, "application/json", json.dumps(hub.snapshot).encode())
            elif self.path == "/events":
                self._events()
            else:
                self._send(404, "text/plain", b"not found")

        def _send(self, code: int, ctype: str, body: bytes) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def _events(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            q = hub.subscribe()
            try:
                self.wfile.write(b"retry: 1000\n\n")
                while not stop.is_set():
                    try:
                        data = q.get(timeout=1.0)
                    except queue.Empty:
                        self.wfile.write(b": keep-alive\n\n")
                    else:
                        self.wfile.write(f"data: {data}\n\n".encode())
                    self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError):
                pass
            finally:
                hub.unsubscribe(q)

    return Handler


def serve_page(hub: FeedbackHub, port: int = 8765) -> tuple[ThreadingHTTPServer, threading.Event]:
    """Start the page server on 127.0.0.1:``port`` in a thread; return it and its stop event.

    Parameters
    ----------
    hub : FeedbackHub
        What the page shows.
    port : int
        TCP port on 127.0.0.1.

    Returns
    -------
    tuple of (ThreadingHTTPServer, threading.Event)
        The server and the event that stops it.
    """
    stop = threading.Event()
    server = ThreadingHTTPServer(("127.0.0.1", port), _handler(hub, stop))
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, name="page", daemon=True).start()
    return server, stop


def add_parser(sub: Any) -> None:
    """Register ``web``."""
    p = sub.add_parser("web", help="the live page (phase, switch bar, gaze menu, cues)")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--session", help="session id")
    which.add_argument("--all", action="store_true",
                       help="the clinic's page: every session on the network, one row each")
    p.add_argument("--port", type=TCP_PORT, default=8765, help="local port (127.0.0.1 only)")
    p.add_argument("--config", help="gateway TOML, for the menu's labels")
    add_client_arguments(p)
    p.set_defaults(func=_main, long_running=True)


def _main(args: argparse.Namespace) -> int:
    if args.all:
        return _clinic(args)
    menu: dict[str, str] = {}
    if args.config:

        cfg = load_config(args.config)
        menu = dict(next((s.menu for s in cfg.sessions if s.session == args.session),
                         cfg.sessions[0].menu))
    hub = FeedbackHub(args.session, menu)

    def status(z: zenoh.Session) -> None:  # the last refusal, what a start needs
        with contextlib.suppress(LinkError, ValueError, zenoh.ZError):  # else keep the last
            st = query_status(z, args.session, 0.5)
            hub.update("status", {"lines": status_lines(st)[1:]})

    return _serve(args, hub, hub.declare, status,
                  f"page of session {args.session!r} on http://127.0.0.1:{args.port}/")


def _clinic(args: argparse.Namespace) -> int:
    clinic = ClinicMonitor()
    return _serve(args, FeedbackHub("", clinic=clinic), clinic.declare, clinic.refresh,
                  f"clinic page on http://127.0.0.1:{args.port}/")


def _serve(args: argparse.Namespace, hub: FeedbackHub,
           declare: Callable[[zenoh.Session], list[Any]],
           tick: Callable[[zenoh.Session], None], banner: str) -> int:
    """Subscribe, serve the page and call ``tick`` once a second until SIGTERM or Ctrl-C."""
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with open_session(client_config(args), what="web") as z:
        subs = declare(z)
        server, stop = serve_page(hub, args.port)
        log.info("%s", banner)
        last = 0.0
        try:
            while not done.wait(0.2):
                if time.monotonic() - last >= 1.0:
                    last = time.monotonic()
                    tick(z)
        except KeyboardInterrupt:
            pass
        stop.set()
        server.shutdown()
        server.server_close()
        for s in subs:
            s.undeclare()
    return 0
