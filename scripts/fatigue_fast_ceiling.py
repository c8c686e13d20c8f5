"""What the fast-fatigue condition allows at all: the best constant level per subject.

Usage::

    .venv/bin/python scripts/fatigue_fast_ceiling.py [--jobs 2] \
        [--out docs/results/fatigue_fast_ceiling]

Issue 20 asks that fuzzy and c2c keep >= 18 of 21 subjects above half the target (15 rpm)
in the benchmark's ``fatigue_fast`` condition (seed 002: fatigue time constant 4 s, 40 %
atrophy). This runs ``open_loop`` at every constant level of ``LEVELS`` on every subject
(the example profile, the guard, the start-up assist, 90 s) and keeps each subject's best
mean cadence over the last 10 s: how many subjects *any* constant stimulation keeps pedalling.
Writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from plant_sim.benchmark import CONDITIONS, TARGET_RPM
from plant_sim.closed_loop import LoopConfig, run_loop
from plant_sim.identify_cli import example_profile, subject

LEVELS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0)


def _run(job: tuple[int, float]) -> tuple[int, float, float]:
    k, level = job
    duration, fatigue, _ = CONDITIONS["fatigue_fast"]
    res = run_loop(LoopConfig("open_loop", example_profile(), subject(k), duration_s=duration,
                              target_rpm=TARGET_RPM, fatigue=fatigue, intensity=level))
    return k, level, float(res.summary()["cadence_mean_rpm_last_10s"])


def main(argv: list[str] | None = None) -> int:
    """Run the scan; return the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="docs/results/fatigue_fast_ceiling")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    best: dict[int, tuple[float, float]] = {}
    with ProcessPoolExecutor(args.jobs) as pool:
        for k, level, rpm in pool.map(_run, itertools.product(range(21), LEVELS)):
            if k not in best or rpm > best[k][1]:
                best[k] = (level, rpm)
    rows: list[dict[str, Any]] = [{**subject(k).as_dict(), "best_level": lv, "best_rpm": rpm}
                                  for k, (lv, rpm) in sorted(best.items())]
    half = TARGET_RPM / 2
    kept = sum(r["best_rpm"] >= half for r in rows)
    lines = ["# Fast fatigue: what any constant level keeps (issue 20)", "",
             f"`.venv/bin/python scripts/fatigue_fast_ceiling.py` ({time.monotonic() - t0:.0f} "
             f"s): `open_loop` at levels {', '.join(f'{v:g}' for v in LEVELS)} on each subject "
             "in `fatigue_fast` (4 s fatigue, 40 % atrophy, 90 s); the best level's mean cadence "
             f"over the last 10 s. **{kept} of {len(rows)}** subjects stay above half the "
             f"target ({half:g} rpm) at their best constant level.", "",
             "| subject | force | best level | mean cadence last 10 s [rpm] |", "|---|---|---|---|"]
    lines += [f"| {r['subject']} | {r['force']:.2f} | {r['best_level']:g} | {r['best_rpm']:.1f} |"
              for r in rows]
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(out.with_suffix(".md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
