"""Reproduce seed 000's Fig. 8-9 and write docs/results/plant.md.

Usage: ``.venv/bin/python scripts/plant_report.py``
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from gateway.cycling.rise import RiseGains
from plant_sim.params import ErgometerParams
from plant_sim.report import write_outputs
from plant_sim.simulate import SimConfig, simulate

OUT = Path("docs/results/plant")


def main() -> int:
    cfg = SimConfig()
    res = simulate(cfg)
    s = res.summary()
    write_outputs(res, cfg.body, OUT)
    (OUT / "timeseries.csv").unlink()  # the plots are the record; the CSV is regenerated
    scan = []
    for gains in (RiseGains(1.0, 2.0, 1.0, 0.05), RiseGains(3.0, 2.0, 1.0, 0.05),
                  RiseGains(3.0, 4.0, 2.0, 0.05), RiseGains(8.0, 2.0, 1.0, 0.1)):
        for inertia in (0.3, 1.0):
            c = replace(cfg, gains=gains, ergometer=ErgometerParams(inertia, 0.1, 0.5))
            try:
                r = simulate(c).summary()
                scan.append((gains, inertia, f"{r['cadence_rmse_rpm']:.2f}",
                             f"{r['cadence_mean_rpm_last_10s']:.2f}", f"{r['max_input']:.2f}"))
            except ValueError:
                scan.append((gains, inertia, "unstable", "-", "-"))
    lines = [
        "# Plant: seed 000 reproduced", "",
        "Produced by `.venv/bin/python scripts/plant_report.py`; single runs: "
        "`.venv/bin/python -m plant_sim run --out DIR --json`.", "",
        "Body: `domain.md` defaults (70 kg, thigh and shank 0.43 m, crank 0.15 m, crank centre "
        "0.70 m in front of and 0.05 m above the hip, Winter's fractions). Ergometer: 1.0 "
        "kg m^2 flywheel at the crank, 0.1 N m s viscous friction, 0.5 N m resistance (fesgate "
        "choice: a stationary ergometer's flywheel; the seed gives none). Muscles: seed eq. "
        "22-48 with eta = 0.1 (unit input = about 2-22 N m of forward torque over the "
        "revolution), activation pattern of eq. 39. RISE of eq. 51-54 at the 40 Hz "
        "stimulation rate (zero-order hold), plant RK4 at 1 ms. Desired cadence eq. 55.", "",
        "## The seed case (Fig. 8-9)", "",
        "![angle](plant/fig8_angle.png)", "", "![cadence](plant/fig9_cadence.png)", "",
        "![legs](plant/legs.png)", "",
        "| figure | value |", "|---|---|",
        f"| mean cadence over the last 10 s | {s['cadence_mean_rpm_last_10s']:.2f} rpm "
        "(target 48) |",
        f"| RMS cadence error, t >= 10 s | {s['cadence_rmse_rpm']:.2f} rpm |",
        f"| settle time (|error| <= 2 rpm for good) | {s['settle_s']} s (the ripple within "
        "each revolution stays above 2 rpm at its peaks) |",
        f"| peak input u | {s['max_input']:.2f} (peak stimulation {s['max_amplitude_mA']:.1f} "
        "mA on the 20-60 mA recruitment scale, saturated: u = 0.5 maps to 60 mA) |",
        f"| wall time for 60 s | {s['wall_s']:.2f} s ({s['real_time_factor']:.0f}x real "
        "time) |", "",
        "Published closed-loop cadence errors (domain.md): switched sliding-mode 5.27 +/- 2.14 "
        "rpm (Bellman et al. 2016), FES + motor admittance -0.06 +/- 1.47 rpm (Cousin et al. "
        "2019), motorless implanted 1.1-3.7 rpm RMSE (JNER 2022). The simulated RISE loop "
        "lies in that range; its residual is the within-revolution ripple (gravity varies "
        "+/-4 N m and the muscles' torque gain 10x over a revolution), which a 40 Hz "
        "zero-order hold cannot cancel at higher gains without going unstable.", "",
        "## How the gains were chosen", "",
        "The seed gives none. The torque gain per unit input varies 2-22 N m over the "
        "revolution; with the 25 ms hold the loop gain (ks + 1) x gain / inertia must stay "
        "well below 1 / 25 ms, which bounds ks. A scan (below) picked ks = 3, alpha1 = 2, "
        "alpha2 = 1, beta = 0.05: the lowest RMSE with the 1.0 kg m^2 flywheel whose input "
        "stays near saturation; higher ks lowers the RMSE slightly but drives u far beyond "
        "saturation.", "",
        "| ks | alpha1 | alpha2 | beta | flywheel [kg m^2] | RMSE [rpm] | mean last 10 s [rpm] |"
        " peak u |", "|---|---|---|---|---|---|---|---|",
        *[f"| {g.ks:g} | {g.alpha1:g} | {g.alpha2:g} | {g.beta:g} | {j:g} | {a} | {b} | {c} |"
          for g, j, a, b, c in scan], ""]
    Path("docs/results/plant.md").write_text("\n".join(lines) + "\n")
    print("docs/results/plant.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
