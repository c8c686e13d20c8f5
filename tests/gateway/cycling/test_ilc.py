"""``pid_ilc``: per-channel levels learned from the repeating error of each revolution."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.cycling.controllers import RPM_PER_RAD_S, Mode
from gateway.cycling.ilc import OFFSET_MAX, PidChannelLearning
from gateway.cycling.pattern import Arc, StimPattern
from plant_sim.closed_loop import LoopConfig, run_loop
from plant_sim.identify_cli import example_profile, subject

HALVES = StimPattern({1: Arc(0.0, 180.0), 2: Arc(180.0, 360.0)})
MODE = Mode("pid_ilc", 30.0, 1.0)
DT_S = 0.025


def _pedal(ctrl: PidChannelLearning, revolutions: int, slow_in_first_half: bool) -> None:
    """Turn forward at about 30 rpm, 2 rpm slower in one half of the revolution."""
    angle, t = 0.0, 0.0
    ctrl.reset(t, angle, -30.0 / RPM_PER_RAD_S, MODE)
    for _ in range(round(revolutions * 2.0 / DT_S)):
        first = angle < math.pi
        rpm = 28.0 if first == slow_in_first_half else 32.0
        cadence = -rpm / RPM_PER_RAD_S
        ctrl.intensities(t, angle, cadence, DT_S, MODE, HALVES)
        angle = (angle + cadence * DT_S) % (2.0 * math.pi)
        t += DT_S


@pytest.mark.parametrize("slow_first", [True, False])
def test_the_channel_whose_arc_is_slow_gets_more_and_the_other_less(slow_first: bool) -> None:
    ctrl = PidChannelLearning(lead_s=0.0)
    _pedal(ctrl, 4, slow_first)
    more, less = (1, 2) if slow_first else (2, 1)
    assert ctrl.offsets[more] > 0.05 and ctrl.offsets[less] < -0.05
    assert ctrl.offsets[more] + ctrl.offsets[less] == pytest.approx(0.0, abs=1e-9)  # centred


QUARTERS = StimPattern({k + 1: Arc(90.0 * k, 90.0 * (k + 1)) for k in range(4)})


def test_the_lead_moves_the_correction_to_the_arc_before_the_error() -> None:
    """Slow in 0-90 deg; pedalling forward the angle falls, so 90-180 deg comes just before."""
    ctrl = PidChannelLearning(lead_s=0.5)  # a quarter revolution at 30 rpm
    angle, t = 0.0, 0.0
    ctrl.reset(t, angle, -30.0 / RPM_PER_RAD_S, MODE)
    for _ in range(round(4 * 2.0 / DT_S)):
        cadence = -(28.0 if angle < math.pi / 2 else 30.67) / RPM_PER_RAD_S
        ctrl.intensities(t, angle, cadence, DT_S, MODE, QUARTERS)
        angle = (angle + cadence * DT_S) % (2.0 * math.pi)
        t += DT_S
    best = max(ctrl.offsets, key=lambda ch: ctrl.offsets[ch])
    assert best == 2 and ctrl.offsets[2] > 0.05, ctrl.offsets


def test_offsets_stay_bounded_and_a_reset_forgets_them() -> None:
    ctrl = PidChannelLearning(lead_s=0.0, learning_gain=1.0)
    _pedal(ctrl, 6, slow_in_first_half=True)
    assert max(abs(v) for v in ctrl.offsets.values()) <= OFFSET_MAX
    ctrl.handover(100.0, 0.0, -math.pi, MODE)
    assert ctrl.offsets  # a handover keeps what was learned
    ctrl.reset(100.0, 0.0, -math.pi, MODE)
    assert ctrl.offsets == {}


def _late_rms(controller: str, index: int) -> float:
    res = run_loop(LoopConfig(controller, example_profile(), subject(index), duration_s=60.0,
                              target_rpm=30.0))
    rpm = -res.dq_rad_s * RPM_PER_RAD_S
    return float(np.sqrt(np.mean((rpm[res.t_s >= 40.0] - 30.0) ** 2)))


def test_learning_takes_ripple_out_through_the_guard() -> None:
    # subject 0 is where the constants were chosen; 10 and 20 were not looked at for it
    gains = [_late_rms("pid", k) - _late_rms("pid_ilc", k) for k in (0, 10, 20)]
    assert min(gains) > 0.0 and float(np.median(gains)) > 0.15, gains
