"""The brain switch when the pulse times it is told are off by a constant (issue 23, H23).

Usage::

    .venv/bin/python scripts/bci_pulse_offset.py [--population dev|test] [--n 8] [--jobs 2]
        [--offsets-ms 0,-1,-3,-10] [--out docs/results/bci_pulse_offset]

Live, the gateway estimates each stream's time from the chunks' arrival
(``gateway.streams.StreamOffset``): the estimate is the smallest transport delay seen, so the
pulses it announces in stream time are *early* by the delay that is always there (about 1 ms
on one machine, more across a network or USB). This script gives the detector the pulses
shifted by each offset while the artefacts stay where the stimulator put them, over the same
users as ``scripts/bci_stimulation.py`` (the calibration's template learned from exact
annotations, as a recorded calibration would be): ours (template refined on the session's own
stimulation) and the calibration's template alone. Writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

from bci_stimulation import stimulated, user_recordings
from population_common import add_arguments, distribution, report, run, seeds

from bci.calibrate import BrainSwitchCalibrator
from bci.commands import run_detector
from bci.metrics import score
from bci.online import BrainSwitchDetector
from gateway.stim_template import Pulses

PEAK_RATIO = 50.0
VARIANTS = (("ours", True), ("ours-template-only", False))


def evaluate_user(seed: int, offsets_s: tuple[float, ...] = (0.0, -0.001, -0.003, -0.01),
                  peak_ratio: float = PEAK_RATIO) -> dict[str, Any]:
    """Calibrate; score the stimulated test session with the pulses shifted by each offset."""
    user, cal, test, patient, art_rng = user_recordings(seed, peak_ratio)
    stim, pulses, events = stimulated(test, patient, art_rng)
    fitted = BrainSwitchCalibrator().fit(cal)
    row: dict[str, Any] = {"seed": seed, "usable": bool(fitted.usable_), "fs_hz": user.fs_hz}
    x = stim.derivation("Cz-FCz")
    for name, refine in VARIANTS:
        row[name] = {}
        for off in offsets_s:
            shifted = Pulses(pulses.t_s + off, pulses.ch, pulses.amplitude_mA,
                             pulses.pulse_width_us)
            det = BrainSwitchDetector(replace(fitted.params(stim.fs_hz),
                                              refine_stimulation=refine))
            m = score(run_detector(det, x, stim.fs_hz, pulses=shifted), events,
                      stim.duration_s)
            row[name][f"{off * 1e3:g}"] = {"tpr": m.tpr, "fp_per_min": m.fp_per_min}
    return row


def summary(rows: list[dict[str, Any]], offsets_ms: list[str]) -> list[str]:
    """Markdown: per variant and offset, TPR and FP/min over the usable users and over all."""
    lines = ["| detector | pulses off by [ms] | TPR (usable) | FP/min (usable) | FP/min (all) |",
             "|---|---|---|---|---|"]
    usable = [r for r in rows if r["usable"]]
    for name, _ in VARIANTS:
        for off in offsets_ms:
            lines.append(
                f"| {name} | {off} | "
                f"{distribution([r[name][off]['tpr'] for r in usable], 'low')} | "
                f"{distribution([r[name][off]['fp_per_min'] for r in usable], 'high')} | "
                f"{distribution([r[name][off]['fp_per_min'] for r in rows], 'high')} |")
    return [f"{len(usable)} of {len(rows)} users usable.", "", *lines]


def _describe(r: dict[str, Any]) -> str:
    return "  ".join(f"{n} " + "/".join(f"{v['fp_per_min']:.2f}" for v in r[n].values())
                     for n, _ in VARIANTS)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, "docs/results/bci_pulse_offset")
    ap.add_argument("--offsets-ms", default="0,-1,-3,-10",
                    help="shifts of the pulses told to the detector [ms] (negative: early)")
    ap.add_argument("--peak-ratio", type=float, default=PEAK_RATIO)
    args = ap.parse_args(argv)
    offsets = tuple(float(v) / 1e3 for v in args.offsets_ms.split(","))
    rows, wall_s = run(partial(evaluate_user, offsets_s=offsets, peak_ratio=args.peak_ratio),
                       seeds(args), args.jobs, _describe)
    names = [f"{o * 1e3:g}" for o in offsets]
    out = Path(args.out)
    lines = ["# The brain switch with the pulse times off by a constant (issue 23, H23)", "",
             f"`.venv/bin/python scripts/bci_pulse_offset.py --population {args.population} "
             f"--n {args.n} --offsets-ms {args.offsets_ms}` ({wall_s:.0f} s)", "",
             *summary(rows, names), ""]
    report(out, rows, lines, None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
