"""``python -m gateway monitor --session S | --all``: a live terminal view for the clinician.

Redraws, a few times a second: the phase and why, the mode, the cadence, every channel's
output as a bar against its cap, the last commands and the link's health (from ``status``).
``--all`` is the clinic view (issue 22): one line per session reachable on the network (every
``fes/*/alive/gateway``), with its phase, cadence, total output and alarm (estop, pause, a
gateway gone). ``--once`` prints one frame after ``--after-s`` and exits (for scripts and
tests).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
import time
from collections import deque
from typing import Any

import zenoh

from gateway import keys
from gateway.node import add_client_arguments, client_config, open_session
from gateway.tools.console import query_status, status_lines
from safety.cli import NON_NEGATIVE, POSITIVE
from safety.errors import ConfigError, LinkError

__all__ = ["ClinicMonitor", "Monitor", "add_parser"]

RPM = 60.0 / 6.283185307179586
STATUS_PERIOD_S = 1.0
"""How often the view asks the gateway's status (last refusal, what a start needs) [s]."""


def _payload(sample: zenoh.Sample) -> dict[str, Any] | None:
    """Return a sample's JSON object; None for anything else (a view never raises)."""
    try:
        m = json.loads(bytes(sample.payload.to_bytes()))
    except ValueError:
        return None
    return m if isinstance(m, dict) else None


class Monitor:
    """What the view shows, updated from zenoh callbacks."""

    def __init__(self, session_id: str) -> None:
        self.sid = session_id
        self.state: dict[str, Any] = {}
        self.cadence_rpm: float | None = None
        self.stim: list[dict[str, Any]] = []
        self.commands: deque[str] = deque(maxlen=6)
        self.status: dict[str, Any] = {}
        self._lock = threading.Lock()

    def declare(self, z: zenoh.Session) -> list[Any]:
        """Subscribe; return the subscribers.

        Parameters
        ----------
        z : zenoh.Session
            The view's session.

        Returns
        -------
        list
            The subscribers (undeclare them when done).
        """
        def on(kind: str) -> Any:
            def cb(sample: zenoh.Sample) -> None:
                m = _payload(sample)
                if m is not None:
                    with self._lock:
                        self._take(kind, m)
            return cb

        return [z.declare_subscriber(keys.state(self.sid), on("state")),
                z.declare_subscriber(keys.plant_state(self.sid), on("plant")),
                z.declare_subscriber(keys.stim(self.sid), on("stim")),
                z.declare_subscriber(keys.commands(self.sid), on("cmd"))]

    def _take(self, kind: str, m: dict[str, Any]) -> None:
        if kind == "state":
            self.state = m
        elif kind == "plant":
            self.cadence_rpm = -float(m["cadence_rad_s"]) * RPM
        elif kind == "stim":
            self.stim = list(m.get("channels", []))
        else:
            what = (m.get("action") or (f"{m.get('direction')}:{m.get('size')}"
                                        if "direction" in m else m.get("kind")))
            self.commands.appendleft(f"{time.strftime('%H:%M:%S')} {m.get('node')}: {what}")

    def frame(self, width: int = 60) -> str:
        """Return the view as text.

        Parameters
        ----------
        width : int
            Line width for the phase's reason [characters].

        Returns
        -------
        str
            The view.
        """
        with self._lock:
            st, mode = self.state, self.state.get("mode", {})
            cad = "-" if self.cadence_rpm is None else f"{self.cadence_rpm:5.1f} rpm"
            caps = self.status.get("limits", {}).get("channel_cap_mA", [100.0] * 8)
            out = {c["ch"]: c for c in self.stim}
            lines = [f"fesgate session {self.sid}",
                     f"phase   {st.get('phase', '?'):<8} {st.get('reason', '')}"[:width + 20],
                     f"mode    {mode.get('controller', '-')}, target "
                     f"{mode.get('cadence_target_rpm', '-')} rpm, intensity "
                     f"{mode.get('intensity', '-')}",
                     f"cadence {cad}", "output"]
            for ch in range(1, 9):
                c = out.get(ch)
                a = float(c["amplitude_mA"]) if c else 0.0
                n = round(30 * a / max(float(caps[ch - 1]), 1.0))
                lines.append(f"  ch{ch} {'#' * n:<30} {a:5.1f} mA")
            link = self.status.get("link", {})
            lines.append(f"link    {link.get('link', '-')} fault={link.get('fault')}")
            if self.status:
                lines += [f"        {x}" for x in status_lines(self.status)[1:]]
            lines.append("last commands")
            lines += [f"  {c}" for c in self.commands] or ["  -"]
            return "\n".join(lines)


class ClinicMonitor:
    """Every session on the network, one line each, updated from zenoh callbacks."""

    def __init__(self) -> None:
        self.rows: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()

    def declare(self, z: zenoh.Session) -> list[Any]:
        """Subscribe to every session's gateway, state, crank and output; return them.

        Parameters
        ----------
        z : zenoh.Session
            The view's session.

        Returns
        -------
        list
            The subscribers (undeclare them when done).
        """
        def on(kind: str) -> Any:
            def cb(sample: zenoh.Sample) -> None:
                m = _payload(sample)
                with contextlib.suppress(ConfigError):  # a key outside fes/<session>/
                    sid = keys.session_of(str(sample.key_expr))
                    if m is not None:
                        with self._lock:
                            self._take(sid, kind, m)
            return cb

        def alive(sample: zenoh.Sample) -> None:
            sid = keys.session_of(str(sample.key_expr))
            with self._lock:
                row = self.rows.setdefault(sid, {})
                row["gateway"] = sample.kind == zenoh.SampleKind.PUT

        return [z.liveliness().declare_subscriber(keys.every_session("alive/gateway"), alive,
                                                  history=True),
                z.declare_subscriber(keys.every_session("state"), on("state")),
                z.declare_subscriber(keys.every_session("plant/state"), on("plant")),
                z.declare_subscriber(keys.every_session("stim"), on("stim"))]

    def refresh(self, z: zenoh.Session, timeout_s: float = 0.5) -> None:
        """Ask the status of each session whose phase no ``state`` told yet.

        ``state`` is put on changes only: a session that has been idle or running since
        before the view started says its phase in its status.

        Parameters
        ----------
        z : zenoh.Session
            The view's session.
        timeout_s : float
            Longest wait for each status [s].
        """
        with self._lock:
            unknown = [sid for sid, r in self.rows.items()
                       if r.get("phase") is None and r.get("gateway", True)]
        for sid in unknown:
            with contextlib.suppress(LinkError, ValueError, zenoh.ZError):
                st = query_status(z, sid, timeout_s)
                with self._lock:
                    row = self.rows.setdefault(sid, {"gateway": True})
                    if row.get("phase") is None:
                        row["phase"], row["reason"] = st.get("phase"), st.get("reason", "")

    def _take(self, sid: str, kind: str, m: dict[str, Any]) -> None:
        row = self.rows.setdefault(sid, {"gateway": True})
        if kind == "state":
            row["phase"], row["reason"] = m.get("phase"), m.get("reason", "")
        elif kind == "plant":
            row["cadence_rpm"] = -float(m.get("cadence_rad_s", 0.0)) * RPM
        else:
            row["output_mA"] = sum(float(c.get("amplitude_mA", 0.0))
                                   for c in m.get("channels", []))

    def table(self) -> list[dict[str, Any]]:
        """Return one row per session, sorted by id (the web page's ``/clinic``).

        Returns
        -------
        list of dict
            ``session``, ``phase`` (None: not known yet), ``cadence_rpm``, ``output_mA``
            (total of the channels) and ``alarm`` ('' when none).
        """
        with self._lock:
            rows = {k: dict(v) for k, v in sorted(self.rows.items())}
        return [{"session": sid, "phase": r.get("phase"), "cadence_rpm": r.get("cadence_rpm"),
                 "output_mA": r.get("output_mA"), "alarm": _alarm(r)}
                for sid, r in rows.items()]

    def frame(self) -> str:
        """Return the view as text: a header and one line per session."""
        rows = self.table()
        lines = [f"fesgate clinic: {len(rows)} session(s)",
                 f"{'session':<14} {'phase':<8} {'cadence':>9} {'output':>9}  alarm"]
        for r in rows:
            cad = "-" if r["cadence_rpm"] is None else f"{r['cadence_rpm']:5.1f} rpm"
            out = "-" if r["output_mA"] is None else f"{r['output_mA']:5.1f} mA"
            lines.append(f"{r['session']:<14} {r['phase'] or '?':<8} {cad:>9} {out:>9}  "
                         f"{r['alarm']}")
        return "\n".join(lines)


def _alarm(row: dict[str, Any]) -> str:
    if not row.get("gateway", True):
        return "GATEWAY GONE (the bedside keeps its own safety loop)"
    if row.get("phase") in ("estop", "paused"):
        return f"{str(row['phase']).upper()}: {row.get('reason', '')}"[:80]
    return ""


def add_parser(sub: Any) -> None:
    """Register ``monitor``."""
    p = sub.add_parser("monitor", help="live terminal view of a session (clinician)")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--session", help="session id")
    which.add_argument("--all", action="store_true",
                       help="every session on the network, one line each (the clinic view)")
    p.add_argument("--period-s", type=POSITIVE, default=0.5, help="redraw period [s]")
    p.add_argument("--once", action="store_true", help="print one frame and exit")
    p.add_argument("--after-s", type=NON_NEGATIVE, default=1.0, help="with --once: wait this long")
    add_client_arguments(p)
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    if args.all:
        return _clinic(args)
    mon = Monitor(args.session)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with open_session(client_config(args), what="monitor") as z:
        subs = mon.declare(z)
        try:
            mon.status = query_status(z, args.session, 2.0)
            mon.state = {k: mon.status[k] for k in ("phase", "mode", "reason")}
        except Exception as err:  # no gateway yet: the view says so and keeps waiting
            mon.state = {"phase": "?", "reason": f"no status: {err}"}
        try:
            if args.once:
                done.wait(args.after_s)
                sys.stdout.write(mon.frame() + "\n")
            else:
                last = time.monotonic()
                while not done.wait(args.period_s):
                    if time.monotonic() - last >= STATUS_PERIOD_S:  # refusals, blockers
                        last = time.monotonic()
                        with contextlib.suppress(LinkError, ValueError, zenoh.ZError):
                            mon.status = query_status(z, args.session, 0.5)
                    sys.stdout.write("\x1b[H\x1b[2J" + mon.frame() + "\n")
                    sys.stdout.flush()
        except KeyboardInterrupt:
            pass
        for s in subs:
            s.undeclare()
    return 0


def _clinic(args: argparse.Namespace) -> int:
    mon = ClinicMonitor()
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with open_session(client_config(args), what="monitor") as z:
        subs = mon.declare(z)
        try:
            if args.once:
                done.wait(args.after_s)
                mon.refresh(z)
                sys.stdout.write(mon.frame() + "\n")
            else:
                while not done.wait(args.period_s):
                    mon.refresh(z)
                    sys.stdout.write("\x1b[H\x1b[2J" + mon.frame() + "\n")
                    sys.stdout.flush()
        except KeyboardInterrupt:
            pass
        for s in subs:
            s.undeclare()
    return 0
