"""``python -m gateway console``: the clinician's arm / disarm / estop / reset.

Publishes ``cmd/clinician`` as the node ``console`` (or ``--node``), then waits for the
resulting ``state``. A refused action (e.g. ``arm`` while running) changes no state: the
console then asks ``status`` and reports why, exiting 1.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from typing import Any

import zenoh

from gateway import keys
from gateway.messages import ClinicianCommand, StateMsg
from gateway.node import Node, add_client_arguments, client_config
from safety.cli import print_json
from safety.errors import LinkTimeout, PhaseError

__all__ = ["add_parser", "console", "query_status"]

EXPECTED = {"arm": "armed", "disarm": "idle", "estop": "estop", "reset": "idle"}


def add_parser(sub: Any) -> None:
    """Register the ``console`` subcommand."""
    p = sub.add_parser("console", help="clinician: arm, disarm, estop or reset a session")
    p.add_argument("action", choices=sorted(EXPECTED))
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--user", default="clinician", help="who acts (journaled)")
    add_client_arguments(p)
    p.add_argument("--node", default="console", help="node name of this console")
    p.add_argument("--timeout-s", type=float, default=5.0, help="wait for the state [s]")
    p.add_argument("--json", action="store_true", help="print the resulting state as JSON")
    p.set_defaults(func=_main)


def query_status(z: zenoh.Session, session_id: str, timeout_s: float = 2.0) -> dict[str, Any]:
    """Ask the gateway's ``status`` queryable; raise :class:`LinkTimeout` without an answer."""
    for reply in z.get(keys.status(session_id), timeout=timeout_s):
        if reply.ok is not None:
            obj: dict[str, Any] = json.loads(bytes(reply.ok.payload.to_bytes()))
            return obj
    raise LinkTimeout(f"no gateway answered the status query of session {session_id!r}")


def console(z: zenoh.Session, session_id: str, action: str, user: str = "clinician", *,
            node_name: str = "console", timeout_s: float = 5.0) -> dict[str, Any]:
    """Send one clinician action and return the resulting state (raise if it was refused)."""
    got: list[StateMsg] = []
    cond = threading.Condition()

    def on_state(sample: zenoh.Sample) -> None:
        try:
            msg = StateMsg.from_bytes(bytes(sample.payload.to_bytes()))
        except ValueError:
            return
        with cond:
            got.append(msg)
            cond.notify_all()

    sub = z.declare_subscriber(keys.state(session_id), on_state)
    try:
        with Node(z, session_id, node_name) as node:
            key = keys.cmd_clinician(session_id)
            if not node.wait_matching(key, timeout_s):
                raise LinkTimeout(f"no gateway subscribes to {key} (is it running?)")
            node.put(key, ClinicianCommand, action=action, user=user)
            deadline = time.monotonic() + min(timeout_s, 1.0)
            with cond:
                while not any(m.phase == EXPECTED[action] for m in got):
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    cond.wait(left)
                done = [m for m in got if m.phase == EXPECTED[action]]
            if done:
                m = done[-1]
                return {"t_s": m.t_s, "phase": m.phase, "mode": m.mode, "reason": m.reason}
            st = query_status(z, session_id, timeout_s)
            why = (st.get("last_refusal") or {}).get("reason", "no change")
            if st.get("phase") == EXPECTED[action]:
                return {k: st[k] for k in ("t_s", "phase", "mode", "reason")}
            raise PhaseError(f"{action} refused: phase stays {st.get('phase')} ({why})")
    finally:
        sub.undeclare()


def _main(args: argparse.Namespace) -> int:
    with zenoh.open(client_config(args)) as z:
        state = console(z, args.session, args.action, args.user, node_name=args.node,
                        timeout_s=args.timeout_s)
    if args.json:
        print_json(state)
    else:
        print(f"{args.session}: {state['phase']} ({state['reason']})")
    return 0
