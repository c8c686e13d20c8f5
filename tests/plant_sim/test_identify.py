"""The relay identification run on the simulated population, and its CLI (issue 20 item 4)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gateway.cycling.controllers import RPM_PER_RAD_S
from gateway.cycling.identify import REFERENCE_ULTIMATE_GAIN, RelayIdentification, SubjectGains
from plant_sim.closed_loop import LoopConfig, LoopResult, run_loop
from plant_sim.identify_cli import example_profile, subject
from safety.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def _identify(index: int, target_rpm: float = 30.0, duration_s: float = 120.0) -> LoopResult:
    return run_loop(LoopConfig("identify", example_profile(), subject(index),
                               duration_s=duration_s, target_rpm=target_rpm))


def test_a_weaker_patient_needs_more_level_per_rpm_and_the_run_stays_near_the_target() -> None:
    runs = {k: _identify(k) for k in (0, 4, 9)}  # reference, weakest (0.53), strongest (1.46)
    ku = {}
    for k, res in runs.items():
        assert isinstance(res.controller, RelayIdentification)
        found = res.controller.identification()
        assert found is not None, f"subject {k} not identified"
        ku[k] = found["ultimate_gain_level_per_rpm"]
        assert 4.0 < found["ultimate_period_s"] < 15.0
        revs = np.array(res.rev_rpm)[np.array(res.rev_end_s) > 20.0]
        assert np.all(np.abs(revs - 30.0) < 6.0), revs  # relay and hold: within 20 % of target
        rpm = -res.dq_rad_s * RPM_PER_RAD_S
        last = res.t_s > res.t_s[-1] - 10.0
        assert abs(float(np.mean(rpm[last])) - 30.0) < 1.5  # the identified PI holds it
    assert ku[4] > 1.15 * ku[0] and ku[0] > 1.15 * ku[9]
    assert ku[0] == pytest.approx(REFERENCE_ULTIMATE_GAIN, rel=0.15)


def test_a_target_out_of_reach_gives_no_result_and_keeps_the_default_pi() -> None:
    res = _identify(4, target_rpm=90.0, duration_s=60.0)
    assert isinstance(res.controller, RelayIdentification)
    assert res.controller.identification() is None
    assert float(np.max(res.amplitude_mA)) <= float(np.max(res.max_mA)) + 1e-9


def test_gains_read_what_identify_and_the_journal_write() -> None:
    g = SubjectGains(0.03, 0.03, 1.5)
    assert SubjectGains.from_dict(g.as_dict()) == g
    record = {"kind": "identified", "seq": 7, "ultimate_gain_level_per_rpm": 0.09,
              "gains": g.as_dict()}
    assert SubjectGains.from_dict(record) == g
    rise = g.rise()
    assert rise.ks + 1.0 == pytest.approx(1.5 * (3.0 + 1.0)) and rise.beta == pytest.approx(0.075)
    for bad in ({"pid_kp": 0.02}, {"pid_kp": "x", "pid_ki": 1, "rise_scale": 1},
                {"pid_kp": -1.0, "pid_ki": 0.02, "rise_scale": 1.0},
                {"pid_kp": float("nan"), "pid_ki": 0.02, "rise_scale": 1.0}):
        with pytest.raises(ConfigError):
            SubjectGains.from_dict(bad)


def test_identify_then_run_with_the_gains_from_the_cli(tmp_path: Path) -> None:
    out = tmp_path / "gains.json"
    done = subprocess.run([sys.executable, "-m", "plant_sim", "identify", "--subject", "13",
                           "--out", str(out), "--json"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    found = json.loads(done.stdout)
    assert found["subject"] == 13 and json.loads(out.read_text())["gains"] == found["gains"]
    assert found["gains"]["rise_scale"] > 1.1  # subject 13 is weak (force 0.54)
    run = subprocess.run([sys.executable, "-m", "plant_sim", "run", "--controller", "rise",
                          "--subject", "13", "--target-rpm", "30", "--duration-s", "20",
                          "--gains", str(out), "--json"], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["gains"] == str(out)
    (tmp_path / "bad.json").write_text('{"pid_kp": 0.02}')
    bad = subprocess.run([sys.executable, "-m", "plant_sim", "run", "--controller", "pid",
                          "--gains", str(tmp_path / "bad.json")], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and len(bad.stderr.strip().splitlines()) == 1
    assert "pid_ki" in bad.stderr


def test_a_new_target_mid_run_measures_afresh_at_it() -> None:
    from gateway.cycling.controllers import Mode

    ctrl = RelayIdentification()
    at30, at35 = Mode("identify", 30.0, 1.0), Mode("identify", 35.0, 1.0)
    ctrl.reset(0.0, 0.0, -math.pi, at30)
    t = 0.0
    for _ in range(round(25.0 / 0.025)):  # past the 20 s settle at a steady 30 rpm
        ctrl.step(t, (-math.pi * t) % (2 * math.pi), -math.pi, 0.025, at30)
        t += 0.025
    assert ctrl._phase == "relay"
    ctrl.step(t, (-math.pi * t) % (2 * math.pi), -math.pi, 0.025, at35)
    assert ctrl._phase == "settle" and ctrl._t0_s == pytest.approx(t)
