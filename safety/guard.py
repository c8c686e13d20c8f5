"""The safety guard: a pure decision from a request, the guard state, the limits and the time.

:func:`check` is the only place that builds a :class:`~safety.command.SafeStimCommand`
(besides :func:`zero`, which builds the all-off command). It never raises on bad input: a
malformed request is *rejected* (zero output, with the reason), a request beyond a limit is
*clamped* (with the reason, the limit and the value), and the new guard state is returned
for the caller to commit.

Rules (``domain.md`` section 5, ``docs/limits.md``):

- Every channel's *set-point* (its level when on) rises at most ``slew_up_mA_per_s`` and
  ``slew_up_us_per_s``; decreases take effect at once. Slew credit comes from the time
  between guard steps, at most ``ramp_credit_max_s`` per step.
- *Pattern gating* (a channel switching on inside a revolution) is not a set-point change:
  the channel comes on at the set-point over ``gating_ramp_pulses`` pulses (1/3, 2/3, full).
- Caps: channel cap and device cap, pulse-width range, charge per phase.
- A continuous burst reaching ``burst_max_s``, a duty cycle above ``duty_max`` over
  ``duty_window_s``, or a stall (|cadence| below ``stall_cadence_rpm`` for ``stall_time_s``
  once the crank has moved) forces that channel off for ``forced_rest_s`` and resets its
  set-point to zero.
- Not running, a missing request or a stale one: zero output. NaN, infinite, negative,
  unknown or repeated channels, or a frequency out of range: the whole request is rejected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum

from safety.command import ChannelOutput, ChannelRequest, SafeStimCommand, StimRequest, _build
from safety.limits import N_CHANNELS, StimLimits, is_finite_number

__all__ = ["ChannelState", "Decision", "Finding", "GuardState", "Verdict", "check", "check_pulse",
           "zero"]

_RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


class Verdict(Enum):
    """Outcome of a guard decision."""

    ALLOW = "allow"
    CLAMP = "clamp"
    REJECT = "reject"


@dataclass(frozen=True)
class Finding:
    """Why a request was clamped or rejected: the reason, the channel, the limit, the value."""

    reason: str
    ch: int | None = None
    limit: float | None = None
    value: float | None = None

    @property
    def key(self) -> tuple[str, int | None]:
        """Identity of the condition (reason and channel), for start/end journaling."""
        return (self.reason, self.ch)


@dataclass(frozen=True)
class ChannelState:
    """Memory of one channel between guard steps."""

    envelope_mA: float = 0.0
    target_mA: float = 0.0
    pw_envelope_us: float = 0.0
    run_start_ns: int | None = None
    on_steps: int = 0
    rest_until_ns: int | None = None
    stall_since_ns: int | None = None
    runs: tuple[tuple[int, int], ...] = ()

    def stopped(self) -> ChannelState:
        """Return this channel off, with its set-point reset (the next start ramps from 0)."""
        # built directly (not dataclasses.replace): this runs on every stop, under the lock
        return ChannelState(rest_until_ns=self.rest_until_ns, runs=self.runs)

    def off(self) -> ChannelState:
        """Return this channel off for this step, keeping its set-point."""
        return replace(self, run_start_ns=None, on_steps=0, stall_since_ns=None)


@dataclass(frozen=True)
class GuardState:
    """Memory of the guard between steps (commit the one a decision returns)."""

    channels: tuple[ChannelState, ...] = (ChannelState(),) * N_CHANNELS
    last_t_ns: int | None = None
    moved: bool = False

    def stopped(self, t_ns: int) -> GuardState:
        """Return the state after a stop or a phase change at ``t_ns``: all off, set-points 0.

        Slew credit restarts from ``t_ns``. Forced rests and the duty-cycle history are kept:
        they protect the muscle, not the session.

        Parameters
        ----------
        t_ns : int
            Monotonic time of the stop [ns].

        Returns
        -------
        GuardState
            The new state (the old one is unchanged: states are immutable).
        """
        return GuardState(channels=tuple(c.stopped() for c in self.channels), last_t_ns=t_ns,
                          moved=False)


@dataclass(frozen=True)
class Decision:
    """The guard's answer: the safe command, the verdict, the findings and the new state."""

    command: SafeStimCommand
    verdict: Verdict
    findings: tuple[Finding, ...]
    state: GuardState


def zero(t_ns: int, frequency_hz: float = 0.0) -> SafeStimCommand:
    """Return the all-off command (always safe).

    Parameters
    ----------
    t_ns : int
        Monotonic time of the command [ns].
    frequency_hz : float
        Stimulation frequency to carry [Hz] (0: none).

    Returns
    -------
    SafeStimCommand
        A sealed command with no channel on.
    """
    return _build(t_ns, frequency_hz, ())


def check(request: StimRequest | None, state: GuardState, limits: StimLimits, t_ns: int, *,
          running: bool, cadence_rad_s: float | None = None) -> Decision:
    """Decide what may be stimulated now.

    Parameters
    ----------
    request : StimRequest or None
        The wanted output; ``None`` when no request arrived (zero output).
    state : GuardState
        The state returned by the previous decision.
    limits : StimLimits
        The limits in force.
    t_ns : int
        Monotonic time of this step [ns].
    running : bool
        Whether the session phase is ``running`` (any other phase: zero output).
    cadence_rad_s : float or None
        Latest crank cadence [rad/s] for stall detection; ``None`` when unknown.

    Returns
    -------
    Decision
    """
    dt_s = _slew_credit_s(state.last_t_ns, t_ns, limits)
    if not running:
        asked = request is not None and any(_positive(c.amplitude_mA) for c in request.channels)
        idle = (Finding("not_running"),) if asked else ()
        return Decision(zero(t_ns), Verdict.CLAMP if idle else Verdict.ALLOW, idle,
                        state.stopped(t_ns))
    problem = _reject_reason(request, limits, t_ns)
    if problem is not None:
        new = replace(state, channels=tuple(c.off() for c in state.channels), last_t_ns=t_ns)
        return Decision(zero(t_ns), Verdict.REJECT, (problem,), new)
    assert request is not None
    moved = state.moved or (cadence_rad_s is not None
                            and abs(cadence_rad_s) * _RPM_PER_RAD_S >= limits.stall_cadence_rpm)
    slow = cadence_rad_s is None or abs(cadence_rad_s) * _RPM_PER_RAD_S < limits.stall_cadence_rpm
    wanted = {c.ch: c for c in request.channels if c.amplitude_mA > 0}
    period_ns = round(1e9 / request.frequency_hz)
    outputs: list[ChannelOutput] = []
    channels: list[ChannelState] = []
    findings: list[Finding] = []
    for ch in range(1, N_CHANNELS + 1):
        step = _ChannelStep(ch, limits, t_ns, dt_s, period_ns, stall_armed=moved and slow)
        cs, out = step.run(state.channels[ch - 1], wanted.get(ch))
        channels.append(cs)
        findings.extend(step.findings)
        if out is not None:
            outputs.append(out)
    command = _build(t_ns, request.frequency_hz, tuple(outputs))
    new_state = GuardState(tuple(channels), t_ns, moved)
    return Decision(command, Verdict.CLAMP if findings else Verdict.ALLOW, tuple(findings),
                    new_state)


def check_pulse(request: StimRequest | None, state: GuardState, limits: StimLimits,
                t_ns: int) -> Decision:
    """Decide one single pulse of one channel (the motor-threshold search).

    A single pulse is not a train: the gating ramp, the burst, duty and stall rules (which bound
    trains) do not apply, and the channel is off again after it. Everything else does: caps,
    pulse-width range, charge per phase, and the set-point slew between successive pulses
    (at most ``slew_up_mA_per_s x ramp_credit_max_s`` per pulse; a larger step is clamped and
    reported). A request with another number of channels than one is rejected.

    Parameters
    ----------
    request : StimRequest or None
        One channel's amplitude [mA] and pulse width [us] (None: nothing).
    state : GuardState
        The guard's state before this pulse.
    limits : StimLimits
        The limits to enforce.
    t_ns : int
        Monotonic time of the pulse [ns].

    Returns
    -------
    Decision
        The sealed command (zero if rejected), the new state and the verdicts (clamped or
        rejected, with reasons).
    """
    if request is None or len(request.channels) != 1:
        new = replace(state, channels=tuple(c.off() for c in state.channels), last_t_ns=t_ns)
        return Decision(zero(t_ns), Verdict.REJECT, (Finding("single_pulse_needs_one_channel"),),
                        new)
    ch = request.channels[0].ch
    primed = state
    if isinstance(ch, int) and 1 <= ch <= N_CHANNELS:
        chans = list(state.channels)
        chans[ch - 1] = replace(chans[ch - 1], on_steps=limits.gating_ramp_pulses,
                                run_start_ns=t_ns, stall_since_ns=None, runs=())
        primed = replace(state, channels=tuple(chans))
    d = check(request, primed, limits, t_ns, running=True, cadence_rad_s=None)
    after = replace(d.state, channels=tuple(c.off() for c in d.state.channels))
    return Decision(d.command, d.verdict, d.findings, after)


def _positive(x: float) -> bool:
    return isinstance(x, int | float) and math.isfinite(x) and x > 0


def _slew_credit_s(last_t_ns: int | None, t_ns: int, limits: StimLimits) -> float:
    if last_t_ns is None:
        return 0.0
    return min(max(0.0, (t_ns - last_t_ns) / 1e9), limits.ramp_credit_max_s)


def _reject_reason(request: StimRequest | None, limits: StimLimits, t_ns: int) -> Finding | None:
    if request is None:
        return Finding("missing")
    age_s = (t_ns - request.t_ns) / 1e9
    if age_s > limits.command_stale_s:
        return Finding("stale", None, limits.command_stale_s, age_s)
    if -age_s > limits.command_stale_s:
        return Finding("from_future", None, limits.command_stale_s, -age_s)
    f = request.frequency_hz
    if not (is_finite_number(f) and limits.frequency_min_hz <= f <= limits.frequency_max_hz):
        return Finding("frequency", None, limits.frequency_max_hz, _as_float(f))
    seen: set[int] = set()
    for c in request.channels:
        bad = _channel_problem(c, seen)
        if bad is not None:
            return bad
        seen.add(c.ch)
    return None


def _channel_problem(c: ChannelRequest, seen: set[int]) -> Finding | None:
    if isinstance(c.ch, bool) or not isinstance(c.ch, int) or not 1 <= c.ch <= N_CHANNELS:
        return Finding("bad_channel", None, N_CHANNELS, _as_float(c.ch))
    if c.ch in seen:
        return Finding("repeated_channel", c.ch)
    for name, v in (("amplitude", c.amplitude_mA), ("pulse_width", c.pulse_width_us)):
        if not is_finite_number(v):
            return Finding(f"{name}_not_finite", c.ch, None, _as_float(v))
        if v < 0:
            return Finding(f"{name}_negative", c.ch, 0.0, float(v))
    return None


def _as_float(v: object) -> float | None:
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None


class _ChannelStep:
    """One channel's decision at one step (a helper of :func:`check`)."""

    def __init__(self, ch: int, limits: StimLimits, t_ns: int, dt_s: float, period_ns: int, *,
                 stall_armed: bool) -> None:
        self.ch, self.lim, self.t, self.dt_s = ch, limits, t_ns, dt_s
        self.period_ns, self.stall_armed = period_ns, stall_armed
        self.findings: list[Finding] = []

    def note(self, reason: str, limit: float | None, value: float | None) -> None:
        self.findings.append(Finding(reason, self.ch, limit, value))

    def run(self, cs: ChannelState, req: ChannelRequest | None
            ) -> tuple[ChannelState, ChannelOutput | None]:
        lim, t = self.lim, self.t
        if cs.rest_until_ns is not None:
            if t < cs.rest_until_ns:
                if req is not None:
                    self.note("forced_rest", lim.forced_rest_s, (cs.rest_until_ns - t) / 1e9)
                return cs.stopped(), None
            cs = replace(cs, rest_until_ns=None)
        if req is None:
            rise = lim.slew_up_mA_per_s * self.dt_s
            return replace(cs.off(), envelope_mA=min(cs.target_mA, cs.envelope_mA + rise)), None
        return self._on(cs, req)

    def _on(self, cs: ChannelState, req: ChannelRequest
            ) -> tuple[ChannelState, ChannelOutput | None]:
        lim = self.lim
        level = req.amplitude_mA
        cap = min(lim.channel_cap(self.ch), lim.device_cap_mA)
        if level > cap:
            self.note("channel_cap", cap, level)
            level = cap
        pw = min(max(req.pulse_width_us, lim.pulse_width_min_us), lim.pulse_width_max_us)
        if pw != req.pulse_width_us:
            self.note("pulse_width", lim.pulse_width_max_us if pw < req.pulse_width_us
                      else lim.pulse_width_min_us, req.pulse_width_us)
        envelope = level if level <= cs.envelope_mA else min(
            level, cs.envelope_mA + lim.slew_up_mA_per_s * self.dt_s)
        if envelope < level:
            self.note("slew", lim.slew_up_mA_per_s, level)
        pwe = cs.pw_envelope_us or lim.pulse_width_min_us
        pwe = pw if pw <= pwe else min(pw, pwe + lim.slew_up_us_per_s * self.dt_s)
        if pwe < pw:
            self.note("slew_pulse_width", lim.slew_up_us_per_s, pw)
        amp_max = lim.charge_per_phase_max_uC * 1000.0 / pwe
        out_level = envelope
        if out_level > amp_max:
            self.note("charge", lim.charge_per_phase_max_uC, out_level * pwe / 1000.0)
            out_level = amp_max
        cs = replace(cs, envelope_mA=envelope, target_mA=level, pw_envelope_us=pwe)
        amp = out_level * min(1.0, (cs.on_steps + 1) / lim.gating_ramp_pulses)
        if amp <= 0:
            return cs.off(), None
        return self._time_limits(cs, ChannelOutput(self.ch, amp, pwe))

    def _time_limits(self, cs: ChannelState, out: ChannelOutput
                     ) -> tuple[ChannelState, ChannelOutput | None]:
        lim, t = self.lim, self.t
        start = cs.run_start_ns if cs.run_start_ns is not None else t
        if (t - start) / 1e9 >= lim.burst_max_s:
            return self._force_off(cs, "burst", lim.burst_max_s, (t - start) / 1e9)
        stall_since = None
        if self.stall_armed:
            stall_since = cs.stall_since_ns if cs.stall_since_ns is not None else t
            if (t - stall_since) / 1e9 >= lim.stall_time_s:
                return self._force_off(cs, "stall", lim.stall_time_s, (t - stall_since) / 1e9)
        runs = _runs_with(cs.runs, start, t, round(lim.duty_window_s * 1e9))
        on_s = _on_time_ns(runs, t, round(lim.duty_window_s * 1e9), self.period_ns) / 1e9
        if on_s > lim.duty_max * lim.duty_window_s:
            return self._force_off(cs, "duty", lim.duty_max, on_s / lim.duty_window_s)
        new = replace(cs, run_start_ns=start, on_steps=cs.on_steps + 1,
                      stall_since_ns=stall_since, runs=runs)
        return new, out

    def _force_off(self, cs: ChannelState, reason: str, limit: float, value: float
                   ) -> tuple[ChannelState, None]:
        self.note(reason, limit, value)
        rest_until = self.t + round(self.lim.forced_rest_s * 1e9)
        return replace(cs.stopped(), rest_until_ns=rest_until), None


def _runs_with(runs: tuple[tuple[int, int], ...], start: int, t: int, window_ns: int
               ) -> tuple[tuple[int, int], ...]:
    """Return the on-runs with this step added and runs older than the window dropped."""
    if runs and runs[-1][0] == start:
        runs = (*runs[:-1], (start, t))
    else:
        runs = (*runs, (start, t))
    return tuple(r for r in runs if r[1] + window_ns > t)


def _on_time_ns(runs: tuple[tuple[int, int], ...], t: int, window_ns: int, period_ns: int) -> int:
    """Return the on-time within (t - window, t], each on-step lasting one pulse period."""
    lo = t - window_ns
    return sum(max(0, min(e + period_ns, t + period_ns) - max(s, lo)) for s, e in runs)
