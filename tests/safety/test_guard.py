from __future__ import annotations

import math

import pytest

from safety.command import SafeStimCommand, verify
from safety.errors import SafetyViolation
from safety.guard import GuardState, Verdict, check, zero
from safety.limits import StimLimits

from .helpers import PERIOD_NS, req, run_steps

LIM = StimLimits()


def test_only_the_guard_builds_safe_commands() -> None:
    with pytest.raises(SafetyViolation, match=r"only be built by safety\.guard"):
        SafeStimCommand(0, 40.0, ())
    verify(zero(0), LIM)
    with pytest.raises(SafetyViolation, match="accept only SafeStimCommand"):
        verify(req(0, (1, 10.0, 300.0)), LIM)  # type: ignore[arg-type]


def test_the_seal_cannot_be_copied_or_forged() -> None:
    import copy
    import dataclasses
    import pickle

    from safety.command import ChannelOutput, is_sealed

    safe = zero(0, 40.0)
    assert is_sealed(safe)
    big = (ChannelOutput(1, 999.0, 500.0),)
    for attempt in (lambda: dataclasses.replace(safe, channels=big),
                    lambda: copy.copy(safe), lambda: copy.deepcopy(safe),
                    lambda: pickle.dumps(safe), lambda: SafeStimCommand(0, 40.0, big)):
        with pytest.raises(SafetyViolation):
            attempt()
    forged = object.__new__(SafeStimCommand)  # past __init__ by hand: still not the guard's
    for name, value in (("t_ns", 0), ("frequency_hz", 40.0), ("channels", big)):
        object.__setattr__(forged, name, value)
    assert not is_sealed(forged)
    with pytest.raises(SafetyViolation, match="accept only SafeStimCommand"):
        verify(forged, LIM)


def test_setpoint_ramps_at_the_slew_limit() -> None:
    decisions, _, _ = run_steps(200, ((1, 30.0, 300.0),), limits=LIM)
    amps = [d.command.amplitude(1) for d in decisions]
    # after the 3-pulse gating ramp, the set-point rises by <= 10 mA/s x 25 ms per step
    for k in range(4, len(amps)):
        assert amps[k] - amps[k - 1] <= LIM.slew_up_mA_per_s * PERIOD_NS / 1e9 + 1e-9
    assert amps[40] == pytest.approx(10.0, abs=0.3)
    assert max(amps) == pytest.approx(30.0)
    assert decisions[40].verdict is Verdict.CLAMP
    assert any(f.reason == "slew" for f in decisions[40].findings)


def test_decrease_takes_effect_at_once() -> None:
    lim = StimLimits(burst_max_s=30.0, duty_max=1.0)
    _, st, t = run_steps(160, ((1, 20.0, 300.0),), limits=lim)  # ramped up to 20 mA
    d = check(req(t + PERIOD_NS, (1, 5.0, 300.0)), st, lim, t + PERIOD_NS, running=True,
              cadence_rad_s=5.0)
    assert d.command.amplitude(1) == pytest.approx(5.0)


def test_gating_switches_on_with_a_three_pulse_ramp() -> None:
    lim = StimLimits(burst_max_s=30.0, duty_max=1.0)
    _, st, t = run_steps(200, ((1, 20.0, 300.0),), limits=lim)  # set-point at 20 mA
    # gate the channel off for 10 steps, then on again
    for _ in range(10):
        t += PERIOD_NS
        st = check(req(t), st, lim, t, running=True, cadence_rad_s=5.0).state
    amps = []
    for _ in range(4):
        t += PERIOD_NS
        d = check(req(t, (1, 20.0, 300.0)), st, lim, t, running=True, cadence_rad_s=5.0)
        st = d.state
        amps.append(d.command.amplitude(1))
    assert amps == pytest.approx([20 / 3, 40 / 3, 20.0, 20.0])


def test_channel_cap_and_charge() -> None:
    lim = StimLimits(channel_cap_mA=(40.0,) * 8, slew_up_mA_per_s=1000.0,
                     slew_up_us_per_s=10000.0)
    decisions, _, _ = run_steps(20, ((2, 90.0, 300.0),), limits=lim)
    assert decisions[-1].command.amplitude(2) == pytest.approx(40.0)
    assert {f.reason for f in decisions[-1].findings} == {"channel_cap"}
    lim = StimLimits(slew_up_mA_per_s=1000.0, slew_up_us_per_s=10000.0)
    decisions, _, _ = run_steps(20, ((3, 100.0, 500.0),), limits=lim)
    out = decisions[-1].command.channels[0]
    assert out.amplitude_mA * out.pulse_width_us / 1000 <= 45.0 + 1e-9
    assert "charge" in {f.reason for f in decisions[-1].findings}


def test_pulse_width_clamped_into_range() -> None:
    decisions, _, _ = run_steps(80, ((1, 10.0, 900.0),), limits=LIM)
    assert decisions[-1].command.channels[0].pulse_width_us == 500.0
    assert "pulse_width" in {f.reason for f in decisions[-1].findings}
    decisions, _, _ = run_steps(10, ((1, 10.0, 5.0),), limits=LIM)
    assert decisions[-1].command.channels[0].pulse_width_us == 20.0


def test_burst_forces_rest() -> None:
    decisions, _, _ = run_steps(400, ((1, 20.0, 300.0),), limits=LIM)
    on = [d.command.amplitude(1) > 0 for d in decisions]
    first_off = on.index(False, 1)
    assert first_off * PERIOD_NS / 1e9 == pytest.approx(LIM.burst_max_s, abs=0.026)
    rest_steps = round(LIM.forced_rest_s * 1e9 / PERIOD_NS)
    assert not any(on[first_off: first_off + rest_steps])
    assert on[first_off + rest_steps]
    assert decisions[first_off].findings[0].reason == "burst"
    # after the rest the set-point ramps again from zero
    assert decisions[first_off + rest_steps].command.amplitude(1) < 1.0


def test_stall_stops_a_channel_once_the_crank_moved() -> None:
    lim = StimLimits(burst_max_s=10.0)
    _, st, t = run_steps(40, ((1, 20.0, 300.0),), limits=lim, cadence=5.0)  # moving
    decisions, _, _ = run_steps(120, ((1, 20.0, 300.0),), limits=lim, state=st,
                                t0_ns=t + PERIOD_NS, cadence=0.1)  # stalled
    on = [d.command.amplitude(1) > 0 for d in decisions]
    stop = on.index(False)
    assert stop * PERIOD_NS / 1e9 == pytest.approx(lim.stall_time_s, abs=0.026)
    assert decisions[stop].findings[0].reason == "stall"


def test_stall_not_armed_at_start_from_rest() -> None:
    lim = StimLimits(burst_max_s=10.0)
    decisions, _, _ = run_steps(120, ((1, 20.0, 300.0),), limits=lim, cadence=0.0)
    assert all(d.command.amplitude(1) > 0 for d in decisions[1:])


def test_duty_cycle() -> None:
    lim = StimLimits(burst_max_s=2.9)
    # 2.8 s on, 0.2 s off, repeated: 93 % duty -> forced off by the duty limit
    st, t, reasons = GuardState(), 0, []
    for k in range(800):
        t = k * PERIOD_NS
        on = (k % 120) < 112
        d = check(req(t, *(((1, 20.0, 300.0),) if on else ())), st, lim, t, running=True,
                  cadence_rad_s=5.0)
        st = d.state
        reasons += [f.reason for f in d.findings]
    assert "duty" in reasons


@pytest.mark.parametrize("bad", [
    req(0, (1, math.nan, 300.0)), req(0, (1, 10.0, math.inf)), req(0, (1, -1.0, 300.0)),
    req(0, (9, 10.0, 300.0)), req(0, (0, 10.0, 300.0)), req(0, (1, 10.0, 300.0), (1, 5.0, 300.0)),
    req(0, (1, 10.0, 300.0), freq=80.0), req(0, (1, 10.0, 300.0), freq=math.nan),
])
def test_bad_requests_are_rejected_with_zero_output(bad: object) -> None:
    _, st, t = run_steps(100, ((1, 20.0, 300.0),), limits=LIM)
    shifted = type(bad)(t, bad.frequency_hz, bad.channels)  # type: ignore[attr-defined]
    d = check(shifted, st, LIM, t, running=True, cadence_rad_s=5.0)
    assert d.verdict is Verdict.REJECT
    assert d.command.is_zero


def test_stale_and_missing_requests_give_zero() -> None:
    _, st, t = run_steps(100, ((1, 20.0, 300.0),), limits=LIM)
    old = req(t - 200_000_000, (1, 20.0, 300.0))
    d = check(old, st, LIM, t, running=True, cadence_rad_s=5.0)
    assert d.command.is_zero and d.findings[0].reason == "stale"
    d = check(None, st, LIM, t, running=True, cadence_rad_s=5.0)
    assert d.command.is_zero and d.findings[0].reason == "missing"


def test_not_running_gives_zero_and_resets_the_setpoint() -> None:
    _, st, t = run_steps(100, ((1, 20.0, 300.0),), limits=LIM)
    d = check(req(t, (1, 20.0, 300.0)), st, LIM, t, running=False)
    assert d.command.is_zero and d.findings[0].reason == "not_running"
    assert all(c.envelope_mA == 0 for c in d.state.channels)


def test_clock_jump_buys_no_ramp() -> None:
    _, st, t = run_steps(3, ((1, 50.0, 300.0),), limits=LIM)
    t2 = t + 60_000_000_000  # the clock jumps a minute
    d = check(req(t2, (1, 50.0, 300.0)), st, LIM, t2, running=True, cadence_rad_s=5.0)
    assert d.command.amplitude(1) <= LIM.slew_up_mA_per_s * (3 * PERIOD_NS / 1e9
                                                             + LIM.ramp_credit_max_s) + 1e-9
