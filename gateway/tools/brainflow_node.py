"""``python -m gateway brainflow``: an acquisition node for amplifiers read through BrainFlow.

OpenBCI-class boards (Cyton, Ganglion, Cyton+Daisy, ...) and many others are read through
BrainFlow's ``BoardShim``; this node opens one board (a BrainFlow board name such as
``synthetic``, ``cyton``, ``ganglion``, ``playback_file``, or its numeric id, with BrainFlow's
connection parameters), reads its ExG rows in chunks of about 32 ms and publishes
``signal/eeg`` or ``signal/eog`` per ``contracts.md``, in microvolts (BrainFlow's unit for
EEG, EMG, ECG and EOG rows).

- **Channels**: the board description's names (``eeg_names``) when it has them, else
  ``ch1..chN``; ``--channels Cz,FCz`` names the first channels instead and publishes only
  those (naming more channels than the board has is an error).
- **Stream time** is the sample count over the board's nominal rate (``t0_s`` = samples so
  far / fs), as for ``gateway lsl``: a replay of the same samples gives the same decisions.
- **Gaps**: where the board's package counter skips (samples the board sent that never arrived,
  e.g. Bluetooth loss), the missing samples are published as ``null`` (NaN) so that stream time
  stays the board's, and each gap is logged and counted (``BrainFlowSource.gaps``). The
  counter wraps at 256; a gap of whole laps is counted from BrainFlow's timestamps.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gateway.node import add_client_arguments
from gateway.tools.acquisition import run, serve
from safety.cli import TCP_PORT
from safety.errors import ConfigError, LinkError

__all__ = ["BoardSpec", "BrainFlowSource", "add_parser", "board_id", "fill_gaps", "run"]

log = logging.getLogger(__name__)

MAX_GAP_S = 2.0
"""Longest gap filled with NaN [s]; a longer one restarts stream time from the next sample
(it is reported either way)."""

COUNTER_MODULUS = 256
"""BrainFlow's package counter wraps at 256 (OpenBCI boards, the synthetic board)."""

CHUNK_S = 0.032
"""Chunk length published [s] (about 32 ms, as the LSL node)."""


def _brainflow() -> Any:
    try:
        import brainflow.board_shim as board_shim
    except ImportError as err:  # the 'devices' extra
        raise ConfigError("BrainFlow is not installed: pip install 'fesgate[devices]' "
                          "(or pip install brainflow)") from err
    return board_shim


def board_id(board: str) -> int:
    """Return BrainFlow's board id for a name (``cyton``, ``synthetic``, ...) or a number.

    Parameters
    ----------
    board : str
        A ``BoardIds`` member without its ``_BOARD`` suffix, any case (``cyton_daisy``), the
        full member name, or the numeric id.

    Returns
    -------
    int
        The board id; an unknown name is a :class:`ConfigError` that lists a few known ones.
    """
    ids = _brainflow().BoardIds
    text = board.strip()
    try:
        value = int(text)
    except ValueError:
        name = text.upper().replace("-", "_")
        for candidate in (name, f"{name}_BOARD"):
            if candidate in ids.__members__:
                return int(ids[candidate].value)
        known = ", ".join(m.removesuffix("_BOARD").lower() for m in list(ids.__members__)[:12])
        raise ConfigError(f"unknown BrainFlow board {board!r}; known: {known}, ... "
                          "(BrainFlow's BoardIds, or the numeric id)") from None
    if value not in {int(m.value) for m in ids}:
        raise ConfigError(f"unknown BrainFlow board id {value}")
    return value


@dataclass(frozen=True)
class BoardSpec:
    """Which board and how to reach it (BrainFlow's ``BrainFlowInputParams``).

    Parameters
    ----------
    board : str
        Board name or id (:func:`board_id`).
    serial_port, mac_address, ip_address, serial_number, file, other_info : str
        BrainFlow connection parameters ('' when unused).
    ip_port : int
        BrainFlow's IP port (0 when unused).
    master_board : str
        For ``playback_file`` and ``streaming`` boards: the board the file or stream came from.
    channels : tuple of str
        Names of the first channels to publish (empty: the board's names, all ExG rows).
    """

    board: str = "synthetic"
    serial_port: str = ""
    mac_address: str = ""
    ip_address: str = ""
    ip_port: int = 0
    serial_number: str = ""
    file: str = ""
    other_info: str = ""
    master_board: str = ""
    channels: tuple[str, ...] = field(default_factory=tuple)

    def params(self) -> Any:
        """Return the ``BrainFlowInputParams`` of this spec."""
        p = _brainflow().BrainFlowInputParams()
        for name in ("serial_port", "mac_address", "ip_address", "serial_number", "file",
                     "other_info"):
            setattr(p, name, getattr(self, name))
        p.ip_port = self.ip_port
        if self.master_board:
            p.master_board = board_id(self.master_board)
        return p


def fill_gaps(counter: NDArray[np.float64], last: int | None, *,
              timestamps_s: NDArray[np.float64] | None = None, last_timestamp_s: float | None
              = None, fs_hz: float = 0.0, modulus: int = COUNTER_MODULUS
              ) -> tuple[NDArray[np.int64], int]:
    """Place samples by their package counter; return (index of each sample, samples missed).

    Parameters
    ----------
    counter : ndarray
        The board's package numbers of consecutive received samples.
    last : int or None
        The counter of the sample before ``counter[0]`` (None: the stream starts here).
    timestamps_s : ndarray or None
        BrainFlow's timestamps of the samples [s]: a gap of whole counter laps (the counter
        alone cannot tell) is counted from them.
    last_timestamp_s : float or None
        Timestamp of the sample before ``counter[0]`` [s].
    fs_hz : float
        Nominal rate [Hz] (for the timestamps).
    modulus : int
        Where the counter wraps.

    Returns
    -------
    index : ndarray of int
        Position of each sample after the first slot (0-based), gaps included.
    missed : int
        Samples missing in total (the board's counter skipped them).
    """
    c = np.asarray(counter, dtype=np.int64)
    if c.size == 0:
        return np.zeros(0, dtype=np.int64), 0
    prev = np.concatenate([[c[0] - 1 if last is None else last], c[:-1]])
    step = np.mod(c - prev, modulus)
    step[step == 0] = modulus  # the same number again: a whole lap later
    if timestamps_s is not None and fs_hz > 0:
        ts = np.asarray(timestamps_s, dtype=np.float64)
        t_prev = np.concatenate([[ts[0] if last_timestamp_s is None else last_timestamp_s],
                                 ts[:-1]])
        laps = np.floor(((ts - t_prev) * fs_hz - step) / modulus + 0.5)
        step = step + modulus * np.maximum(laps, 0).astype(np.int64)
    index = np.cumsum(step) - 1
    return index, int(index[-1] + 1 - c.size)


class BrainFlowSource:
    """One open BrainFlow board: labels, rate, chunked reading with gaps filled.

    Parameters
    ----------
    spec : BoardSpec
        The board and its connection parameters.
    chunk_s : float
        Published chunk length [s].
    """

    def __init__(self, spec: BoardSpec, *, chunk_s: float = CHUNK_S) -> None:
        bs = _brainflow()
        self.spec = spec
        self.board = board_id(spec.board)
        self._shim = bs.BoardShim(self.board, spec.params())
        descr_board = (board_id(spec.master_board) if spec.master_board else self.board)
        descr = bs.BoardShim.get_board_descr(descr_board)
        self.fs_hz = float(descr["sampling_rate"])
        if not 100.0 <= self.fs_hz <= 2000.0:
            raise ConfigError(f"BrainFlow board {spec.board!r}: rate {self.fs_hz} Hz "
                              "(need 100 Hz-2 kHz for the brain switch and the gaze detector)")
        rows = list(descr.get("eeg_channels") or descr.get("exg_channels") or [])
        if not rows:
            raise ConfigError(f"BrainFlow board {spec.board!r} has no EEG/ExG rows")
        names = [n for n in str(descr.get("eeg_names", "")).split(",") if n]
        if spec.channels:
            if len(spec.channels) > len(rows):
                raise ConfigError(f"--channels names {len(spec.channels)} channels; board "
                                  f"{spec.board!r} has {len(rows)} ExG rows")
            rows, names = rows[:len(spec.channels)], list(spec.channels)
        elif len(names) != len(rows):
            names = [f"ch{k + 1}" for k in range(len(rows))]
        self.rows = rows
        self.labels = names
        self.counter_row = int(descr["package_num_channel"])
        self.timestamp_row = int(descr["timestamp_channel"])
        self.n_chunk = max(1, round(self.fs_hz * chunk_s))
        self.samples = 0
        self.gaps = 0
        self.missed = 0
        self._last: int | None = None
        self._last_ts: float | None = None
        self._pending = np.empty((len(rows), 0))
        try:
            self._shim.prepare_session()
            self._shim.start_stream(max(45000, int(30 * self.fs_hz)))
        except Exception as err:  # BrainFlowError: a port that is not there, a board off
            self._release()
            raise LinkError(f"BrainFlow board {spec.board!r}: {err}") from err

    def read(self, timeout_s: float = 0.05) -> list[dict[str, Any]]:
        """Return the chunk fields completed since the last call (stream time from samples).

        Parameters
        ----------
        timeout_s : float
            How long to wait when the board has no new sample [s].

        Returns
        -------
        list of dict
            ``SignalChunk`` fields (``t0_s``, ``fs_hz``, ``labels``, ``data`` in uV).
        """
        data = self._shim.get_board_data()
        if data.shape[1] == 0:
            time.sleep(timeout_s)
        else:
            self._append(np.asarray(data, dtype=np.float64))
        out = []
        while self._pending.shape[1] >= self.n_chunk:
            block = self._pending[:, :self.n_chunk]
            self._pending = self._pending[:, self.n_chunk:]
            rows = [[None if math.isnan(v) else v for v in row] for row in block.tolist()]
            out.append({"t0_s": self.samples / self.fs_hz, "fs_hz": self.fs_hz,
                        "labels": list(self.labels), "data": rows})
            self.samples += self.n_chunk
        return out

    def _append(self, data: NDArray[np.float64]) -> None:
        counter, ts = data[self.counter_row], data[self.timestamp_row]
        index, missed = fill_gaps(counter, self._last, timestamps_s=ts,
                                  last_timestamp_s=self._last_ts, fs_hz=self.fs_hz)
        self._last, self._last_ts = int(counter[-1]), float(ts[-1])
        if missed > MAX_GAP_S * self.fs_hz:
            log.warning("BrainFlow %s: %d samples (%.1f s) missing: stream time restarts "
                        "after the gap", self.spec.board, missed, missed / self.fs_hz)
            self.gaps += 1
            self.missed += missed
            index, missed = np.arange(counter.size), 0
        elif missed:
            self.gaps += 1
            self.missed += missed
            log.warning("BrainFlow %s: gap of %d sample(s) before %.3f s (filled with null; "
                        "%d gaps so far)", self.spec.board, missed,
                        (self.samples + self._pending.shape[1]) / self.fs_hz, self.gaps)
        block = np.full((len(self.rows), int(index[-1]) + 1), np.nan)
        block[:, index] = data[self.rows]
        self._pending = np.hstack([self._pending, block])

    def _release(self) -> None:
        try:
            if self._shim.is_prepared():
                self._shim.release_session()
        except Exception as err:  # closing a board that already went
            log.warning("BrainFlow %s: release failed: %s", self.spec.board, err)

    def close(self) -> None:
        """Stop the stream and release the board."""
        try:
            self._shim.stop_stream()
        except Exception as err:
            log.debug("BrainFlow %s: stop_stream: %s", self.spec.board, err)
        self._release()


def add_parser(sub: Any) -> None:
    """Register ``brainflow``."""
    p = sub.add_parser("brainflow", help="acquisition node: a BrainFlow board -> signal/eeg "
                       "or signal/eog")
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--board", required=True,
                   help="BrainFlow board name (synthetic, cyton, ganglion, cyton_daisy, "
                   "playback_file, ...) or numeric id")
    p.add_argument("--kind", choices=("eeg", "eog"), default="eeg",
                   help="which signal the board carries")
    p.add_argument("--channels", help="comma-separated names of the first channels to "
                   "publish (default: the board's names, all EEG rows)")
    for name in ("serial-port", "mac-address", "ip-address", "serial-number", "file",
                 "other-info", "master-board"):
        p.add_argument(f"--{name}", default="", help=f"BrainFlow's {name.replace('-', '_')}")
    p.add_argument("--ip-port", type=TCP_PORT, default=0, help="BrainFlow's ip_port")
    p.add_argument("--name", default="amp", help="node name")
    add_client_arguments(p)
    p.set_defaults(func=_main, long_running=True)


def _spec(args: argparse.Namespace) -> BoardSpec:
    channels = tuple(c.strip() for c in (args.channels or "").split(",") if c.strip())
    return BoardSpec(args.board, args.serial_port, args.mac_address, args.ip_address,
                     args.ip_port, args.serial_number, args.file, args.other_info,
                     args.master_board, channels)


def _main(args: argparse.Namespace) -> int:
    _brainflow().BoardShim.disable_board_logger()
    source = BrainFlowSource(_spec(args))
    banner = (f"BrainFlow {args.board} ({len(source.labels)} ch {','.join(source.labels)} "
              f"at {source.fs_hz:g} Hz)")
    return serve(args, source, "brainflow", banner,
                 lambda: f" ({source.gaps} gaps, {source.missed} samples missing)")
