"""The stimulation limits: one frozen, declarative table, loaded once and validated at start.

Every limit the safety layer enforces is a field of :class:`StimLimits`, declared once in
:data:`LIMIT_FIELDS` with its unit, default and source. The documentation table
(``docs/limits.md``) is generated from the same declaration by :func:`limits_markdown`, and a
test keeps the two equal, so the documented and the enforced limit cannot disagree.

Sources (``domain.md`` section 5): IEC 60601-2-10 as quoted by manufacturers; the Hasomed
RehaStim2 / ScienceMode2 manual (0-130 mA, 20-500 us, 1.2 s watchdog); clinical FES-cycling
practice (100 mA, 300 us, 35-60 Hz); fesgate choices where no source gives a number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, TypeGuard

from safety.cli import read_toml_file
from safety.errors import ConfigError

__all__ = ["LIMIT_FIELDS", "N_CHANNELS", "LimitSpec", "StimLimits", "is_finite_number",
           "limits_markdown"]

N_CHANNELS = 8
"""Stimulation channels 1-8, as on the RehaStim2 front panel."""


def is_finite_number(v: object) -> TypeGuard[float]:
    """Return whether ``v`` is a finite int or float (``True``, ``"50"`` and NaN are not).

    Parameters
    ----------
    v : object
        A value from a file, a message or a caller.

    Returns
    -------
    bool
        True for a finite number.
    """
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class LimitSpec:
    """Declaration of one limit: name, unit, default and where the number comes from."""

    name: str
    unit: str
    default: float
    source: str
    meaning: str
    low: float = 0.0
    """Lowest value a limits file may set (inclusive)."""
    high: float = math.inf
    """Highest value a limits file may set (inclusive)."""
    range_source: str = ""
    """Why the safe range is what it is."""


LIMIT_FIELDS: tuple[LimitSpec, ...] = (
    LimitSpec("device_cap_mA", "mA", 130.0, "RehaStim2 manual: 0-130 mA",
              "highest current the device can deliver",
              low=1.0, high=130.0, range_source='RehaStim2 manual: 0-130 mA'),
    LimitSpec("channel_cap_mA", "mA", 100.0, "clinical practice (domain.md 5): 100 mA",
              "per-channel current cap (a number, or a list of 8); lower per patient in the "
              "profile",
              low=0.0, high=130.0, range_source='at most the device cap'),
    LimitSpec("pulse_width_min_us", "us", 20.0, "RehaStim2 manual: 20-500 us",
              "shortest pulse width",
              low=10.0, high=500.0, range_source='RehaStim2 manual: 20-500 us'),
    LimitSpec("pulse_width_max_us", "us", 500.0, "RehaStim2 manual: 20-500 us",
              "longest pulse width",
              low=20.0, high=500.0, range_source='RehaStim2 manual: 20-500 us'),
    LimitSpec("frequency_min_hz", "Hz", 10.0, "domain.md 5: 10-50 Hz", "lowest stimulation rate",
              low=1.0, high=100.0, range_source='domain.md 5: 10-50 Hz, room either side'),
    LimitSpec("frequency_max_hz", "Hz", 50.0, "domain.md 5: 10-50 Hz", "highest stimulation rate",
              low=1.0, high=100.0, range_source='domain.md 5: 10-50 Hz, room either side'),
    LimitSpec("charge_per_phase_max_uC", "uC", 45.0, "domain.md 5: 100 mA x 450 us",
              "charge of one phase (amplitude x pulse width)",
              low=1.0, high=65.0, range_source="65 uC = 130 mA x 500 us, the device's most"),
    LimitSpec("slew_up_mA_per_s", "mA/s", 10.0, "domain.md 5: set-point slew <= 10 mA/s upwards",
              "fastest increase of a channel's set-point; decreases take effect at once",
              low=0.5, high=20.0, range_source='domain.md 5: <= 10 mA/s; at most twice that'),
    LimitSpec("slew_up_us_per_s", "us/s", 500.0, "fesgate choice: 20 -> 300 us in 0.56 s",
              "fastest increase of a channel's pulse width; decreases at once",
              low=10.0, high=1000.0, range_source='20 -> 500 us in no less than 0.5 s'),
    LimitSpec("ramp_credit_max_s", "s", 0.1, "fesgate choice: 4 control periods at 40 Hz",
              "longest gap between guard steps that earns slew credit (a stalled or jumping "
              "clock cannot buy a step)",
              low=0.005, high=0.2, range_source='at most 8 control periods at 40 Hz'),
    LimitSpec("gating_ramp_pulses", "pulses", 3.0, "domain.md 5: RehaStim2 ramps over 3 pulses",
              "pulses over which a gated channel switches on (1/3, 2/3, full)",
              low=1.0, high=10.0, range_source="RehaStim2: 3 pulses; 10 at 50 Hz is 0.2 s"),
    LimitSpec("burst_max_s", "s", 3.0, "domain.md 5: covers start-up from rest",
              "longest continuous burst of one channel",
              low=0.5, high=5.0, range_source="domain.md 5: 3 s; 100 deg at 10 rpm is 1.7 s"),
    LimitSpec("stall_cadence_rpm", "rpm", 5.0, "domain.md 5: |cadence| < 5 rpm",
              "cadence below which a stimulating channel counts as stalled",
              low=1.0, high=15.0, range_source='domain.md 5: 5 rpm; below the slowest pedalling'),
    LimitSpec("stall_time_s", "s", 2.0, "domain.md 5: stalled for 2 s stops that channel",
              "stall time that forces a channel off (armed once the crank has moved)",
              low=0.5, high=5.0, range_source='domain.md 5: 2 s'),
    LimitSpec("forced_rest_s", "s", 5.0, "domain.md 5: minimum rest after a forced stop",
              "rest of a channel after a forced stop (burst, duty, stall)",
              low=5.0, high=120.0, range_source='domain.md 5: a minimum rest of 5 s'),
    LimitSpec("duty_max", "1", 0.7, "domain.md 5: <= 70 % per channel", "highest duty cycle",
              low=0.05, high=1.0, range_source='domain.md 5: <= 70 %'),
    LimitSpec("duty_window_s", "s", 10.0, "domain.md 5: over 10 s", "window of the duty cycle",
              low=2.0, high=60.0, range_source='domain.md 5: 10 s'),
    LimitSpec("command_stale_s", "s", 0.1, "domain.md 5: older than a few control periods",
              "age after which a stimulation request is stale (zero output)",
              low=0.01, high=0.25, range_source='a few control periods (design.md)'),
    LimitSpec("crank_stale_s", "s", 0.2, "domain.md 5 / design.md: 200 ms",
              "age after which crank state is stale (pause)",
              low=0.04, high=0.5, range_source='design.md: 200 ms; 0.5 s is 144 deg at 48 rpm'),
    LimitSpec("heartbeat_period_s", "s", 0.25, "contracts.md: hb/<node> at 4 Hz",
              "heartbeat period of every node",
              low=0.05, high=1.0, range_source='contracts.md: 4 Hz'),
    LimitSpec("heartbeat_timeout_s", "s", 1.0, "domain.md 5: heartbeat silence 1 s",
              "silence after which a required node counts as silent (pause)",
              low=0.2, high=3.0, range_source='domain.md 5: 1 s of silence'),
    LimitSpec("link_ack_timeout_s", "s", 0.1, "ScienceMode2: acks within 100 ms",
              "response bound of the stimulator link",
              low=0.005, high=0.5, range_source='ScienceMode2: acks within 100 ms'),
    LimitSpec("device_watchdog_s", "s", 1.2, "ScienceMode2: 1.2 s device watchdog",
              "device stops by itself after this silence",
              low=0.2, high=2.0, range_source='ScienceMode2: 1.2 s'),
    LimitSpec("keepalive_period_s", "s", 0.3, "fesgate choice: 4 keep-alives per device watchdog",
              "keep-alive period of the link while the gateway is healthy",
              low=0.02, high=1.0, range_source='well inside the device watchdog'),
    LimitSpec("loop_watchdog_s", "s", 0.25, "fesgate choice: 10 control periods at 40 Hz",
              "control-loop overrun that latches estop",
              low=0.05, high=0.5, range_source='design.md: 10 control periods at 40 Hz'),
)

_SPEC = {s.name: s for s in LIMIT_FIELDS}
_D = {s.name: s.default for s in LIMIT_FIELDS}
"""Every default, written once: in :data:`LIMIT_FIELDS` (the dataclass takes them from here)."""


@dataclass(frozen=True)
class StimLimits:
    """The limits the safety guard and the links enforce (units in the field names).

    Build with defaults (``StimLimits()``), from a TOML file (:meth:`from_toml`) or from a
    mapping (:meth:`from_mapping`); every construction is validated (:class:`ConfigError`).
    """

    device_cap_mA: float = _D["device_cap_mA"]
    channel_cap_mA: tuple[float, ...] = (_D["channel_cap_mA"],) * N_CHANNELS
    pulse_width_min_us: float = _D["pulse_width_min_us"]
    pulse_width_max_us: float = _D["pulse_width_max_us"]
    frequency_min_hz: float = _D["frequency_min_hz"]
    frequency_max_hz: float = _D["frequency_max_hz"]
    charge_per_phase_max_uC: float = _D["charge_per_phase_max_uC"]
    slew_up_mA_per_s: float = _D["slew_up_mA_per_s"]
    slew_up_us_per_s: float = _D["slew_up_us_per_s"]
    ramp_credit_max_s: float = _D["ramp_credit_max_s"]
    gating_ramp_pulses: int = int(_D["gating_ramp_pulses"])
    burst_max_s: float = _D["burst_max_s"]
    stall_cadence_rpm: float = _D["stall_cadence_rpm"]
    stall_time_s: float = _D["stall_time_s"]
    forced_rest_s: float = _D["forced_rest_s"]
    duty_max: float = _D["duty_max"]
    duty_window_s: float = _D["duty_window_s"]
    command_stale_s: float = _D["command_stale_s"]
    crank_stale_s: float = _D["crank_stale_s"]
    heartbeat_period_s: float = _D["heartbeat_period_s"]
    heartbeat_timeout_s: float = _D["heartbeat_timeout_s"]
    link_ack_timeout_s: float = _D["link_ack_timeout_s"]
    device_watchdog_s: float = _D["device_watchdog_s"]
    keepalive_period_s: float = _D["keepalive_period_s"]
    loop_watchdog_s: float = _D["loop_watchdog_s"]

    def __post_init__(self) -> None:
        raw: object = self.channel_cap_mA
        items: tuple[object, ...] = tuple(raw) if isinstance(raw, list | tuple) else (raw,)
        numbers = tuple(float(v) for v in items if is_finite_number(v))  # not "50", not true
        if len(numbers) != len(items):
            raise ConfigError(f"limit channel_cap_mA must be a finite number or a list of "
                              f"{N_CHANNELS} of them, got {raw!r}")
        caps = numbers if isinstance(raw, list | tuple) else numbers * N_CHANNELS
        object.__setattr__(self, "channel_cap_mA", caps)
        ramp = self.gating_ramp_pulses
        if isinstance(ramp, bool) or not isinstance(ramp, int):
            raise ConfigError(f"limit gating_ramp_pulses must be a whole number, got {ramp!r}")
        for f in fields(self):
            values = caps if f.name == "channel_cap_mA" else (getattr(self, f.name),)
            for v in values:
                if not is_finite_number(v):
                    raise ConfigError(f"limit {f.name} must be a finite number, got {v!r}")
                if v < 0:
                    raise ConfigError(f"limit {f.name} must not be negative, got {v}")
        self._check_relations(caps)

    def _check_relations(self, caps: tuple[float, ...]) -> None:
        def need(ok: bool, text: str) -> None:
            if not ok:
                raise ConfigError(f"invalid limits: {text}")

        need(len(caps) == N_CHANNELS, f"channel_cap_mA needs {N_CHANNELS} values, got {len(caps)}")
        need(0 < self.device_cap_mA <= 130.0, f"device_cap_mA {self.device_cap_mA} not in (0, 130]")
        for ch, cap in enumerate(caps, start=1):
            need(cap <= self.device_cap_mA,
                 f"channel {ch} cap {cap} mA above device cap {self.device_cap_mA} mA")
        need(0 < self.pulse_width_min_us <= self.pulse_width_max_us <= 500.0,
             "need 0 < pulse_width_min_us <= pulse_width_max_us <= 500")
        need(0 < self.frequency_min_hz <= self.frequency_max_hz <= 100.0,
             "need 0 < frequency_min_hz <= frequency_max_hz <= 100")
        need(0 < self.charge_per_phase_max_uC <= 65.0,
             "charge_per_phase_max_uC must be in (0, 65] (65 uC = 130 mA x 500 us)")
        need(self.slew_up_mA_per_s > 0 and self.slew_up_us_per_s > 0, "slew limits must be > 0")
        need(self.gating_ramp_pulses >= 1, "gating_ramp_pulses must be >= 1")
        need(0 < self.duty_max <= 1.0, "duty_max must be in (0, 1]")
        need(self.burst_max_s > 0 and self.duty_window_s > 0, "burst and duty window must be > 0")
        need(self.heartbeat_period_s < self.heartbeat_timeout_s,
             "heartbeat_period_s must be shorter than heartbeat_timeout_s")
        need(self.keepalive_period_s < self.device_watchdog_s / 2,
             "keepalive_period_s must be well inside device_watchdog_s (< half)")
        need(self.command_stale_s > 0 and self.crank_stale_s > 0, "stale timeouts must be > 0")

    def channel_cap(self, ch: int) -> float:
        """Return the current cap [mA] of channel ``ch`` (1-8).

        Parameters
        ----------
        ch : int
            Channel number, 1-8.

        Returns
        -------
        float
            The smaller of the channel's own cap and the global amplitude cap [mA].
        """
        return self.channel_cap_mA[ch - 1]

    def check_ranges(self) -> StimLimits:
        """Refuse a value outside its safe range (:data:`LIMIT_FIELDS`); return ``self``.

        Every limits file and mapping is checked (:meth:`from_mapping`), and so is every
        session of the gateway. Built directly, limits may leave the ranges: unit tests and
        benchmarks isolate one rule that way; no session accepts them.
        """
        for spec in LIMIT_FIELDS:
            value = getattr(self, spec.name)
            for v in value if isinstance(value, tuple) else (value,):
                if not spec.low <= v <= spec.high:
                    raise ConfigError(
                        f"limit {spec.name} = {v:g} {spec.unit} outside its safe range "
                        f"[{spec.low:g}, {spec.high:g}] ({spec.range_source}); is it in the "
                        "right unit?")
        return self

    @classmethod
    def from_mapping(cls, values: dict[str, Any]) -> StimLimits:
        """Build limits from a mapping; unknown keys and out-of-range values are an error.

        Parameters
        ----------
        values : dict
            Limit name -> value in the limit's unit (see :func:`limits_markdown`); missing names
            keep their defaults.

        Returns
        -------
        StimLimits
            The checked limits.
        """
        unknown = sorted(set(values) - set(_SPEC))
        if unknown:
            raise ConfigError(f"unknown limit(s) {unknown}; known: {sorted(_SPEC)}")
        try:
            return cls(**values).check_ranges()
        except TypeError as err:
            raise ConfigError(f"invalid limits: {err}") from err

    @classmethod
    def from_toml(cls, path: str | Path) -> StimLimits:
        """Load limits from a TOML file (keys at top level or in a ``[limits]`` table).

        Parameters
        ----------
        path : str or Path
            The TOML file.

        Returns
        -------
        StimLimits
            The checked limits.
        """
        p = Path(path)
        data = read_toml_file(p, "limits file")
        table = data.get("limits", data)
        try:
            return cls.from_mapping(dict(table))
        except ConfigError as err:
            raise ConfigError(f"{p}: {err}") from err

    def as_dict(self) -> dict[str, Any]:
        """Return the limits as a JSON-ready mapping (``status`` queries, journals)."""
        return {f.name: (list(getattr(self, f.name)) if f.name == "channel_cap_mA"
                         else getattr(self, f.name)) for f in fields(self)}


def limits_markdown(limits: StimLimits | None = None) -> str:
    """Return the Markdown table of every limit with its value, unit and source.

    Parameters
    ----------
    limits : StimLimits or None
        Values to show (default: the defaults).

    Returns
    -------
    str
        One row per limit: name, value, unit, safe range and source.
    """
    lim = limits or StimLimits()
    rows = ["| limit | value | unit | meaning | source | safe range (files) |",
            "|---|---|---|---|---|---|"]
    for spec in LIMIT_FIELDS:
        value = getattr(lim, spec.name)
        if spec.name == "channel_cap_mA":
            shown = f"{value[0]:g}" if len(set(value)) == 1 else ", ".join(f"{v:g}" for v in value)
        else:
            shown = f"{value:g}"
        rows.append(f"| `{spec.name}` | {shown} | {spec.unit} | {spec.meaning} | {spec.source} "
                    f"| {spec.low:g}-{spec.high:g} ({spec.range_source}) |")
    return "\n".join(rows) + "\n"


def _check_declaration() -> None:
    """Fail at import if a field of the dataclass is not declared (or the other way round).

    The defaults need no check: the dataclass takes them from the declaration.
    """
    names = [f.name for f in fields(StimLimits)]
    if names != [s.name for s in LIMIT_FIELDS]:
        raise RuntimeError("LIMIT_FIELDS and StimLimits fields differ")
    StimLimits().check_ranges()  # the declared defaults lie in their own safe ranges


_check_declaration()
