"""``python -m gateway replay``: publish recordings as a live acquisition node would.

EEG and EOG recordings (EDF+/BDF+, GDF with the ``formats`` extra) are cut into chunks of about
32 ms (``design.md``) and put on ``signal/eeg`` and ``signal/eog`` in stream-time order (each
recording starts at 0), at real time (``--speed 1``), any factor, or as fast as possible
(``max``). Publishers are reliable with congestion control BLOCK and the first put waits until
a subscriber matches, so nothing is dropped at any speed. (Recordings hold no NaN: a reader
refuses them; a live amplifier node would send a missing sample as ``null``.)
"""

from __future__ import annotations

import argparse
import heapq
import logging
import math
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from gateway import keys
from gateway.messages import SignalChunk
from gateway.node import Node, add_client_arguments, client_config, open_session
from gateway.recordings import Recording, add_recording_arguments, read_input
from safety.cli import NON_NEGATIVE, print_json
from safety.errors import ConfigError, LinkTimeout

__all__ = ["Stream", "add_parser", "chunks", "replay"]

log = logging.getLogger(__name__)
CHUNK_S = 0.032


@dataclass(frozen=True)
class Stream:
    """One recording to replay on one key."""

    key: str
    recording: Recording



def chunks(rec: Recording, chunk_s: float = CHUNK_S) -> Iterator[tuple[float, dict[str, Any]]]:
    """Yield ``(t0_s, fields)`` of the chunks of a recording (samples in uV).

    Parameters
    ----------
    rec : Recording
        The recording.
    chunk_s : float
        Chunk length [s].

    Returns
    -------
    iterator of (float, dict)
        Stream time of each chunk [s] and its ``SignalChunk`` fields.
    """
    n = max(1, round(rec.fs_hz * chunk_s))
    labels = list(rec.labels)
    for start in range(0, rec.n_samples, n):
        t0 = start / rec.fs_hz
        yield t0, {"t0_s": t0, "fs_hz": rec.fs_hz, "labels": labels,
                   "data": rec.data[:, start:start + n].tolist()}


def replay(node: Node, streams: Sequence[Stream], *, speed: float = math.inf,
           wait_s: float = 10.0, progress: Callable[[float, float], None] | None = None,
           ) -> dict[str, int]:
    """Publish the streams in stream-time order; return the chunk count per key.

    Parameters
    ----------
    node : Node
        The publishing node (its name is the ``node`` field).
    streams : sequence of Stream
        Recordings and their keys.
    speed : float
        Stream seconds per wall second (``inf`` = as fast as possible).
    wait_s : float
        How long to wait for a subscriber on each key before giving up [s].
    progress : callable, optional
        Called with (stream time done, total) [s] about every 2 s of wall time.

    Returns
    -------
    dict of str to int
        Chunks published per key.
    """
    if not speed > 0:
        raise ConfigError(f"speed must be > 0 or max, got {speed}")
    for s in streams:
        if not node.wait_matching(s.key, wait_s):
            raise LinkTimeout(f"no subscriber on {s.key} within {wait_s} s "
                              "(is the bci / eog node running?)")
    total = max(s.recording.duration_s for s in streams)
    merged = heapq.merge(*[_tagged(i, s.recording) for i, s in enumerate(streams)],
                         key=lambda x: (x[0], x[1]))
    counts = {s.key: 0 for s in streams}
    start = time.monotonic()
    last_progress = start
    for t0, i, fields in merged:
        if math.isfinite(speed):
            # a chunk is complete (and sent) at the end of its samples, as from an amplifier
            n = len(fields["data"][0]) if fields["data"] else 0
            due = start + (t0 + n / fields["fs_hz"]) / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        node.put(streams[i].key, SignalChunk, **fields)
        counts[streams[i].key] += 1
        now = time.monotonic()
        if progress is not None and now - last_progress >= 2.0:
            last_progress = now
            progress(t0, total)
    if progress is not None:
        progress(total, total)
    return counts


def _tagged(i: int, rec: Recording) -> Iterator[tuple[float, int, dict[str, Any]]]:
    for t0, fields in chunks(rec):
        yield t0, i, fields


def add_parser(sub: Any) -> None:
    """Register the ``replay`` subcommand."""
    p = sub.add_parser("replay", help="publish EEG/EOG recordings as an acquisition node")
    p.add_argument("--eeg", help="EEG recording (EDF+/BDF+/GDF)")
    p.add_argument("--eog", help="EOG recording (EDF+/BDF+/GDF)")
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--speed", default="1", help="1 (real time), any factor, or max")
    p.add_argument("--eeg-channels", help="comma-separated EEG labels to send (default: all)")
    p.add_argument("--eog-channels", help="comma-separated EOG labels to send (default: all)")
    add_client_arguments(p)
    p.add_argument("--node", default="replay", help="node name (default: replay)")
    p.add_argument("--wait-s", type=NON_NEGATIVE, default=10.0, help="wait for subscribers [s]")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    add_recording_arguments(p)
    p.set_defaults(func=_main)


def _speed(text: str) -> float:
    """``--speed``: ``max`` or a positive finite factor (checked before connecting)."""
    if text == "max":
        return math.inf
    try:
        speed = float(text)
    except ValueError:
        raise ConfigError(f"--speed must be a number or max, got {text!r}") from None
    if not (math.isfinite(speed) and speed > 0):
        raise ConfigError(f"--speed must be a positive factor of real time or max, got {text!r}")
    return speed


def _labels(text: str | None) -> list[str] | None:
    return None if text is None else [s.strip() for s in text.split(",") if s.strip()]


def _main(args: argparse.Namespace) -> int:
    if not args.eeg and not args.eog:
        raise ConfigError("give --eeg and/or --eog")
    speed = _speed(args.speed)
    streams = []
    if args.eeg:
        streams.append(Stream(keys.signal_eeg(args.session),
                              read_input(args, args.eeg, channels=_labels(args.eeg_channels))))
    if args.eog:
        streams.append(Stream(keys.signal_eog(args.session),
                              read_input(args, args.eog, channels=_labels(args.eog_channels))))

    def show(done_s: float, total_s: float) -> None:
        if not args.quiet:
            pct = 100.0 * done_s / total_s if total_s > 0 else 100.0
            sys.stderr.write(f"replay {args.session}: {done_s:7.1f} / {total_s:.1f} s "
                             f"({pct:5.1f} %)\n")

    t0 = time.monotonic()
    with open_session(client_config(args), what="replay") as z, \
            Node(z, args.session, args.node) as node:
        counts = replay(node, streams, speed=speed, wait_s=args.wait_s, progress=show)
    summary = {"chunks": {k.rsplit("/", 1)[-1]: v for k, v in counts.items()},
               "duration_s": max(s.recording.duration_s for s in streams),
               "wall_s": round(time.monotonic() - t0, 3)}
    if args.json:
        print_json(summary)
    return 0
