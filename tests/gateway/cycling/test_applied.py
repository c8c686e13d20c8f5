"""Issue 20 items 1-2: controllers track what the safety guard applied; handover is bumpless."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.cycling.c2c import C2CFuzzy
from gateway.cycling.controllers import Mode, PidCadence, RiseCycling
from gateway.cycling.fuzzy import UNDER_THE_GUARD, AdaptiveFuzzy
from gateway.cycling.pattern import Arc, StimPattern
from gateway.profile import StimProfile
from plant_sim.closed_loop import LoopConfig, run_loop
from plant_sim.population import population
from safety.guard import GuardState, check
from safety.limits import StimLimits
from tests.gateway.helpers import EXAMPLES
from tests.gateway.service.test_session import Rig

LIMITS = StimLimits()
PROFILE = StimProfile.from_toml(EXAMPLES / "profile.toml", LIMITS)
MODE = Mode("rise", 30.0, 1.0)
FORWARD = -30.0 / 60.0 * 2 * math.pi  # 30 rpm [rad/s]


def _drive(ctrl: RiseCycling | PidCadence, seconds: float, *, applied: float | None,
           cadence_rad_s: float = FORWARD / 3) -> None:
    """Run a controller against a crank stuck at a third of the target; ``applied``: what the
    guard gives (None: nothing told back, the old behaviour)."""
    dt, angle = 0.025, 1.0
    pattern = StimPattern({c: p.arc for c, p in PROFILE.channels.items()})
    for k in range(round(seconds / dt)):
        angle = (angle + cadence_rad_s * dt) % (2 * math.pi)
        asked = ctrl.intensities(k * dt, angle, cadence_rad_s, dt, MODE, pattern)
        if applied is not None:
            ctrl.observe({ch: min(a, applied) for ch, a in asked.items()})


def test_profile_intensities_are_the_inverse_of_its_request() -> None:
    levels = {1: 0.25, 2: 1.0, 3: 0.0, 4: 0.6}
    fast = StimLimits(slew_up_mA_per_s=1e4, slew_up_us_per_s=1e5, gating_ramp_pulses=1)
    state = GuardState()
    for t_ns in (0, 25_000_000):  # the guard's first step has no period yet: zero
        d = check(PROFILE.request(t_ns, levels), state, fast, t_ns, running=True,
                  cadence_rad_s=FORWARD)
        state = d.state
    back = PROFILE.intensities_of(d.command)
    for ch in PROFILE.channels:
        assert back[ch] == pytest.approx(levels.get(ch, 0.0), abs=0.02)  # floor to whole mA/us
    state = GuardState()
    for t_ns in (0, 25_000_000):  # 25 ms of the 10 mA/s ramp: far below every threshold
        slow = check(PROFILE.request(t_ns, levels), state, LIMITS, t_ns, running=True,
                     cadence_rad_s=FORWARD)
        state = slow.state
    assert slow.command.channels  # stimulating, but below threshold: nothing recruited
    assert all(v == 0.0 for v in PROFILE.intensities_of(slow.command).values())


def test_rise_does_not_wind_up_against_an_output_that_never_comes() -> None:
    # the crank is held at a third of the target for 20 s and the guard gives nothing
    told, untold = RiseCycling(), RiseCycling()
    untold.tracking_s = 1e12  # the old law: no back-calculation at all
    for c in (told, untold):
        c.reset(0.0, 1.0, FORWARD / 3, MODE)
    _drive(told, 20.0, applied=0.0)
    _drive(untold, 20.0, applied=None)
    assert untold.last_input > 100 * 0.5  # the old law ran away (saturation is 0.5)
    assert 0 < told.last_input < 0.05 * untold.last_input  # bounded by the tracking


def test_pid_integral_stops_growing_while_the_guard_holds_the_level_back() -> None:
    told, untold = PidCadence(), PidCadence()
    _drive(told, 10.0, applied=0.0)
    _drive(untold, 10.0, applied=None)
    assert untold._integral > 5 * max(told._integral, 1e-9)


def test_rise_handover_keeps_its_input() -> None:
    c, dt, w = RiseCycling(), 0.025, FORWARD * 0.9  # slower than the target

    def angle(t: float) -> float:
        return (1.0 + w * t) % (2 * math.pi)

    c.reset(0.0, angle(0.0), w, MODE)
    levels = [c.step(k * dt, angle(k * dt), w, dt, MODE) for k in range(20)]
    t = 20 * dt
    c.handover(t, angle(t), w, MODE)
    after = c.step(t + dt, angle(t + dt), w, dt, MODE)
    assert 0.05 < levels[-1] < 1.0  # not saturated: a bump would show
    assert after == pytest.approx(levels[-1], abs=0.03)
    fresh = RiseCycling()  # a reset instead: the input starts again from nothing
    fresh.reset(t, angle(t), w, MODE)
    assert fresh.step(t + dt, angle(t + dt), w, dt, MODE) < 0.5 * levels[-1]


@pytest.mark.parametrize("subject", [0, 7, 15])
def test_rise_pedals_through_the_profile_and_the_guard(subject: int) -> None:
    # before issue 20 RISE stalled on 18 of 21 subjects here (4 rpm mean over the last 10 s)
    subj = population()[subject]
    res = run_loop(LoopConfig("rise", PROFILE, subj, duration_s=40.0, target_rpm=30.0))
    assert abs(res.summary()["cadence_mean_rpm_last_10s"] - 30.0) < 2.0


@pytest.mark.parametrize("subject", [4, 10])
def test_cycle_to_cycle_pid_pedals_the_subjects_it_stalled_on(subject: int) -> None:
    # with G = 0.006 the crank stalled after the start-up assist on these (and 6 more)
    subj = population()[subject]
    res = run_loop(LoopConfig("c2c_pid", PROFILE, subj, duration_s=40.0, target_rpm=30.0))
    assert abs(res.summary()["cadence_mean_rpm_last_10s"] - 30.0) < 3.0


def test_the_session_hands_the_applied_output_back_to_its_controller() -> None:
    r = Rig(start_policy="switch", controller="open_loop", intensity=1.0).armed()
    seen: list[dict[int, float]] = []
    inner = r.s._ctrl.observe
    r.s._ctrl.observe = lambda applied: (seen.append(dict(applied)), inner(applied))[1]
    r.s.switch(1.0)
    r.tick(240)
    assert len(seen) >= 200  # one per control step while running
    assert seen[-1] == PROFILE.intensities_of(r.sup.last_command)
    assert any(v > 0 for v in seen[-1].values()) or any(
        v > 0 for a in seen[-40:] for v in a.values())


def test_cycle_to_cycle_levels_stop_rising_when_the_guard_gives_less() -> None:
    pat = StimPattern({1: Arc(0.0, 180.0), 2: Arc(180.0, 360.0)})
    mode = Mode("c2c", 30.0, 1.0)
    runs = {}
    for name, cap in (("told", 0.0), ("untold", None)):
        ctrl = C2CFuzzy(pat)
        ctrl.reset(0.0, 0.0, 0.0, mode)
        cad, angle, t, dt = -20.0 * 2 * math.pi / 60, 0.0, 0.0, 0.025  # 10 rpm too slow
        while ctrl.cycles < 4:
            asked = ctrl.intensities(t, angle, cad, dt, mode, ctrl.pattern)
            if cap is not None:
                ctrl.observe({ch: min(a, cap) for ch, a in asked.items()})
            angle, t = (angle + cad * dt) % (2 * math.pi), t + dt
        runs[name] = [c.levels for c in ctrl.ch.values()]
    assert all(lv[3] > lv[1] for lv in runs["untold"])  # it keeps raising the level
    assert all(lv[3] == lv[1] for lv in runs["told"])  # nothing came: no further rise


@pytest.mark.parametrize("subject", [0, 7, 15])
def test_the_seed_002_fuzzy_pedals_under_the_guard_where_table_1_relays(subject: int) -> None:
    # before this, `fuzzy` ran Table 1's gains: its weights at +/- w_max within milliseconds,
    # intensities switching between 0 and t_max, 5-60 rpm (fresh RMS 15 rpm on the benchmark)
    subj = population()[subject]
    ours = run_loop(LoopConfig("fuzzy", PROFILE, subj, duration_s=40.0, target_rpm=30.0))
    seed = run_loop(LoopConfig("fuzzy_table1", PROFILE, subj, duration_s=40.0, target_rpm=30.0))
    s, t = ours.summary(), seed.summary()
    assert abs(s["cadence_mean_rpm_last_10s"] - 30.0) < 3.0, s
    assert s["cadence_rmse_rpm"] < 8.0 < t["cadence_rmse_rpm"], (s, t)


def test_the_fuzzy_rules_start_as_a_pd_and_adapt_slowly() -> None:
    f = AdaptiveFuzzy(UNDER_THE_GUARD)
    assert f.basis(0.0, 0.0) @ f.w == pytest.approx(0.0, abs=1e-12)  # symmetric rules
    behind = [float(f.basis(e, 0.0) @ f.w) for e in (0.1, 0.3, 0.6)]
    slowing = [float(f.basis(0.0, de) @ f.w) for de in (0.5, 1.0, 2.0)]
    assert 0 < behind[0] < behind[1] < behind[2] and 0 < slowing[0] < slowing[1] < slowing[2]
    w0 = f.w.copy()
    for _ in range(40):  # 1 s a third of a radian behind
        f.step(0.3, 0.0, 0.025)
    assert 0 < float(np.max(np.abs(f.w - w0))) < 0.5  # Table 1 would be at w_max already
    f.reset()
    assert np.array_equal(f.w, w0)
