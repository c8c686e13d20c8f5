"""Versioned zenoh payloads of ``contracts.md``: frozen dataclasses with to_bytes / from_bytes.

Every payload is a JSON object (UTF-8) with ``v`` (= 1), ``node``, ``epoch`` and ``seq``.
:func:`decode` rejects, with :class:`MessageError`, anything larger than its kind's byte bound
(before parsing), that does not parse (nesting and number size included), has another ``v``
(``true`` and ``1.0`` are not 1), lacks a field, holds a wrong type, a non-finite number
(JSON's NaN/Infinity included), a string longer than :data:`MAX_TEXT`, an ``epoch``/``seq``
outside [0, 2^63) or a value outside its physical range; fields it does not know are ignored.
:class:`SeqTracker` rejects a ``seq`` not above the last one of the same node, epoch and key,
accepts a new epoch (a restart; epochs are identities, not times, so a clock that is wrong
cannot lock a node out), and leaves its state untouched by a rejected message.
"""

from __future__ import annotations

import json
import math
import re
from collections import OrderedDict
from dataclasses import MISSING, dataclass, fields
from typing import Any, ClassVar, TypeVar

from gateway.gaze import DIRECTIONS, SIZES
from safety.errors import MessageError

__all__ = [
    "CHANNEL_LIST_INTER_PULSE_S",
    "VERSION",
    "Ack",
    "BciCommand",
    "BciFeedback",
    "ClinicianCommand",
    "ControllerMsg",
    "Cue",
    "EogCommand",
    "Heartbeat",
    "Message",
    "PlantState",
    "SeqTracker",
    "SignalChunk",
    "StateMsg",
    "StimMsg",
    "decode",
]

VERSION = 1
M = TypeVar("M", bound="Message")

CHANNEL_LIST_INTER_PULSE_S = 0.0015
"""Time between the channels of one period in ScienceMode's channel list mode [s]: the
channels that stimulate fire in channel order, this far apart (a :class:`StimMsg` without
``inter_pulse_s`` from a ScienceMode link)."""
MAX_TEXT = 256
"""Longest string field [characters] (a node name: :data:`MAX_NODE_NAME`)."""
MAX_NODE_NAME = 64
"""Longest node name [characters]; node names use the key alphabet of :mod:`gateway.keys`."""
MAX_PAYLOAD_BYTES = 16_384
"""Largest payload of a command, heartbeat or crank state [bytes], refused before parsing."""
MAX_SIGNAL_BYTES = 4_194_304
"""Largest signal chunk payload [bytes] (64 channels x 2000 samples fit)."""
MAX_INT = 2**63
"""``epoch`` and ``seq`` lie in [0, MAX_INT)."""
MAX_STREAM_S = 1.0e7
"""Largest stream time [s] (about 115 days): later is a broken clock, not a session."""
STREAMS = ("eeg", "eog")
"""The signal streams (``signal/eeg``, ``signal/eog``)."""
MAX_CADENCE_RAD_S = 150.0 * 2.0 * math.pi / 60.0
"""Fastest cadence an ergometer reports [rad/s] (150 rpm, far above any FES cycling)."""
MAX_SAMPLE_UV = 1.0e7
"""Largest sample magnitude [uV] (10 V: beyond any amplifier's range)."""
_NAME = re.compile(rf"^[A-Za-z0-9_.\-]{{1,{MAX_NODE_NAME}}}$")


def _no_constants(name: str) -> float:
    raise MessageError(f"non-finite number {name} in payload")


@dataclass(frozen=True)
class Message:
    """Fields every payload carries."""

    node: str
    epoch: int
    seq: int

    KIND: ClassVar[str] = "message"

    def to_bytes(self) -> bytes:
        """JSON, UTF-8, with ``v`` first."""
        return json.dumps({"v": VERSION, **self.as_fields()}, allow_nan=False,
                          separators=(",", ":")).encode()

    def as_fields(self) -> dict[str, Any]:
        """Return the fields as a (shallow) dict: what ``asdict`` gives, without deep copies."""
        return {name: getattr(self, name) for name, _ in _fields_of(type(self))}

    @classmethod
    def from_bytes(cls: type[M], payload: bytes) -> M:
        """Parse and validate; raise :class:`MessageError` if invalid.

        Parameters
        ----------
        payload : bytes
            A zenoh sample's payload (UTF-8 JSON, at most ``MAX_BYTES``).

        Returns
        -------
        Message
            The validated message of this class.
        """
        return decode(cls, payload)

    MAX_BYTES: ClassVar[int] = MAX_PAYLOAD_BYTES

    def validate(self) -> None:
        """Type-specific checks (subclasses extend)."""


_FIELDS: dict[type, tuple[tuple[str, str], ...]] = {}


def _fields_of(cls: type) -> tuple[tuple[str, str], ...]:
    """Return (name, type text) of a message class's fields (computed once per class)."""
    got = _FIELDS.get(cls)
    if got is None:
        got = _FIELDS[cls] = tuple((f.name, str(f.type)) for f in fields(cls))
    return got


_DEFAULTED: dict[type, frozenset[str]] = {}


def _defaulted(cls: type) -> frozenset[str]:
    """Return the fields of a message class that have a default (compatible extensions)."""
    got = _DEFAULTED.get(cls)
    if got is None:
        got = _DEFAULTED[cls] = frozenset(f.name for f in fields(cls)
                                          if f.default is not MISSING)
    return got


def _in_range(kind: str, name: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise MessageError(f"{kind}: {name} {value!r} outside its range [{lo:g}, {hi:g}]")


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def decode(cls: type[M], payload: bytes) -> M:
    """Parse ``payload`` as a ``cls`` message (see the module docstring).

    Parameters
    ----------
    cls : type
        The message class expected on the key.
    payload : bytes
        A zenoh sample's payload (UTF-8 JSON).

    Returns
    -------
    Message
        The validated message (fields coerced, ranges checked).
    """
    if len(payload) > cls.MAX_BYTES:
        raise MessageError(f"{cls.KIND}: payload of {len(payload)} bytes above the bound of "
                           f"{cls.MAX_BYTES}")
    try:
        obj = json.loads(payload.decode("utf-8"), parse_constant=_no_constants)
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        # ValueError: JSONDecodeError, and integers of more than 4300 digits
        raise MessageError(f"{cls.KIND}: payload is not JSON: {str(err)[:120]}") from None
    if not isinstance(obj, dict):
        raise MessageError(f"{cls.KIND}: payload is not a JSON object")
    version = obj.get("v")
    if type(version) is not int or version != VERSION:
        raise MessageError(f"{cls.KIND}: unknown version v={_shown(version)} "
                           f"(expected {VERSION})")
    values: dict[str, Any] = {}
    for name, typ in _fields_of(cls):
        if name not in obj:
            if name in _defaulted(cls):  # a field added later: older producers leave it out
                continue
            raise MessageError(f"{cls.KIND}: missing field {name!r}")
        values[name] = _coerce(cls.KIND, name, typ, obj[name])
    msg = cls(**values)
    if not _NAME.fullmatch(msg.node):
        raise MessageError(f"{cls.KIND}: node name {_shown(msg.node)} is not 1-{MAX_NODE_NAME} "
                           "letters, digits, '_', '.' or '-'")
    _in_range(cls.KIND, "epoch", msg.epoch, 0, MAX_INT - 1)
    _in_range(cls.KIND, "seq", msg.seq, 0, MAX_INT - 1)
    msg.validate()
    return msg


def _coerce(kind: str, name: str, t: str, value: Any) -> Any:
    optional = "None" in t
    if value is None:
        if optional:
            return None
        raise MessageError(f"{kind}: field {name!r} must not be null")
    if t.startswith("int"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageError(f"{kind}: field {name!r} must be an integer, got {_shown(value)}")
        return value
    if t.startswith("float"):
        if isinstance(value, bool) or not isinstance(value, int | float) or \
                not math.isfinite(value):
            raise MessageError(f"{kind}: field {name!r} must be a finite number, "
                               f"got {_shown(value)}")
        return float(value)
    if t.startswith("str"):
        if not isinstance(value, str):
            raise MessageError(f"{kind}: field {name!r} must be a string, got {_shown(value)}")
        if len(value) > MAX_TEXT:
            raise MessageError(f"{kind}: field {name!r} longer than {MAX_TEXT} characters")
        return value
    if t.startswith("bool"):
        if not isinstance(value, bool):
            raise MessageError(f"{kind}: field {name!r} must be true or false")
        return value
    return value


@dataclass(frozen=True)
class SignalChunk(Message):
    """``signal/eeg`` and ``signal/eog``: samples [uV], ``null`` = missing."""

    t0_s: float
    fs_hz: float
    labels: list[str]
    data: list[list[float | None]]
    KIND: ClassVar[str] = "signal"
    MAX_BYTES: ClassVar[int] = MAX_SIGNAL_BYTES

    def validate(self) -> None:
        """Shapes and values: one finite row per label, equal lengths, rate 1 Hz-100 kHz."""
        if not (isinstance(self.labels, list) and 0 < len(self.labels) <= 256
                and all(isinstance(x, str) and 0 < len(x) <= 64 for x in self.labels)):
            raise MessageError("signal: labels must be a list of 1-256 strings of 1-64 "
                               "characters")
        _in_range("signal", "t0_s", self.t0_s, 0.0, MAX_STREAM_S)
        if not isinstance(self.data, list) or len(self.data) != len(self.labels):
            raise MessageError(f"signal: {len(self.labels)} labels but "
                               f"{len(self.data) if isinstance(self.data, list) else '?'} rows")
        lengths = {len(r) if isinstance(r, list) else -1 for r in self.data}
        if len(lengths) > 1 or -1 in lengths:
            raise MessageError("signal: rows must be lists of equal length")
        for row in self.data:
            for x in row:
                if x is not None and (isinstance(x, bool) or not isinstance(x, int | float)
                                      or not -MAX_SAMPLE_UV <= x <= MAX_SAMPLE_UV):
                    raise MessageError(f"signal: sample {_shown(x)} is not a finite number "
                                       f"within +/- {MAX_SAMPLE_UV:g} uV or null")
        if not 1.0 <= self.fs_hz <= 100_000.0:
            raise MessageError(f"signal: fs_hz {self.fs_hz} out of range")


@dataclass(frozen=True)
class BciCommand(Message):
    """``cmd/bci``: a brain-switch event at stream time ``t_s``."""

    t_s: float
    kind: str
    KIND: ClassVar[str] = "cmd/bci"

    def validate(self) -> None:
        """Only ``kind: "switch"`` is defined; ``t_s`` in [0, MAX_STREAM_S]."""
        _in_range(self.KIND, "t_s", self.t_s, 0.0, MAX_STREAM_S)
        if self.kind != "switch":
            raise MessageError(f"cmd/bci: unknown kind {self.kind!r} (allowed 'switch')")




@dataclass(frozen=True)
class EogCommand(Message):
    """``cmd/eog``: a gaze command."""

    t_s: float
    onset_s: float
    direction: str
    size: str | None
    KIND: ClassVar[str] = "cmd/eog"

    def validate(self) -> None:
        """Direction in the 8 of contracts, size short/long or null, onset before ``t_s``."""
        _in_range(self.KIND, "t_s", self.t_s, 0.0, MAX_STREAM_S)
        _in_range(self.KIND, "onset_s", self.onset_s, self.t_s - 60.0, self.t_s)
        if self.direction not in DIRECTIONS:
            raise MessageError(f"cmd/eog: direction {self.direction!r} not in {DIRECTIONS}")
        if self.size is not None and self.size not in SIZES:
            raise MessageError(f"cmd/eog: size {self.size!r} not short, long or null")


@dataclass(frozen=True)
class ClinicianCommand(Message):
    """``cmd/clinician``: arm, disarm, estop or reset by a user."""

    action: str
    user: str
    KIND: ClassVar[str] = "cmd/clinician"

    def validate(self) -> None:
        """Check the action is one of the four of contracts."""
        if self.action not in ("arm", "disarm", "estop", "reset"):
            raise MessageError(f"cmd/clinician: unknown action {self.action!r}")


@dataclass(frozen=True)
class ControllerMsg(Message):
    """``controller``: on/off and the mode."""

    on: bool
    mode: dict[str, Any]
    KIND: ClassVar[str] = "controller"


@dataclass(frozen=True)
class StimMsg(Message):
    """``stim``: what reached the stimulator after the safety layer.

    ``train_t0_s`` (issue 23, optional: older gateways leave it out) is the stream time [s]
    at which the present pulse train began (output on from zero, or a new frequency or
    channel set): the device's pulses follow at ``train_t0_s + k / frequency_hz``, channel
    ``j`` of the listed ones ``inter_pulse_s`` after the first, so that a detector can place
    the artefacts. ``None`` when nothing stimulates. A train lasts while the output is on at
    one frequency (the device's channel list keeps its period when channels come and go).

    ``train_t0_stream_s`` and ``t_stream_s`` (issue 23, optional) give ``train_t0_s`` and
    ``t_s`` in each live stream's own time, keyed by stream (``eeg``, ``eog``), as the gateway
    estimates it from the chunks' arrival (:class:`gateway.streams.StreamOffset`); the train's
    start is fixed when the train begins. A stream the gateway has not seen is left out.
    """

    t_s: float
    frequency_hz: float
    channels: list[dict[str, Any]]
    train_t0_s: float | None = None
    inter_pulse_s: float | None = None
    train_t0_stream_s: dict[str, float] | None = None
    t_stream_s: dict[str, float] | None = None
    KIND: ClassVar[str] = "stim"

    def validate(self) -> None:
        """Check the timing fields, when given: within the stream, a gap of milliseconds."""
        if self.train_t0_s is not None:
            _in_range("stim", "train_t0_s", self.train_t0_s, 0.0, MAX_STREAM_S)
        if self.inter_pulse_s is not None:
            _in_range("stim", "inter_pulse_s", self.inter_pulse_s, 0.0, 0.05)
        for name in ("train_t0_stream_s", "t_stream_s"):
            times = getattr(self, name)
            if times is None:
                continue
            if not isinstance(times, dict) or not set(times) <= set(STREAMS):
                raise MessageError(f"stim: {name} must map streams {list(STREAMS)} to times")
            for stream, t in times.items():
                if isinstance(t, bool) or not isinstance(t, int | float) or t != t:
                    raise MessageError(f"stim: {name}.{stream} must be a number")
                _in_range("stim", f"{name}.{stream}", t, -MAX_STREAM_S, MAX_STREAM_S)


@dataclass(frozen=True)
class StateMsg(Message):
    """``state``: the phase, the mode and why."""

    t_s: float
    phase: str
    mode: dict[str, Any]
    reason: str
    KIND: ClassVar[str] = "state"


@dataclass(frozen=True)
class PlantState(Message):
    """``plant/state``: right-crank angle [rad, 0..2pi) and cadence [rad/s]."""

    t_s: float
    crank_angle_rad: float
    cadence_rad_s: float
    KIND: ClassVar[str] = "plant/state"

    def validate(self) -> None:
        """Physical ranges: angle in [0, 2 pi], |cadence| <= 150 rpm, ``t_s`` >= 0."""
        _in_range(self.KIND, "t_s", self.t_s, 0.0, MAX_STREAM_S)
        _in_range(self.KIND, "crank_angle_rad", self.crank_angle_rad, 0.0, 2.0 * math.pi)
        _in_range(self.KIND, "cadence_rad_s", self.cadence_rad_s, -MAX_CADENCE_RAD_S,
                  MAX_CADENCE_RAD_S)


@dataclass(frozen=True)
class BciFeedback(Message):
    """``feedback/bci`` (extension): the switch as the patient sees it, about 10 per second.

    ``power`` and ``threshold`` in uV^2; ``mode`` idle | dwell | refractory; ``dwell_progress``
    in [0, 1]; ``refractory_left_s`` [s]; ``gated`` when the EMG gate holds the switch.
    """

    t_s: float
    power: float | None
    threshold: float
    mode: str
    dwell_progress: float
    refractory_left_s: float
    gated: bool
    KIND: ClassVar[str] = "feedback/bci"


@dataclass(frozen=True)
class Cue(Message):
    """``cue`` (extension): a calibration cue at stream time ``t_s``.

    ``kind`` is ``feet`` (imagine moving both feet), ``rest``, ``gaze`` (look at the target
    ``direction`` / ``size`` and back), ``blink``, ``done``; ``duration_s`` how long it lasts.
    """

    t_s: float
    kind: str
    duration_s: float
    direction: str | None
    size: str | None
    trial: int
    KIND: ClassVar[str] = "cue"

    def validate(self) -> None:
        """Known kinds; a gaze cue names a direction."""
        if self.kind not in CUE_KINDS:
            raise MessageError(f"cue: kind {self.kind!r} not in {CUE_KINDS}")
        if self.kind == "gaze" and self.direction not in DIRECTIONS:
            raise MessageError(f"cue: gaze direction {self.direction!r} not in {DIRECTIONS}")


CUE_KINDS = ("feet", "rest", "gaze", "blink", "done")


@dataclass(frozen=True)
class Heartbeat(Message):
    """``hb/<node>``."""

    t_s: float
    KIND: ClassVar[str] = "hb"

    def validate(self) -> None:
        """``t_s`` (the node's own monotonic time) in [0, 1e9] s."""
        _in_range(self.KIND, "t_s", self.t_s, 0.0, 1.0e9)


@dataclass(frozen=True)
class Ack(Message):
    """``ack/<node>`` (extension): the fate of one command of ``node`` (its own message).

    ``of_key`` / ``of_epoch`` / ``of_seq`` name the command (``of_key`` its key tail, e.g.
    ``cmd/clinician``); ``fate`` is ``applied`` (the session took it), ``refused`` (valid,
    but the session did not allow it: ``reason`` says why) or ``rejected`` (not allowed, out
    of order or from a second instance); ``phase`` is the phase after it.
    """

    of_key: str
    of_epoch: int
    of_seq: int
    fate: str
    reason: str
    phase: str
    KIND: ClassVar[str] = "ack"


class SeqTracker:
    """Accept each (node, epoch, key) message once, in increasing ``seq`` order.

    Epochs are identities, not times: a message of an epoch not seen before is a restart and
    replaces the node's current epoch on that key, which is retired (its late messages are
    refused); epochs are never compared by size, so a node whose clock is behind, or an epoch
    of 2^62, cannot lock a node out. Bounded: ``max_retired`` retired epochs per node and key
    (the oldest is forgotten) and ``max_entries`` node-key pairs (a new pair beyond that is
    refused).
    """

    def __init__(self, *, max_entries: int = 512, max_retired: int = 8) -> None:
        self._last: dict[tuple[str, str], tuple[int, int]] = {}
        self._retired: dict[tuple[str, str], OrderedDict[int, None]] = {}
        self.max_entries = max_entries
        self.max_retired = max_retired
        self.rejected = 0

    def verdict(self, key: str, msg: Message) -> str | None:
        """Return why ``msg`` would be refused (``None``: it is new); changes nothing.

        Parameters
        ----------
        key : str
            The key expression it arrived on.
        msg : Message
            The decoded message (its ``node``, ``epoch`` and ``seq``).

        Returns
        -------
        str or None
            ``repeated or old seq N``, ``old epoch``..., or None when it is new.
        """
        last = self._last.get((msg.node, key))
        if last is None:
            return "too many nodes" if len(self._last) >= self.max_entries else None
        epoch, seq = last
        if msg.epoch == epoch:
            return None if msg.seq > seq else f"seq {msg.seq} not above {seq}"
        if msg.epoch in self._retired.get((msg.node, key), ()):
            return f"epoch {msg.epoch} was replaced by a restart (epoch {epoch})"
        return None

    def commit(self, key: str, msg: Message) -> None:
        """Record ``msg`` as the last one of its node and key (a new epoch retires the old).

        Parameters
        ----------
        key : str
            The key expression it arrived on.
        msg : Message
            The accepted message.
        """
        k = (msg.node, key)
        last = self._last.get(k)
        if last is None and len(self._last) >= self.max_entries:
            return
        if last is not None and last[0] != msg.epoch:
            retired = self._retired.setdefault(k, OrderedDict())
            retired[last[0]] = None
            retired.pop(msg.epoch, None)
            while len(retired) > self.max_retired:
                retired.popitem(last=False)
        self._last[k] = (msg.epoch, msg.seq)

    def accept(self, key: str, msg: Message) -> bool:
        """Whether ``msg`` is new (and record it); a rejection changes nothing but the counter.

        Parameters
        ----------
        key : str
            The key expression it arrived on.
        msg : Message
            The decoded message.

        Returns
        -------
        bool
            True when it is new (and now recorded).
        """
        if self.verdict(key, msg) is not None:
            self.rejected += 1
            return False
        self.commit(key, msg)
        return True

    def __len__(self) -> int:
        return len(self._last)
