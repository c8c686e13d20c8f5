"""``python -m gateway router``: a plain zenoh router for a clinic or a floor (issue 22).

It holds no session and no safety loop: it only routes, so that the rooms' gateways (each a
router for its own bedside nodes, connected to this one) and the therapists' views meet on one
network. Any zenoh router (``zenohd``) does the same job; this one needs nothing but fesgate.
Losing it changes nothing at a bedside except the remote view (``docs/operations.md``).
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from pathlib import Path
from typing import Any

from gateway.node import open_session, zenoh_config
from gateway.service.config import SecurityConfig
from gateway.service.runtime import apply_security
from safety.errors import ConfigError

__all__ = ["add_parser"]

log = logging.getLogger(__name__)


def add_parser(sub: Any) -> None:
    """Register ``router``."""
    p = sub.add_parser("router", help="a zenoh router for a clinic or a floor (no session)")
    p.add_argument("--listen", action="append", required=True, metavar="ENDPOINT",
                   help="endpoint to listen on (repeat), e.g. tcp/0.0.0.0:7447")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to mesh with (repeat)")
    p.add_argument("--zenoh-config", metavar="JSON5",
                   help="zenoh configuration file to start from")
    p.add_argument("--tls-root-ca", type=Path, help="CA certificate (mutual TLS on tls/...)")
    p.add_argument("--tls-cert", type=Path, help="this router's certificate")
    p.add_argument("--tls-key", type=Path, help="this router's private key")
    p.add_argument("--access-control", type=Path, metavar="JSON5",
                   help="access-control policy (e.g. examples/clinic/clinic-acl.json5)")
    p.set_defaults(func=_main, long_running=True)


def _main(args: argparse.Namespace) -> int:
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    conf = zenoh_config(mode="router", listen=args.listen, connect=args.connect,
                        base_file=args.zenoh_config)
    tls = (args.tls_root_ca, args.tls_cert, args.tls_key)
    if any(tls) and not all(tls):
        raise ConfigError("TLS needs --tls-root-ca, --tls-cert and --tls-key together")
    for path in (*tls, args.access_control):
        if path is not None and not path.is_file():
            raise ConfigError(f"{path}: no such file")
    apply_security(conf, SecurityConfig(args.tls_root_ca, args.tls_cert, args.tls_key,
                                        mtls=args.tls_root_ca is not None,
                                        access_control=args.access_control))
    with open_session(conf, what="router"):
        log.warning("router on %s%s", ", ".join(args.listen),
                    f", meshed with {', '.join(args.connect)}" if args.connect else "")
        try:
            while not done.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
    return 0
