"""``python -m gateway lsl``: an acquisition node for amplifiers that speak Lab Streaming Layer.

Every major EEG vendor ships an LSL app; this node resolves one LSL stream (by name, type or
source id), reads it in chunks of about 32 ms, converts the samples to microvolts from the
channels' declared units, and publishes ``signal/eeg`` or ``signal/eog`` per ``contracts.md``.
Stream time is the sample count over the nominal rate (``t0_s`` = samples so far / fs), so
a replay of the same samples gives the same decisions; LSL's clock-corrected timestamps are
not used for detection (their jitter would make live and replay differ). A stream without a
nominal rate (irregular) or outside 100 Hz-2 kHz is refused; NaN samples travel as ``null``.
"""

from __future__ import annotations

import argparse
import logging
import math
from typing import Any

import numpy as np

from gateway.node import add_client_arguments
from gateway.tools.acquisition import run, serve
from safety.cli import POSITIVE
from safety.errors import ConfigError, LinkTimeout

__all__ = ["LslSource", "add_parser", "run", "unit_scale_to_uV"]

log = logging.getLogger(__name__)

UNITS = {"microvolts": 1.0, "microvolt": 1.0, "uv": 1.0, "µv": 1.0, "millivolts": 1e3,
         "millivolt": 1e3, "mv": 1e3, "volts": 1e6, "volt": 1e6, "v": 1e6, "nanovolts": 1e-3,
         "nv": 1e-3}


def unit_scale_to_uV(unit: str, default: str | None = None) -> float:
    """Return the factor from an LSL channel unit to microvolts (raise on an unknown unit).

    Parameters
    ----------
    unit : str
        The channel's declared unit.
    default : str or None
        The unit to take when the stream declares none (``--unit``).

    Returns
    -------
    float
        The factor to microvolts.
    """
    u = (unit or default or "").strip().lower()
    if u not in UNITS:
        raise ConfigError(f"LSL channel unit {unit!r} is not a voltage unit ({sorted(UNITS)}); "
                          "give --unit if the app declares none")
    return UNITS[u]


class LslSource:
    """One resolved LSL stream: labels, rate, scale, and chunked reading."""

    def __init__(self, prop: str, value: str, *, timeout_s: float = 10.0,
                 unit: str | None = None, chunk_s: float = 0.032) -> None:
        import pylsl

        found = pylsl.resolve_byprop(prop, value, timeout=timeout_s)
        if not found:
            raise LinkTimeout(f"no LSL stream with {prop}={value!r} within {timeout_s} s")
        self.inlet = pylsl.StreamInlet(found[0], max_buflen=30, recover=True)
        info = self.inlet.info()
        self.fs_hz = float(info.nominal_srate())
        if not 100.0 <= self.fs_hz <= 2000.0:
            self.inlet.close_stream()
            raise ConfigError(f"LSL stream {info.name()!r}: rate {self.fs_hz} Hz (need a "
                              "regular stream of 100 Hz-2 kHz)")
        self.labels, scales = [], []
        ch = info.desc().child("channels").child("channel")
        for k in range(info.channel_count()):
            label = ch.child_value("label") if not ch.empty() else ""
            self.labels.append(label or f"ch{k + 1}")
            scales.append(unit_scale_to_uV(ch.child_value("unit") if not ch.empty() else "",
                                           unit))
            ch = ch.next_sibling() if not ch.empty() else ch
        self.scale = np.array(scales)
        self.name = info.name()
        self.n_chunk = max(1, round(self.fs_hz * chunk_s))
        self.samples = 0
        self._pending = np.empty((0, len(self.labels)))

    def read(self, timeout_s: float = 0.1) -> list[dict[str, Any]]:
        """Return the chunk fields completed since the last call (stream time from samples).

        Parameters
        ----------
        timeout_s : float
            Longest wait for samples [s].

        Returns
        -------
        list of dict
            ``SignalChunk`` fields of the chunks completed (stream time from the sample count).
        """
        data, _ts = self.inlet.pull_chunk(timeout=timeout_s)
        if data:
            self._pending = np.vstack([self._pending, np.asarray(data, dtype=np.float64)])
        out = []
        while self._pending.shape[0] >= self.n_chunk:
            block, self._pending = (self._pending[:self.n_chunk],
                                    self._pending[self.n_chunk:])
            x = (block * self.scale).T
            rows = [[None if math.isnan(v) else v for v in row] for row in x.tolist()]
            out.append({"t0_s": self.samples / self.fs_hz, "fs_hz": self.fs_hz,
                        "labels": list(self.labels), "data": rows})
            self.samples += self.n_chunk
        return out

    def close(self) -> None:
        """Close the inlet."""
        self.inlet.close_stream()


def add_parser(sub: Any) -> None:
    """Register ``lsl``."""
    p = sub.add_parser("lsl", help="acquisition node: an LSL stream -> signal/eeg or signal/eog")
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--kind", choices=("eeg", "eog"), default="eeg",
                   help="which signal the stream carries")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--stream-name", help="LSL stream name")
    g.add_argument("--stream-type", help="LSL stream type (e.g. EEG)")
    g.add_argument("--source-id", help="LSL source id")
    p.add_argument("--unit", help="unit when the stream declares none (uV, mV, V)")
    p.add_argument("--resolve-timeout-s", type=POSITIVE, default=10.0,
                   help="how long to look for the LSL stream [s]")
    p.add_argument("--name", default="amp", help="node name")
    add_client_arguments(p)
    p.set_defaults(func=_main, long_running=True)


def _main(args: argparse.Namespace) -> int:
    prop, value = (("name", args.stream_name) if args.stream_name else
                   ("type", args.stream_type) if args.stream_type else
                   ("source_id", args.source_id))
    source = LslSource(prop, value, timeout_s=args.resolve_timeout_s, unit=args.unit)
    return serve(args, source, "lsl",
                 f"LSL {source.name!r} ({len(source.labels)} ch at {source.fs_hz:g} Hz)")
