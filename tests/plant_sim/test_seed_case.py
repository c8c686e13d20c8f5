"""Issue 20's seed case: every cadence controller holds 48 +/- 1 rpm through profile and guard.

``python -m plant_sim run --controller C`` (60 s, 48 rpm, the reference subject) as the
issue measures it, in-process: the same ``LoopConfig`` the CLI builds.
"""

from __future__ import annotations

import pytest

from plant_sim.closed_loop import LoopConfig, run_loop
from plant_sim.identify_cli import example_profile, subject

TRACKING = ("pid", "pid_ilc", "rise", "fuzzy", "c2c", "c2c_fixed", "c2c_pid")
"""Every controller that tracks a cadence (``open_loop`` is a fixed level; ``identify`` ends
in a PI after its relay, tested in ``test_identify.py``)."""


@pytest.mark.parametrize("controller", TRACKING)
def test_the_seed_case_holds_48_rpm(controller: str) -> None:
    res = run_loop(LoopConfig(controller, example_profile(), subject(0), duration_s=60.0,
                              target_rpm=48.0))
    s = res.summary()
    assert abs(s["cadence_mean_rpm_last_10s"] - 48.0) <= 1.0, s
    assert float(res.amplitude_mA.max()) <= float(res.max_mA.max()) + 1e-9
