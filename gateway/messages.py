"""Versioned zenoh payloads of ``contracts.md``: frozen dataclasses with to_bytes / from_bytes.

Every payload is a JSON object (UTF-8) with ``v`` (= 1), ``node``, ``epoch`` and ``seq``.
:func:`decode` rejects, with :class:`MessageError`, anything that does not parse, has another
``v``, lacks a field, holds a wrong type or a non-finite number (JSON's NaN/Infinity included);
fields it does not know are ignored. :class:`SeqTracker` rejects a ``seq`` not above the last
one of the same node, epoch and key, accepts a new epoch (a restart), and leaves its state
untouched by a rejected message.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, TypeVar

from safety.errors import MessageError

__all__ = [
    "VERSION",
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
        return json.dumps({"v": VERSION, **asdict(self)}, allow_nan=False,
                          separators=(",", ":")).encode()

    @classmethod
    def from_bytes(cls: type[M], payload: bytes) -> M:
        """Parse and validate; raise :class:`MessageError` if invalid."""
        return decode(cls, payload)

    def validate(self) -> None:
        """Type-specific checks (subclasses extend)."""


def decode(cls: type[M], payload: bytes) -> M:
    """Parse ``payload`` as a ``cls`` message (see the module docstring)."""
    try:
        obj = json.loads(payload.decode("utf-8"), parse_constant=_no_constants)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise MessageError(f"{cls.KIND}: payload is not JSON: {err}") from err
    if not isinstance(obj, dict):
        raise MessageError(f"{cls.KIND}: payload is not a JSON object")
    if obj.get("v") != VERSION:
        raise MessageError(f"{cls.KIND}: unknown version v={obj.get('v')!r} (expected {VERSION})")
    values: dict[str, Any] = {}
    for f in fields(cls):
        if f.name not in obj:
            raise MessageError(f"{cls.KIND}: missing field {f.name!r}")
        values[f.name] = _coerce(cls.KIND, f.name, f.type, obj[f.name])
    msg = cls(**values)
    msg.validate()
    return msg


def _coerce(kind: str, name: str, typ: Any, value: Any) -> Any:
    t = str(typ)
    optional = "None" in t
    if value is None:
        if optional:
            return None
        raise MessageError(f"{kind}: field {name!r} must not be null")
    if t.startswith("int"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageError(f"{kind}: field {name!r} must be an integer, got {value!r}")
        return value
    if t.startswith("float"):
        if isinstance(value, bool) or not isinstance(value, int | float) or \
                not math.isfinite(value):
            raise MessageError(f"{kind}: field {name!r} must be a finite number, got {value!r}")
        return float(value)
    if t.startswith("str"):
        if not isinstance(value, str):
            raise MessageError(f"{kind}: field {name!r} must be a string, got {value!r}")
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

    def validate(self) -> None:
        """Shapes and values: one finite row per label, equal lengths, rate 100 Hz-2 kHz."""
        if not (isinstance(self.labels, list) and all(isinstance(x, str) for x in self.labels)):
            raise MessageError("signal: labels must be a list of strings")
        if not isinstance(self.data, list) or len(self.data) != len(self.labels):
            raise MessageError(f"signal: {len(self.labels)} labels but "
                               f"{len(self.data) if isinstance(self.data, list) else '?'} rows")
        lengths = {len(r) if isinstance(r, list) else -1 for r in self.data}
        if len(lengths) > 1 or -1 in lengths:
            raise MessageError("signal: rows must be lists of equal length")
        for row in self.data:
            for x in row:
                if x is not None and (isinstance(x, bool) or not isinstance(x, int | float)
                                      or not math.isfinite(x)):
                    raise MessageError(f"signal: sample {x!r} is not a finite number or null")
        if not 1.0 <= self.fs_hz <= 100_000.0:
            raise MessageError(f"signal: fs_hz {self.fs_hz} out of range")


@dataclass(frozen=True)
class BciCommand(Message):
    """``cmd/bci``: a brain-switch event at stream time ``t_s``."""

    t_s: float
    kind: str
    KIND: ClassVar[str] = "cmd/bci"

    def validate(self) -> None:
        """Only ``kind: "switch"`` is defined."""
        if self.kind != "switch":
            raise MessageError(f"cmd/bci: unknown kind {self.kind!r} (allowed 'switch')")


DIRECTIONS = ("R", "UR", "U", "UL", "L", "DL", "D", "DR")


@dataclass(frozen=True)
class EogCommand(Message):
    """``cmd/eog``: a gaze command."""

    t_s: float
    onset_s: float
    direction: str
    size: str | None
    KIND: ClassVar[str] = "cmd/eog"

    def validate(self) -> None:
        """Direction in the 8 of contracts, size short/long or null."""
        if self.direction not in DIRECTIONS:
            raise MessageError(f"cmd/eog: direction {self.direction!r} not in {DIRECTIONS}")
        if self.size not in (None, "short", "long"):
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
    """``stim``: what reached the stimulator after the safety layer."""

    t_s: float
    frequency_hz: float
    channels: list[dict[str, Any]]
    KIND: ClassVar[str] = "stim"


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


class SeqTracker:
    """Accept each (node, epoch, key) message once, in increasing ``seq`` order."""

    def __init__(self) -> None:
        self._last: dict[tuple[str, str], tuple[int, int]] = {}
        self.rejected = 0

    def accept(self, key: str, msg: Message) -> bool:
        """Whether ``msg`` is new; a rejection changes nothing but the counter."""
        last = self._last.get((msg.node, key))
        if last is not None:
            epoch, seq = last
            if msg.epoch == epoch and msg.seq <= seq:
                self.rejected += 1
                return False
            if msg.epoch < epoch:
                self.rejected += 1
                return False
        self._last[(msg.node, key)] = (msg.epoch, msg.seq)
        return True
