"""Seed 002 (adaptive fuzzy, tracking differentiator, allocation) and seed 001 (cycle-to-cycle)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.cycling.c2c import C2CFuzzy, C2CPid, C2CSettings, mamdani_step
from gateway.cycling.controllers import Mode
from gateway.cycling.fuzzy import AdaptiveFuzzy, FuzzyCycling, TrackingDifferentiator, allocate
from gateway.cycling.pattern import Arc, StimPattern
from gateway.cycling.torque_map import TorqueMap

gains_st = st.lists(st.floats(-20, 20).filter(lambda g: abs(g) > 1e-3), min_size=2, max_size=8)


@given(st.floats(0, 40), gains_st)
@settings(max_examples=200)
def test_allocation_is_bounded_and_exact_when_feasible(u: float, gains: list[float]) -> None:
    g = np.array(gains)
    t = allocate(u, g, t_max=0.9)
    assert np.all(t >= 0) and np.all(t <= 0.9)
    cap = 0.9 * g.clip(0).sum()
    if u <= cap - 1e-6:  # feasible: the torque is produced exactly
        assert g @ t == pytest.approx(u, abs=1e-6)
    elif u >= cap + 1e-6:  # infeasible: every helping channel at its maximum
        assert np.allclose(t[g > 0], 0.9)


def test_allocation_is_the_min_norm_solution_without_clipping() -> None:
    g = np.array([2.0, 1.0, 0.5])
    t = allocate(1.0, g)
    assert np.allclose(t, g / (g @ g))  # eq. 29


def test_tracking_differentiator_follows_a_sine_and_its_rate() -> None:
    td, h = TrackingDifferentiator(r=400.0), 0.025
    errs = []
    for k in range(400):
        t = k * h
        x, dx, _ = td.update(math.sin(t), h)
        if t > 2:
            errs.append((abs(x - math.sin(t)), abs(dx - math.cos(t))))
    e = np.array(errs)
    assert e[:, 0].max() < 0.05 and e[:, 1].max() < 0.1


def test_adaptive_fuzzy_basis_and_direction() -> None:
    f = AdaptiveFuzzy()
    assert f.basis(0.2, -0.5).sum() == pytest.approx(1.0)
    assert f.basis(50.0, 50.0).sum() == pytest.approx(1.0)  # outside the universe: edge rules
    assert f.pb[0] > 0 and f.pb[1] > 0  # behind (e > 0) -> more torque
    taus = [f.step(0.3, 0.5, 0.025) for _ in range(40)]
    assert taus[-1] > taus[0] >= 0.0 and np.all(np.abs(f.w) <= f.g.w_max_Nm)


def test_fuzzy_cycling_pushes_only_forward_channels() -> None:
    tm = TorqueMap([1, 2, 3], np.array([[5.0] * 4, [-5.0] * 4, [0.0] * 4]))
    ctrl = FuzzyCycling(tm)
    mode = Mode("fuzzy", 30.0, 1.0)
    ctrl.reset(0.0, 0.0, 0.0, mode)
    out = {}
    for k in range(80):  # the crank does not move: it falls behind the reference
        out = ctrl.intensities(k * 0.025, 0.0, 0.0, 0.025, mode, StimPattern({}))
    assert out[1] > 0.1 and out[2] == 0.0 and out[3] == 0.0


def test_mamdani_tables() -> None:
    s = C2CSettings()
    p = s.singletons
    assert mamdani_step(0.0, 5.0, s, p) == pytest.approx(0.0)
    slow = mamdani_step(-6.0, 6.0, s, p)
    assert slow > 0 and mamdani_step(6.0, 6.0, s, p) == pytest.approx(-slow)  # symmetric
    assert mamdani_step(-6.0, 20.0, s, p) > slow  # larger desired range, larger step (Table 4)
    siso = C2CSettings(miso=False)
    assert 0 < mamdani_step(-3.0, 0.0, siso, p) < mamdani_step(-10.0, 0.0, siso, p)
    assert abs(mamdani_step(-100.0, 100.0, s, p)) <= s.step_max + 1e-12


def _drive(ctrl: C2CFuzzy | C2CPid, rpm: float, revs: int) -> None:
    mode = Mode("c2c", 30.0, 1.0)
    ctrl.reset(0.0, 0.0, 0.0, mode)
    cad = -rpm * 2 * math.pi / 60
    angle, t, dt = 0.0, 0.0, 0.025
    while ctrl.cycles < revs:
        ctrl.intensities(t, angle, cad, dt, mode, ctrl.pattern)
        angle = (angle + cad * dt) % (2 * math.pi)
        t += dt


def test_cycle_to_cycle_raises_a_slow_channel_once_per_revolution() -> None:
    pat = StimPattern({1: Arc(0.0, 180.0), 2: Arc(180.0, 360.0)})
    ctrl = C2CFuzzy(pat)
    _drive(ctrl, 20.0, 3)  # 10 rpm too slow for three revolutions
    levels = [c.levels for c in ctrl.ch.values()]
    assert all(len(lv) == 3 and lv[0] > 0 and lv[2] > lv[1] > lv[0] for lv in levels)


def test_fuzzy_model_weight() -> None:
    ctrl = C2CFuzzy(StimPattern({1: Arc(0.0, 180.0)}))
    ref = ctrl.s.sensitivity_ref_rpm
    assert ctrl._weight(0.1 * ref) == pytest.approx(1.0)
    assert ctrl._weight(ref) == pytest.approx(0.7)
    assert ctrl._weight(5 * ref) == pytest.approx(0.4)


def test_c2c_pid_is_eq_7() -> None:
    pid = C2CPid(StimPattern({1: Arc(0.0, 180.0)}), gain=0.01, z1=0.5, z2=0.2)
    c = pid.ch[1]
    c.errors = [-4.0, -2.0, -1.0]  # cadence - target of the last three cycles
    pid._correct(c, Mode(), 0.0)
    assert c.level == pytest.approx(0.01 * (1.0 - 0.7 * 2.0 + 0.1 * 4.0))


def test_the_stuck_crank_still_gets_corrections() -> None:
    """A cycle also ends after 1.5 nominal periods, so a standing start is corrected."""
    ctrl = C2CFuzzy(StimPattern({1: Arc(0.0, 360.0)}))
    mode = Mode("c2c", 30.0, 1.0)
    ctrl.reset(0.0, 1.0, 0.0, mode)
    for k in range(int(3 * 1.5 * 2.0 / 0.025) + 2):
        ctrl.intensities(k * 0.025, 1.0, 0.0, 0.025, mode, ctrl.pattern)
    assert ctrl.cycles >= 3 and ctrl.ch[1].level > 0.2
