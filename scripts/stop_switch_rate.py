"""The demo patient's brain switch as a stop switch: false switches in long idle EEG (issue 23).

Usage::

    .venv/bin/python scripts/stop_switch_rate.py [--n 12] [--seeds-from 200] [--jobs 2]
        [--out docs/results/stop_switch_rate]

Each seed is one default patient calibrated as ``./run demo`` calibrates them
(:func:`plant_sim.e2e.calibrate_switch`: a minute of rest, 20 trials, low-level stimulation),
with the demo's stop-switch rate (``target_fp_per_min`` 0.1: the conservative edge of the
widest plateau, as 5 minutes of rest cannot count it), with the same rate certified by the
log-linear fit (``extrapolate_fp``) and with the calibrator's default (0.5), all from the same
recording. Each switch then runs (streaming, 10 s chunks) over 20 minutes of the patient's
idle EEG (false switches per minute) and a session of 40 foot-imagery trials (TPR), both new.
The demo needs about 40 s of stimulated idle before its stop without a false switch:
``1 - exp(-rate x 40 s)`` of runs lose the stop to one.
Writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
from population_common import distribution, run, write

from bci.calibrate import CalibrationData
from bci.commands import run_detector
from bci.metrics import score
from bci.synthetic import EEGUser, make_eeg_session
from plant_sim.e2e import STOP_SWITCH_FP_PER_MIN, calibrate_switch

ROOT = Path(__file__).resolve().parents[1]
IDLE_S = 1200.0
TRIALS = 40
CONFIGS: dict[str, dict[str, Any]] = {"stop switch": {},
                                      "stop switch, extrapolated": {"extrapolate_fp": True},
                                      "default": {"target_fp_per_min": 0.5}}
"""The demo's settings, the same rate certified by the log-linear fit, and the calibrator's
default, fitted on the same recording."""


def evaluate(seed: int) -> dict[str, Any]:
    """Fit each setting on the patient's calibration; score it on new idle EEG and trials."""
    test_rng = np.random.default_rng([seed, 7])
    user = EEGUser()
    idle = make_eeg_session(test_rng, user, n_trials=0, imagery_at_s=[], duration_s=IDLE_S)
    trials = make_eeg_session(test_rng, user, n_trials=TRIALS, lead_s=10.0)
    events = CalibrationData.from_recording(trials).events
    row: dict[str, Any] = {"seed": seed}
    for name, settings in CONFIGS.items():
        cal, _ = calibrate_switch(np.random.default_rng(seed), seed, **settings)
        false = run_detector(cal.detector(idle.fs_hz), idle.derivation("Cz-FCz"), idle.fs_hz,
                             10.0)
        found = run_detector(cal.detector(trials.fs_hz), trials.derivation("Cz-FCz"),
                             trials.fs_hz, 10.0)
        row[name] = {"pipeline": cal.pipeline_, "usable": cal.usable_,
                     "dwell_s": cal.dwell_s_, "idle_fp_per_min": len(false) / (IDLE_S / 60.0),
                     "tpr": score(found, events, trials.duration_s).tpr}
    return row


def main(argv: list[str] | None = None) -> int:
    """Run the patients, write the report; print its summary."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=12, help="patients")
    ap.add_argument("--seeds-from", type=int, default=200, help="first seed")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "stop_switch_rate"))
    args = ap.parse_args(argv)
    seed_list = list(range(args.seeds_from, args.seeds_from + args.n))
    rows, took_s = run(evaluate, seed_list, args.jobs, lambda r: " ".join(
        f"{n} {r[n]['tpr']:.2f}@{r[n]['idle_fp_per_min']:.2f}" for n in CONFIGS))
    lines = ["# The demo patient's brain switch as a stop switch", "",
             f"`.venv/bin/python scripts/stop_switch_rate.py --n {args.n} --seeds-from "
             f"{args.seeds_from}` ({took_s:.0f} s)", "",
             f"{args.n} default patients (seeds {seed_list[0]}-{seed_list[-1]}), each "
             f"calibrated as the demo does; {IDLE_S / 60:.0f} min of new idle EEG and "
             f"{TRIALS} new trials each. Stop switch: `target_fp_per_min` "
             f"{STOP_SWITCH_FP_PER_MIN:g} (the demo's); default: 0.5.", "",
             "| settings | false switches per idle minute, mean | worst patient | TPR | "
             "runs losing a 40 s stop to a false switch | usable |", "|---|---|---|---|---|---|"]
    for name in CONFIGS:
        fp = [r[name]["idle_fp_per_min"] for r in rows]
        lost = float(np.mean([1 - np.exp(-f * 40.0 / 60.0) for f in fp]))
        lines.append(f"| {name} | {np.mean(fp):.3f} | {max(fp):.2f} | "
                     f"{distribution([r[name]['tpr'] for r in rows])} | {100 * lost:.1f} % | "
                     f"{sum(r[name]['usable'] for r in rows)}/{len(rows)} |")
    lines += ["", "| seed | " + " | ".join(f"{n}: pipeline, dwell, TPR @ idle FP/min"
                                             for n in CONFIGS) + " |",
              "|---" * (len(CONFIGS) + 1) + "|"]
    for r in rows:
        lines.append(f"| {r['seed']} | " + " | ".join(
            f"{r[n]['pipeline']}, {r[n]['dwell_s']:g} s, {r[n]['tpr']:.2f} @ "
            f"{r[n]['idle_fp_per_min']:.2f}" for n in CONFIGS) + " |")
    write(Path(args.out), rows, [*lines, ""])
    print("\n".join(lines[6:11]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
