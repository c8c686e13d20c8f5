"""``python -m gateway console``: the clinician's arm / disarm / estop / reset.

Publishes ``cmd/clinician`` as the node ``console`` (or ``--node``), then waits for the
gateway's ``ack/<node>`` that names this very message (its epoch and seq) and reports its
fate: ``applied`` (exit 0, with the resulting phase), ``refused`` by the session or
``rejected`` by the intake (exit 1, with the gateway's reason for *this* message, not the
session's last refusal). A gateway that sends no acks (an older one) is asked ``status``.
"""

from __future__ import annotations

import argparse
import json
import threading
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from gateway import keys
from gateway.messages import Ack, ClinicianCommand, Message, StateMsg
from gateway.node import Node, add_client_arguments, client_config, open_session
from safety.cli import POSITIVE, print_json
from safety.errors import LinkTimeout, PhaseError

__all__ = ["add_parser", "console", "query_status"]

M = TypeVar("M", bound=Message)
EXPECTED = {"arm": "armed", "disarm": "idle", "estop": "estop", "reset": "idle"}


def add_status_parser(sub: Any) -> None:
    """Register ``status``: the status query, the last refusal and what a start needs.

    Parameters
    ----------
    sub : argparse subparsers
        Where ``status`` is added.
    """
    p = sub.add_parser("status", help="a session's status: phase, last refusal, what a start "
                                      "needs")
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--timeout-s", type=POSITIVE, default=2.0, help="wait for the answer [s]")
    p.add_argument("--json", action="store_true", help="the whole status answer as JSON")
    add_client_arguments(p)
    p.set_defaults(func=_status_main)


def _status_main(args: argparse.Namespace) -> int:
    with open_session(client_config(args), what="status") as z:
        st = query_status(z, args.session, args.timeout_s)
    if args.json:
        print_json(st | {"start_blockers": start_blockers(st)})
    else:
        print("\n".join(f"{args.session}: {line}" for line in status_lines(st)))
    return 0


def add_parser(sub: Any) -> None:
    """Register the ``console`` subcommand."""
    p = sub.add_parser("console", help="clinician: arm, disarm, estop or reset a session")
    p.add_argument("action", choices=sorted(EXPECTED))
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--user", default="clinician", help="who acts (journaled)")
    add_client_arguments(p)
    p.add_argument("--node", default="console", help="node name of this console")
    p.add_argument("--timeout-s", type=POSITIVE, default=5.0, help="wait for the state [s]")
    p.add_argument("--json", action="store_true", help="print the resulting state as JSON")
    p.set_defaults(func=_main)


def query_status(z: zenoh.Session, session_id: str, timeout_s: float = 2.0) -> dict[str, Any]:
    """Ask the gateway's ``status`` queryable; raise :class:`LinkTimeout` without an answer.

    Parameters
    ----------
    z : zenoh.Session
        An open session reaching the gateway.
    session_id : str
        The session's id.
    timeout_s : float
        Longest wait for an answer [s].

    Returns
    -------
    dict
        The ``status`` answer (``contracts.md``).
    """
    for reply in z.get(keys.status(session_id), timeout=timeout_s):
        if reply.ok is not None:
            obj: dict[str, Any] = json.loads(bytes(reply.ok.payload.to_bytes()))
            return obj
    raise LinkTimeout(f"no gateway answered the status query of session {session_id!r}")


def start_blockers(status: dict[str, Any]) -> list[str]:
    """Return what keeps a session from starting, in words, from its ``status`` answer.

    Empty when a start would be accepted as far as the gateway's preconditions go (the
    patient's switch, or the start policy, still has to ask for it).

    Parameters
    ----------
    status : dict
        A ``status`` answer.

    Returns
    -------
    list of str
        What keeps the session from starting now (empty: nothing).
    """
    out: list[str] = []
    phase = status.get("phase")
    if phase == "estop":
        out.append("estop is latched: find the cause, then console reset")
    elif phase == "idle":
        out.append("not armed: console arm")
    missing = sorted(set(status.get("required_nodes", [])) - set(status.get("alive_nodes", [])))
    if missing:
        out.append(f"node(s) not alive: {', '.join(missing)} (start bci run / eog run)")
    ages = status.get("supervisor", {}).get("watchdog_age_s", {})
    stale = float(status.get("limits", {}).get("crank_stale_s", 0.2))
    crank = ages.get("crank")
    if crank is None:
        out.append("no crank state yet: start plant_sim serve or the ergometer")
    elif crank > stale:
        out.append(f"crank state stale ({crank:.1f} s old, limit {stale:g} s): check the "
                   "ergometer")
    link = status.get("link", {})
    if link.get("fault"):
        out.append(f"stimulator link fault: {link['fault']}")
    return out


def status_lines(status: dict[str, Any]) -> list[str]:
    """Phase, the last refusal and the start blockers, for a person.

    Parameters
    ----------
    status : dict
        A ``status`` answer.

    Returns
    -------
    list of str
        Lines for a person to read.
    """
    lines = [f"phase {status.get('phase')} ({status.get('reason')})"]
    refusal = status.get("last_refusal")
    if refusal:
        lines.append(f"last refusal: {refusal.get('what')}: {refusal.get('reason')}")
    blockers = start_blockers(status)
    lines += ([f"a start needs: {b}" for b in blockers] if blockers else
              ["ready to start (the patient's switch or the start policy asks for it)"])
    return lines


def console(z: zenoh.Session, session_id: str, action: str, user: str = "clinician", *,
            node_name: str = "console", timeout_s: float = 5.0) -> dict[str, Any]:
    """Send one clinician action and return its fate and the resulting state.

    Parameters
    ----------
    z : zenoh.Session
        An open session reaching the gateway.
    session_id : str
        The session's id.
    action : str
        ``arm``, ``disarm``, ``estop`` or ``reset``.
    user : str
        Who asks (journaled with the command).
    node_name : str
        The console node's name (``allowed_nodes`` may name it).
    timeout_s : float
        Longest wait for the fate and the state [s].

    Returns
    -------
    dict
        ``phase``, ``reason`` and the fate of the message.

    Raises
    ------
    PhaseError
        If the gateway refused or rejected this message (its reason in the text).
    LinkTimeout
        If no gateway subscribes, or none answered.
    """
    acks: list[Ack] = []
    states: list[StateMsg] = []
    cond = threading.Condition()

    def collect(cls: type[M], into: list[M]) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = cls.from_bytes(bytes(sample.payload.to_bytes()))
            except ValueError:
                return
            with cond:
                into.append(msg)
                cond.notify_all()
        return on_sample

    with Node(z, session_id, node_name) as node:
        subs = [z.declare_subscriber(keys.ack(session_id, node_name), collect(Ack, acks)),
                z.declare_subscriber(keys.state(session_id), collect(StateMsg, states))]
        try:
            key = keys.cmd_clinician(session_id)
            if not node.wait_matching(key, timeout_s):
                raise LinkTimeout(f"no gateway subscribes to {key} (is it running?)")
            sent = node.put(key, ClinicianCommand, action=action, user=user)

            def mine() -> Ack | None:
                return next((a for a in acks if a.of_epoch == sent.epoch
                             and a.of_seq == sent.seq), None)

            with cond:
                cond.wait_for(lambda: mine() is not None, timeout=timeout_s)
                ack = mine()
            if ack is None:
                return _from_status(z, session_id, action, timeout_s)
            if ack.fate != "applied":
                raise PhaseError(f"{action} {ack.fate} by the gateway: {ack.reason} "
                                 f"(phase {ack.phase})")
            with cond:  # the state put after the journal record, if the phase changed
                cond.wait_for(lambda: any(m.phase == ack.phase for m in states),
                              timeout=min(timeout_s, 1.0))
                done = [m for m in states if m.phase == ack.phase]
            if done:
                m = done[-1]
                return {"t_s": m.t_s, "phase": m.phase, "mode": m.mode, "reason": m.reason,
                        "fate": ack.fate}
            st = query_status(z, session_id, timeout_s)
            return {**{k: st[k] for k in ("t_s", "phase", "mode", "reason")},
                    "fate": ack.fate}
        finally:
            for sub in subs:
                sub.undeclare()


def _from_status(z: zenoh.Session, session_id: str, action: str,
                 timeout_s: float) -> dict[str, Any]:
    """No ack (a gateway without them): judge by the phase the status query reports."""
    st = query_status(z, session_id, timeout_s)
    if st.get("phase") == EXPECTED[action]:
        return {**{k: st[k] for k in ("t_s", "phase", "mode", "reason")}, "fate": "unknown"}
    raise PhaseError(f"{action}: no answer from the gateway for this message; phase is "
                     f"{st.get('phase')}")


def _main(args: argparse.Namespace) -> int:
    with open_session(client_config(args), what="console") as z:
        state = console(z, args.session, args.action, args.user, node_name=args.node,
                        timeout_s=args.timeout_s)
    if args.json:
        print_json(state)
    else:
        print(f"{args.session}: {args.action} {state['fate']}: {state['phase']} "
              f"({state['reason']})")
    return 0
