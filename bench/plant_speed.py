"""Plant simulation speed: 60 s of closed-loop cycling (40 Hz control, 1 ms RK4 steps).

Usage: ``.venv/bin/python bench/plant_speed.py [--repeats 3]``. Reports the wall time of the
table build (once per subject) and of the simulation, and the real-time factor.
"""

from __future__ import annotations

import argparse
import json
import time

from plant_sim.plant import PlantTables
from plant_sim.simulate import SimConfig, simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cfg = SimConfig(duration_s=60.0)
    t0 = time.perf_counter()
    tables = PlantTables.build(cfg.body, cfg.ergometer, cfg.muscles)
    build_s = time.perf_counter() - t0
    walls = []
    for _ in range(args.repeats):
        res = simulate(cfg, tables)
        walls.append(res.wall_s)
    best = min(walls)
    print(json.dumps({"simulated_s": 60.0, "control_hz": cfg.control_hz, "dt_s": cfg.dt_s,
                      "table_build_s": build_s, "wall_s": walls, "best_wall_s": best,
                      "real_time_factor": 60.0 / best}, indent=2))


if __name__ == "__main__":
    main()
