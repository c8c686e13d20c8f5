"""The closed loop through the gateway's chain, fatigue, the population and the benchmark."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gateway.profile import StimProfile
from plant_sim.benchmark import run_benchmark, write_report
from plant_sim.closed_loop import Fatigue, LoopConfig, _cycle_factor, group_index, run_loop
from plant_sim.population import population
from safety.errors import ConfigError
from safety.limits import StimLimits

ROOT = Path(__file__).resolve().parents[2]
PROFILE = StimProfile.from_toml(ROOT / "examples" / "profile.toml", StimLimits())


def test_population_is_seeded_and_in_the_seed_ranges() -> None:
    a, b = population(20, seed=1), population(20, seed=1)
    assert a == b and len(a) == 21 and a[0].force_scale == 1.0
    for s in a[1:]:
        assert 0.5 <= s.force_scale <= 1.5 and 0.5 <= s.mass_scale <= 1.5
        assert 0.75 <= s.length_scale <= 1.25
    assert population(20, seed=2)[1] != a[1]


def test_seed_001_fatigue_halves_the_force() -> None:
    f = Fatigue("cycles", onset_rev=10, alpha_rev=5.0)
    assert _cycle_factor(f, 10) == 1.0
    assert _cycle_factor(f, 15) == pytest.approx(1 - 0.5 * (1 - math.exp(-1)))
    assert _cycle_factor(f, 1000) == pytest.approx(0.5)
    with pytest.raises(ConfigError):
        Fatigue("sudden")


def test_muscle_names_map_to_plant_groups() -> None:
    assert group_index("gluteus_R") == 0 and group_index("quadriceps_L") == 7
    with pytest.raises(ConfigError, match="plant knows"):
        group_index("biceps_R")


def test_pid_reaches_the_target_through_the_guard() -> None:
    res = run_loop(LoopConfig("pid", PROFILE, population(0)[0], duration_s=30.0,
                              target_rpm=30.0))
    s = res.summary()
    assert abs(s["cadence_mean_rpm_last_10s"] - 30.0) < 2.0
    assert s["settling_index_rev"] is not None
    assert res.amplitude_mA.max() <= 60.0 + 1e-9  # the profile's maximum
    rise = np.diff(res.amplitude_mA, axis=0)
    # the guard's slew (10 mA/s) bounds every rise of a channel that stays on, except gating
    # (a channel switching on at its set-point over 3 pulses)
    on = (res.amplitude_mA[:-1] > 0) & (res.amplitude_mA[1:] > 0)
    steady = on & (rise > 0)
    assert np.all(rise[steady] <= 60.0 / 3 + 1e-9)


def test_fatigue_slows_open_loop_and_the_controller_compensates() -> None:
    subj = population(0)[0]
    fat = Fatigue("cycles", onset_rev=8, alpha_rev=3.0)
    open_loop = run_loop(LoopConfig("open_loop", PROFILE, subj, duration_s=40.0,
                                    target_rpm=30.0, intensity=0.6, fatigue=fat))
    pid = run_loop(LoopConfig("pid", PROFILE, subj, duration_s=40.0, target_rpm=30.0,
                              fatigue=fat))
    early, late = open_loop.rev_rpm[5], open_loop.rev_rpm[-1]
    assert late < early - 3.0  # half the force: the fixed pattern slows down
    assert abs(pid.summary()["cadence_mean_rpm_last_10s"] - 30.0) < 3.0


def test_benchmark_report(tmp_path: Path) -> None:
    records = run_benchmark(1, ("pid", "c2c"), ("fresh",), workers=2, progress=False)
    assert len(records) == 4 and {r["subject"] for r in records} == {0, 1}
    path = write_report(records, tmp_path, 1.0)
    text = path.read_text()
    assert "| pid |" in text and "| c2c |" in text and "settling index" in text
    assert (tmp_path / "controllers_rmse.png").stat().st_size > 1000
    assert len(json.loads((tmp_path / "controllers.json").read_text())) == 4


def test_run_cli_for_every_controller_kind(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "plant_sim", "run", "--controller", "c2c",
                          "--duration-s", "15", "--target-rpm", "30", "--subject", "3",
                          "--out", str(tmp_path), "--json"], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    for key in ("cadence_rmse_rpm", "cadence_mean_rpm_last_10s", "settle_s",
                "max_amplitude_mA", "wall_s"):
        assert key in s
    assert s["plant"] == "physiological" and s["subject"] == 3
    assert (tmp_path / "timeseries.csv").is_file() and (tmp_path / "cadence.png").is_file()
    bad = subprocess.run([sys.executable, "-m", "plant_sim", "run", "--controller", "pid",
                          "--subject", "99"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 1 and "subject" in bad.stderr
