"""Evaluate the brain switch on a synthetic *population*, beside the seed's plain method.

Usage::

    .venv/bin/python scripts/bci_population.py [--population dev|test] [--n 60] [--jobs 2]
        [--out docs/results/bci_population] [--seeds-from 0] [--ours-average-s 2]
        [--ours-pipelines discriminant ...] [--ours-target-fp-per-min 0.4]

Each user (``bci.population.draw_user``, seeded) gives a calibration recording and a test
recording (20 feet trials, the user's hand distractors, 2 min of idle EEG at the end). Both
calibrators fit on the calibration recording only; the *streaming* detector runs over the
test recording (32 ms chunks, as live) and is scored as ``contracts.md`` says (hand trials
and idle EEG count only as time for false positives). ``dev`` seeds (0-9999) are for
development; ``test`` seeds (from 100000) are looked at only to report, at the end.
Prints progress on stderr, distributions (median, worst decile, worst user) per method and
class, and writes ``<out>.json``, ``<out>.md`` and ``<out>.png`` (TPR against FP/min per user).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from population_common import (
    add_arguments,
    distribution,
    population_options,
    report,
    run,
    save_figure,
    seeds,
)

from bci.calibrate import PIPELINES, BrainSwitchCalibrator, CalibrationData, plain_calibrator
from bci.commands import run_detector
from bci.metrics import score
from bci.population import draw_user, make_session

METHODS = ("ours", "plain")
OUT_DEFAULT = "docs/results/bci_population"
OURS: dict[str, Any] = {}
"""Settings of ours for an experiment (``--ours-average-s``); the workers inherit them."""


def evaluate_user(seed: int) -> dict[str, Any]:
    """Calibrate both methods on one user's calibration session; score on the test session."""
    rng = np.random.default_rng(seed)
    user = draw_user(rng)
    cal = make_session(rng, user, kind="calibration")
    test = make_session(rng, user, kind="test", idle_s=120.0)
    events = list(CalibrationData.from_recording(test, "Cz-FCz", "feet").events)
    x = test.derivation("Cz-FCz")
    row: dict[str, Any] = {"seed": seed, "responder": user.responder,
                           "non_responder": user.non_responder, "peak_gain": user.peak_gain,
                           "fs_hz": user.fs_hz, "n_cal_trials": user.n_calibration_trials,
                           "user": user.as_dict()}
    for name, est in (("ours", BrainSwitchCalibrator(**OURS)), ("plain", plain_calibrator())):
        t0 = time.perf_counter()
        fitted = est.fit(cal)
        fit_s = time.perf_counter() - t0
        m = score(run_detector(fitted.detector(test.fs_hz), x, test.fs_hz), events,
                  test.duration_s)
        row[name] = {"usable": bool(fitted.usable_), "tpr": m.tpr, "fp_per_min": m.fp_per_min,
                     "latency_s": m.median_latency_s, "band_hz": list(fitted.band_hz_),
                     "dwell_s": fitted.dwell_s_, "cv_tpr": fitted.quality_["cv_tpr"],
                     "cv_fp_per_min": fitted.quality_["cv_fp_per_min"], "fit_s": fit_s,
                     "pipeline": fitted.pipeline_,
                     "cv_chance_p": fitted.quality_["cv_chance_p"],
                     "n_cal_events": fitted.quality_["n_events"],
                     "cv_hits": fitted.quality_["cv_hits"],
                     "cv_rest_min": fitted.quality_["cv_rest_min"],
                     "cv_chance_tpr": fitted.quality_["cv_chance_tpr"],
                     "calibration_tpr": fitted.quality_["calibration_tpr"],
                     "calibration_fp_per_min": fitted.quality_["calibration_fp_per_min"],
                     "candidates": fitted.quality_["candidates"]}
    return row


def summary(rows: list[dict[str, Any]]) -> list[str]:
    """Markdown lines: per method, the distributions and the usable verdict's accuracy."""
    resp = [r for r in rows if r["responder"]]
    non = [r for r in rows if r["non_responder"]]
    lines = [f"{len(rows)} users: {len(resp)} responders (peak beta power gain >= 2), "
             f"{len(non)} non-responders (< 1.25), {len(rows) - len(resp) - len(non)} between.",
             "", "| method | responders TPR | responders FP/min | responders usable | "
             "non-responders usable | contradicted usable claims | all users FP/min |",
             "|---|---|---|---|---|---|---|"]
    for m in METHODS:
        usable = [r for r in rows if r[m]["usable"]]
        contra = [r for r in usable if r[m]["tpr"] < 0.34 or r[m]["fp_per_min"] > 2.0]
        lines.append(
            f"| {m} | {distribution([r[m]['tpr'] for r in resp], 'low')} | "
            f"{distribution([r[m]['fp_per_min'] for r in resp], 'high')} | "
            f"{sum(r[m]['usable'] for r in resp)}/{len(resp)} | "
            f"{sum(r[m]['usable'] for r in non)}/{len(non)} | {len(contra)}/{len(usable)} | "
            f"{distribution([r[m]['fp_per_min'] for r in rows], 'high')} |")
    worse = [r["seed"] for r in resp if r["ours"]["tpr"] - r["ours"]["fp_per_min"] / 2
             < r["plain"]["tpr"] - r["plain"]["fp_per_min"] / 2 - 1e-9]
    lines += ["", f"Responders where ours scores below plain (TPR - FP/min / 2): "
                  f"{len(worse)}/{len(resp)} (seeds {worse[:20]})", "",
              "Pipelines chosen by cross-validation (ours): " + ", ".join(
                  f"{p} {sum(r['ours']['pipeline'] == p for r in rows)}"
                  for p in PIPELINES)]
    return lines


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """TPR against FP/min per user, ours beside plain."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for ax, m in zip(axes, METHODS, strict=True):
        for cls, color, label in (("responder", "tab:green", "responder"),
                                  ("non_responder", "tab:red", "non-responder")):
            sel = [r for r in rows if r[cls]]
            ax.scatter([r[m]["fp_per_min"] for r in sel], [r[m]["tpr"] for r in sel], s=18,
                       c=color, label=label, alpha=0.7)
        mid = [r for r in rows if not r["responder"] and not r["non_responder"]]
        ax.scatter([r[m]["fp_per_min"] for r in mid], [r[m]["tpr"] for r in mid], s=18,
                   c="tab:gray", label="between", alpha=0.6)
        ax.axvline(0.5, ls=":", c="k")
        ax.axhline(0.9, ls=":", c="k")
        ax.set_title(m)
        ax.set_xlabel("false positives [1/min]")
    axes[0].set_ylabel("true-positive rate")
    axes[0].legend(loc="lower right")
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, OUT_DEFAULT)
    ap.add_argument("--ours-average-s", type=float,
                    help="an experiment: ours with this moving-average window [s] (default 1)")
    ap.add_argument("--ours-pipelines", nargs="+", choices=PIPELINES,
                    help="an experiment: ours chooses only among these pipelines")
    ap.add_argument("--ours-target-fp-per-min", type=float,
                    help="an experiment: ours calibrated for this false-positive rate [1/min] "
                         "(default 0.5)")
    args = ap.parse_args(argv)
    if args.ours_target_fp_per_min is not None:
        OURS["target_fp_per_min"] = args.ours_target_fp_per_min
    if args.ours_average_s is not None:
        OURS["average_s"] = args.ours_average_s
    if args.ours_pipelines:
        OURS["pipelines"] = tuple(args.ours_pipelines)
    rows, wall_s = run(evaluate_user, seeds(args), args.jobs, _describe)
    out = Path(args.out)
    lines = [f"# Brain switch on the {args.population} population", "",
             f"`.venv/bin/python scripts/bci_population.py "
             f"{population_options(args, OUT_DEFAULT)}` ({wall_s:.0f} s)", "", *summary(rows), "",
             f"![TPR against FP/min per user]({out.with_suffix('.png').name})", ""]
    report(out, rows, lines, plot)
    return 0


def _describe(r: dict[str, Any]) -> str:
    o, p = r["ours"], r["plain"]
    return (f"gain {r['peak_gain']:.2f} ours {o['tpr']:.2f}@{o['fp_per_min']:.2f} "
            f"{'U' if o['usable'] else '-'}  plain {p['tpr']:.2f}@{p['fp_per_min']:.2f} "
            f"{'U' if p['usable'] else '-'}")


if __name__ == "__main__":
    sys.exit(main())
