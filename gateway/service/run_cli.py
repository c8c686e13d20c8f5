"""``python -m gateway run``: start the service from a configuration file until a signal."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from typing import Any

from gateway.node import open_session
from gateway.service.config import load_config
from gateway.service.runtime import Gateway, gateway_zenoh_config

__all__ = ["add_parser", "run"]

log = logging.getLogger(__name__)

SWITCH_INTERVAL_S = 0.0005
"""The interpreter's thread switch interval in the gateway process [s] (default 5 ms)."""


def add_parser(sub: Any) -> None:
    """Register the ``run`` subcommand."""
    p = sub.add_parser("run", help="run the gateway service (zenoh router by default)")
    p.add_argument("--config", required=True, help="gateway TOML (see examples/gateway.toml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration value by key path (repeatable)")
    p.add_argument("--check", action="store_true",
                   help="only load and check the configuration, print the sessions and exit")
    p.set_defaults(func=run, long_running=True)


def run(args: argparse.Namespace) -> int:
    """Run until SIGTERM / SIGINT; every session ends with zero output.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0: done; errors raise and exit 1 with one line).
    """
    cfg = load_config(args.config, args.set)
    if args.check:
        for s in cfg.sessions:
            print(f"session {s.session}: link {s.link}, policy {s.start_policy}, "
                  f"{len(s.profile.channels)} channels at {s.profile.frequency_hz:g} Hz, "
                  f"required nodes {list(s.required_nodes)}")
        return 0
    # a stop's callback must get the interpreter soon even while a flood's callbacks run:
    # hand it over after 0.5 ms instead of Python's default 5 ms
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    with open_session(gateway_zenoh_config(cfg), what="gateway") as z, Gateway(cfg, z):
        log.info("gateway %s on %s: sessions %s (journal in %s)", cfg.mode,
                    ", ".join(cfg.listen), [s.session for s in cfg.sessions], cfg.journal_dir)
        while not done.wait(0.2):
            pass
    log.info("gateway stopped")
    return 0
