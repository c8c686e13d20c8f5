"""What every acquisition node does (``gateway lsl``, ``gateway brainflow``).

Publish a source's chunks on ``signal/eeg`` or ``signal/eog`` until SIGTERM, then close the
source.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Callable
from typing import Any, Protocol

from gateway import keys
from gateway.messages import SignalChunk
from gateway.node import Node, client_config, open_session

__all__ = ["ChunkSource", "run", "serve"]

log = logging.getLogger(__name__)


class ChunkSource(Protocol):
    """An amplifier's samples as ``SignalChunk`` fields (stream time from the sample count)."""

    def read(self) -> list[dict[str, Any]]:
        """Return the chunks completed since the last call."""
        ...

    def close(self) -> None:
        """Release the amplifier."""
        ...


def run(node: Node, source: ChunkSource, kind: str, stop: threading.Event) -> int:
    """Publish the source's chunks until ``stop``; return the number of chunks.

    Parameters
    ----------
    node : Node
        The node that puts the chunks.
    source : ChunkSource
        The open amplifier (LSL stream, BrainFlow board).
    kind : {"eeg", "eog"}
        Which key the chunks go to.
    stop : threading.Event
        Set to stop.

    Returns
    -------
    int
        Chunks published.
    """
    key = keys.signal_eeg(node.session_id) if kind == "eeg" else keys.signal_eog(node.session_id)
    n = 0
    while not stop.is_set():
        for fields in source.read():
            node.put(key, SignalChunk, **fields)
            n += 1
    return n


def serve(args: argparse.Namespace, source: ChunkSource, what: str, banner: str,
          summary: Callable[[], str] = lambda: "") -> int:
    """Run one acquisition node on ``source`` until SIGTERM or Ctrl-C; close the source.

    Parameters
    ----------
    args : argparse.Namespace
        ``--session``, ``--kind``, ``--name`` and the client options.
    source : ChunkSource
        The open amplifier.
    what : str
        Who opens the zenoh session (for its error messages).
    banner : str
        What is published, logged at the start.
    summary : callable
        Extra words for the last log line (gaps, losses).

    Returns
    -------
    int
        The exit status (0).
    """
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        with open_session(client_config(args), what=what) as z, \
                Node(z, args.session, args.name) as node:
            log.warning("%s -> fes/%s/signal/%s", banner, args.session, args.kind)
            try:
                n = run(node, source, args.kind, stop)
            except KeyboardInterrupt:
                n = -1
            node.flush()
            log.warning("stopped after %d chunks%s", n, summary())
    finally:
        source.close()
    return 0
