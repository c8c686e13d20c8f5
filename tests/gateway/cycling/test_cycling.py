"""Crank-angle patterns, the profile's mapping to mA and us, and the controllers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from gateway.cycling.controllers import Mode, OpenLoop, RiseCycling
from gateway.cycling.pattern import Arc, StimPattern, in_arc
from gateway.cycling.registry import ControllerContext, make_controller
from gateway.cycling.rise import RiseController
from gateway.profile import StimProfile
from safety.errors import ConfigError
from safety.limits import StimLimits
from tests.gateway.helpers import EXAMPLES


def test_arcs_wrap_through_zero() -> None:
    arc = Arc(300.0, 60.0)
    deg = np.array([299.0, 300.0, 359.0, 0.0, 59.0, 60.0, 180.0])
    assert arc.contains(np.radians(deg)).tolist() == [False, True, True, True, True, False,
                                                      False]
    assert arc.width_deg == 120.0 and not Arc(10.0, 10.0).contains(0.2)


@given(st.floats(0, 360), st.floats(0, 360), st.floats(-20, 20))
def test_arc_membership_is_periodic(on: float, off: float, angle: float) -> None:
    a, b = math.radians(on), math.radians(off)
    for edge in (a, b):  # away from the edges, where rounding decides
        assume(abs(math.remainder(angle - edge, 2 * math.pi)) > 1e-6)
    assert in_arc(angle, a, b) == in_arc(angle + 2 * math.pi, a, b)


def test_example_arcs_are_the_plant_models() -> None:
    """examples/profile.toml holds the arcs of plant_sim's muscle groups (within 10 deg)."""
    from plant_sim.muscles import GROUPS, activation_pattern
    from plant_sim.params import BodyParams

    prof = StimProfile.from_toml(EXAMPLES / "profile.toml", StimLimits())
    q = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    chi = activation_pattern(q, BodyParams())
    names = {"Glut": "gluteus", "Ham": "hamstrings", "Gast": "gastrocnemius",
             "Quad": "quadriceps"}
    for c in prof.channels.values():
        leg = 0 if c.muscle.endswith("_R") else 1
        group = next(g for g in GROUPS if c.muscle.startswith(names[g]))
        model = chi[leg, GROUPS.index(group)] > 0.25
        ours = c.arc.contains(q)
        assert np.mean(model != ours) <= 10 / 360 * 2, c.muscle  # both edges within 10 deg


def test_profile_maps_intensity_to_current() -> None:
    prof = StimProfile.from_toml(EXAMPLES / "profile.toml", StimLimits())
    req = prof.request(5, {1: 0.0, 2: 0.5, 3: 1.0, 4: 2.0})
    assert [(c.ch, c.amplitude_mA, c.pulse_width_us) for c in req.channels] == [
        (2, 40.0, 300.0), (3, 60.0, 300.0), (4, 60.0, 300.0)]
    assert req.frequency_hz == 40 and req.t_ns == 5


def test_profile_errors() -> None:
    good = {"muscle": "q", "threshold_mA": 10, "max_mA": 30, "pulse_width_us": 200,
            "on_deg": 0, "off_deg": 90}
    lim = StimLimits()
    for bad, match in [({"9": good}, "not 1-8"), ({"1": {**good, "max_mA": 5}}, "threshold"),
                       ({"1": {**good, "colour": 1}}, "unknown"),
                       ({"1": {**good, "pulse_width_us": 5}}, "pulse_width"),
                       ({"1": {**good, "max_mA": float("nan")}}, "finite")]:
        with pytest.raises(ConfigError, match=match):
            StimProfile.from_mapping({"channels": bad}, lim)


def test_rise_with_zero_start_is_the_seed_law() -> None:
    a, b = RiseController(), RiseController(start_rad_s=0.0)
    for k in range(50):
        t = k * 0.025
        assert a.step(t, -0.1 * t, -0.3, 0.025) == b.step(t, -0.1 * t, -0.3, 0.025)


def test_rise_cycling_unwraps_and_caps_at_the_intensity() -> None:
    ctrl = RiseCycling()
    mode = Mode("rise", 48.0, 0.3)
    ctrl.reset(0.0, 0.1, 0.0, mode)
    levels = []
    for k in range(1, 200):  # a crank that does not move: RISE pushes harder and harder
        levels.append(ctrl.step(k * 0.025, 0.1, 0.0, 0.025, mode))
    assert max(levels) == pytest.approx(0.3) and min(levels) >= 0.0
    q = RiseCycling()
    q.reset(0.0, 0.05, -5.0, mode)
    assert q._unwrap(2 * math.pi - 0.05) == pytest.approx(-0.05)  # forward through 0


def test_open_loop_and_registry() -> None:
    assert OpenLoop().step(0, 0, 0, 0.025, Mode("open_loop", 48, 0.7)) == 0.7
    ctx = ControllerContext(StimPattern({1: Arc(0.0, 180.0)}))
    assert isinstance(make_controller("rise", ctx), RiseCycling)
    with pytest.raises(ConfigError, match="unknown controller"):
        make_controller("lqr", ctx)
