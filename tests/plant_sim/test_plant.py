from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_sim.__main__ import main
from plant_sim.mechanics import leg_angles, potential_energy, reduced_terms
from plant_sim.params import BodyParams, ErgometerParams, MuscleParams
from plant_sim.plant import PlantTables, dynamics_exact
from plant_sim.simulate import SimConfig, simulate
from safety.errors import ConfigError

BODY = BodyParams()
Q = np.linspace(0, 2 * np.pi, 721)


def test_constraint_residual_below_1e_9_m() -> None:
    t = reduced_terms(Q, BODY)
    l1, l2, l3 = BODY.thigh_length_m, BODY.shank_length_m, BODY.crank_length_m
    cx, cy = BODY.crank_center_m
    for leg in (t.right, t.left):
        rx = l1 * np.cos(leg.q1) + l2 * np.cos(leg.q1 + leg.q2) - l3 * np.cos(leg.q3) - cx
        ry = l1 * np.sin(leg.q1) + l2 * np.sin(leg.q1 + leg.q2) - l3 * np.sin(leg.q3) - cy
        assert np.max(np.hypot(rx, ry)) < 1e-9  # eq. 60


def test_kinematics_against_circle_intersection() -> None:
    """Knee as the intersection of two circles (hip, l1) and (pedal, l2), knee above."""
    cx, cy = BODY.crank_center_m
    for q3 in Q[::10]:
        px, py = cx + BODY.crank_length_m * math.cos(q3), cy + BODY.crank_length_m * math.sin(q3)
        d = math.hypot(px, py)
        a = (BODY.thigh_length_m**2 - BODY.shank_length_m**2 + d**2) / (2 * d)
        h = math.sqrt(BODY.thigh_length_m**2 - a**2)
        mx, my = a * px / d, a * py / d
        knee = (mx - h * py / d, my + h * px / d)  # the left-hand solution: knee up
        q1, q2 = leg_angles(np.array([q3]), BODY)
        assert math.atan2(knee[1], knee[0]) == pytest.approx(float(q1[0]), abs=1e-9)
        shank = math.atan2(py - knee[1], px - knee[0])
        assert math.remainder(shank - float(q1[0] + q2[0]), 2 * math.pi) == pytest.approx(
            0, abs=1e-9)
        assert -math.pi <= float(q2[0]) <= 0  # eq. 19: knee flexion is negative


def test_coriolis_is_half_the_inertia_derivative_and_gravity_the_potential_gradient() -> None:
    h = 1e-6
    t = reduced_terms(Q, BODY)
    dm = (reduced_terms(Q + h, BODY).inertia_kg_m2 - reduced_terms(Q - h, BODY).inertia_kg_m2)
    dv = potential_energy(Q + h, BODY) - potential_energy(Q - h, BODY)
    np.testing.assert_allclose(t.coriolis_kg_m2, dm / (4 * h), atol=1e-7)
    np.testing.assert_allclose(t.gravity_Nm, dv / (2 * h), atol=1e-6)
    assert np.all(t.inertia_kg_m2 > 0)


def test_energy_conserved_over_ten_revolutions() -> None:
    body = BODY
    x0 = [0.0, -14.0]  # fast enough to go over the top
    e0 = PlantTables.build(body, n=64).energy(*x0, body)
    # rtol 1e-9: the integration's own drift is about 1.4e-8, far inside the bound below
    sol = solve_ivp(lambda t, x: dynamics_exact(t, x, 0.0, body), (0, 10.0), x0,
                    method="DOP853", rtol=1e-9, atol=1e-9)
    revolutions = abs(sol.y[0, -1]) / (2 * np.pi)
    assert revolutions >= 10
    tab = PlantTables.build(body, n=64)
    energies = [tab.energy(q, dq, body) for q, dq in zip(sol.y[0], sol.y[1], strict=True)]
    assert max(abs(e - e0) for e in energies) / abs(e0) < 1e-7


def test_passive_pendulum_against_linearised_period() -> None:
    # stable equilibrium: g(q*) = 0 with dg/dq > 0
    t = reduced_terms(Q, BODY)
    k = int(np.flatnonzero((t.gravity_Nm[:-1] < 0) & (t.gravity_Nm[1:] >= 0))[0])
    lo, hi = Q[k], Q[k + 1]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if reduced_terms(mid, BODY).gravity_Nm[0] >= 0 else (mid, hi)
    qs = 0.5 * (lo + hi)
    h = 1e-6
    g_hi = reduced_terms(qs + h, BODY).gravity_Nm[0]
    stiff = (g_hi - reduced_terms(qs - h, BODY).gravity_Nm[0]) / (2 * h)
    period = 2 * np.pi * math.sqrt(reduced_terms(qs, BODY).inertia_kg_m2[0] / stiff)
    sol = solve_ivp(lambda t_, x: dynamics_exact(t_, x, 0.0, BODY), (0, 3 * period),
                    [qs + 1e-3, 0.0], rtol=1e-10, atol=1e-12, dense_output=True)
    tt = np.linspace(0, 3 * period, 30001)
    dev = sol.sol(tt)[0] - qs
    ups = tt[1:][(dev[:-1] < 0) & (dev[1:] >= 0)]
    assert np.mean(np.diff(ups)) == pytest.approx(period, rel=1e-3)


def test_tables_match_the_exact_terms() -> None:
    tab = PlantTables.build(BODY)
    errs, mech = [], []
    for q in np.random.default_rng(0).uniform(0, 2 * np.pi, 400):
        exact = dynamics_exact(0.0, np.array([q, -5.0]), 0.3, BODY, ErgometerParams(),
                               MuscleParams())[1]
        errs.append(abs(tab.accel(q, -5.0, tab.seed_torque(q, 0.3)) - exact) / max(abs(exact), 1))
        passive = dynamics_exact(0.0, np.array([q, -5.0]), 0.0, BODY)[1]
        mech.append(abs(tab.accel(q, -5.0, 0.0) - passive) / max(abs(passive), 1))
    assert max(mech) < 1e-3
    assert np.median(errs) < 1e-5 and np.percentile(errs, 99) < 1e-3


def test_fixed_step_rk4_agrees_with_adaptive() -> None:
    """Open loop, constant input: the simulator's RK4 at 1 ms against DOP853."""
    from plant_sim.simulate import _rk4_seed

    erg = ErgometerParams(1.0, 0.5, 0.0)  # viscous load only (no stick-slip)
    tab = PlantTables.build(BODY, erg)
    q, dq = 0.0, 0.0
    for _ in range(5000):
        q, dq = _rk4_seed(tab, q, dq, 0.001, 3.0)
    # the same (tabulated) dynamics through DOP853 isolate the integrator's error; a fixed
    # step loses order where the activation pattern switches pairs (the torque jumps)
    sol = solve_ivp(lambda t, x: [x[1], tab.accel(x[0], x[1], tab.seed_torque(x[0], 3.0))],
                    (0, 5.0), [0.0, 0.0], method="DOP853", rtol=1e-10, atol=1e-10)
    assert q == pytest.approx(sol.y[0, -1], rel=3e-4)
    assert dq == pytest.approx(sol.y[1, -1], rel=3e-3)
    assert q < -5.0  # it pedals forward


def test_seed_case_settles_to_48_rpm() -> None:
    res = simulate(SimConfig(duration_s=30.0))
    s = res.summary()
    assert s["cadence_mean_rpm_last_10s"] == pytest.approx(48.0, abs=1.0)
    assert s["cadence_rmse_rpm"] < 5.0
    late = res.t_s > 20
    assert np.all(res.dq_rad_s[late] < 0)  # forward pedalling throughout


def test_physiological_mode_with_fatigue_runs() -> None:
    mp = MuscleParams(physiological=True, fatigue=True, fatigue_tau_s=4.0)
    s = simulate(SimConfig(duration_s=20.0, muscles=mp)).summary()
    assert s["max_amplitude_mA"] <= 60.0 + 1e-9


def test_bad_body(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ConfigError, match="reach"):
        BodyParams(crank_center_m=(1.2, 0.0))
    f = tmp_path / "b.json"
    f.write_text('{"thigh_length": 0.4}')
    with pytest.raises(ConfigError, match="unknown body parameter"):
        BodyParams.from_json(f)
    full = BODY.as_dict()
    for change, match in (({"thigh_mass_kg": -1.0}, "thigh_mass_kg must not be negative"),
                          ({"shank_com_m": 0.9}, "shank_com_m must lie on the shank"),
                          ({"gravity_m_s2": float("nan")}, "gravity_m_s2 must be finite"),
                          ({"crank_length_m": True}, "crank_length_m must be a number")):
        f.write_text(json.dumps({**full, **change}))
        with pytest.raises(ConfigError, match=match):
            BodyParams.from_json(f)
    f.write_text(json.dumps({k: v for k, v in full.items() if k != "crank_mass_kg"}))
    with pytest.raises(ConfigError, match=r"missing body parameter\(s\) \['crank_mass_kg'\]"):
        BodyParams.from_json(f)
    f.write_text(json.dumps(full))
    assert BodyParams.from_json(f) == BODY
    assert main(["model", "--params", str(f), "--angles-rad", "0,nan", "--json"]) == 1
    assert "--angles-rad must be finite numbers, got '0,nan'" in capsys.readouterr().err


def test_model_cli_contract(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "body.json"
    f.write_text(json.dumps(BODY.as_dict()))
    assert main(["model", "--params", str(f), "--angles-rad", "0,0.5,1.0", "--json"]) == 0
    pts = json.loads(capsys.readouterr().out)["points"]
    assert [p["angle_rad"] for p in pts] == [0.0, 0.5, 1.0]
    t = reduced_terms(np.array([0.0, 0.5, 1.0]), BODY)
    assert [p["inertia_kg_m2"] for p in pts] == pytest.approx(t.inertia_kg_m2.tolist())
    assert [p["gravity_Nm"] for p in pts] == pytest.approx(t.gravity_Nm.tolist())
    assert len(pts[0]["joints_rad"]) == 4


def test_run_cli_contract(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--duration-s", "12", "--out", str(tmp_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("cadence_rmse_rpm", "cadence_mean_rpm_last_10s", "settle_s", "max_amplitude_mA",
                "wall_s"):
        assert key in s
    assert (tmp_path / "timeseries.csv").read_text().startswith("t_s,q_rad")
    assert (tmp_path / "fig9_cadence.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["run", "--controller", "pid", "--subject", "21", "--json"]) == 1
    assert "subject" in capsys.readouterr().err
