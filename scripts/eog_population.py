"""Evaluate the gaze commands on a synthetic *population*, beside the seed's plain method.

Usage::

    .venv/bin/python scripts/eog_population.py [--population dev|test] [--n 60] [--jobs 2]
        [--out docs/results/eog_population]

Each user (``eog.population.draw_user``, seeded) gives a calibration and a test session (16
classes x 5 trials, 6 blink and 6 rest trials each). Ours (``eog.classify.GazeCalibrator``) and
the seed's plain centroid + k-NN (``eog.plain.PlainGazeClassifier``) fit on the calibration
session; the test session is classified cue-based (16-class accuracy on the gaze trials; share
of blink/rest trials given no command) and, for ours, cue-free (``eog detect``'s detector: a
command counts as correct when its onset lies in a gaze trial and its class is that trial's;
false commands per minute outside the gaze trials; decision latency after the saccade onset).
``dev`` seeds are for development; ``test`` seeds (from 100000) only for the final report.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from population_common import add_arguments, distribution, population_options, run, seeds, write

from eog.classify import SACCADE_LAMBDAS, GazeCalibrator
from eog.commands import run_detector
from eog.directions import GazeClass, parse_trial_label
from eog.dsp import SEED_LOWPASS_HZ, SPEED_CUTOFFS_HZ
from eog.online import GazeDetector
from eog.plain import PlainGazeClassifier
from eog.population import draw_user, make_session
from eog.scoring import score_commands

OUT_DEFAULT = "docs/results/eog_population"


def evaluate_user(seed: int, lowpass_hz: float = SEED_LOWPASS_HZ) -> dict[str, Any]:
    """Both methods on one user: cue-based accuracy, null trials, ours cue-free."""
    warnings.simplefilter("ignore")
    rng = np.random.default_rng(seed)
    user = draw_user(rng)
    cal_rec, test = make_session(rng, user), make_session(rng, user)
    kinds = [parse_trial_label(a.text) for a in test.annotations]
    row: dict[str, Any] = {"seed": seed, "user": user.as_dict()}
    try:
        ours = GazeCalibrator(lowpass_hz=lowpass_hz).fit(cal_rec)
        got = [r.gaze for r in ours.classify(test)]
    except Exception as err:  # a calibration that fails is a result, not a crash
        row["ours"] = {"error": str(err)[:200], "acc16": 0.0, "null_quiet": 0.0}
        ours, got = None, None
    if got is not None and ours is not None:
        row["ours"] = _cue_scores(got, kinds)
        row["ours"] |= _cue_free(ours, test)
        row["ours"]["pipeline"] = ours.pipeline_
        row["ours"]["saccade_lambda"] = ours.saccade_lambda_
        row["ours"]["speed_cutoff_hz"] = ours.speed_cutoff_hz_
    plain = PlainGazeClassifier().fit(cal_rec)
    row["plain"] = _cue_scores(list(plain.classify(test)), kinds)
    return row


def _cue_scores(got: list[GazeClass | None], kinds: list[Any]) -> dict[str, float]:
    gaze = [(g, k) for g, k in zip(got, kinds, strict=True) if isinstance(k, GazeClass)]
    null = [g for g, k in zip(got, kinds, strict=True) if isinstance(k, str)]
    return {"acc16": float(np.mean([g == k for g, k in gaze])),
            "null_quiet": float(np.mean([g is None for g in null])) if null else 1.0}


def _cue_free(cal: Any, test: Any, fed: Any = None) -> dict[str, float]:
    """Score the cue-free detector over ``fed`` (default ``test``) against ``test``'s trials."""
    cmds = run_detector(GazeDetector(cal, test.fs_hz), fed or test, "EOG H", "EOG V")
    s = score_commands(cmds, test.annotations, test.duration_s)
    return {"cf_correct": s.correct_fraction, "cf_false_per_min": s.false_per_min,
            "cf_latency_s": float(np.median(s.latencies_s)) if s.latencies_s else float("nan")}


def summary(rows: list[dict[str, Any]]) -> list[str]:
    """Markdown lines: distributions per method and the users where ours is worse."""
    lines = [f"{len(rows)} users.", "", "| method | 16-class accuracy | blink/rest given no "
             "command | cue-free correct | cue-free false/min | cue-free latency [s] |",
             "|---|---|---|---|---|---|"]
    for m in ("ours", "plain"):
        cf = [r[m] for r in rows if "cf_correct" in r[m]]
        false_per_min = distribution([c["cf_false_per_min"] for c in cf], "high")
        lines.append(f"| {m} | {distribution([r[m]['acc16'] for r in rows])} | "
                     f"{distribution([r[m]['null_quiet'] for r in rows])} | "
                     f"{distribution([c['cf_correct'] for c in cf]) if cf else '-'} | "
                     f"{false_per_min if cf else '-'} | "
                     f"{distribution([c['cf_latency_s'] for c in cf], 'high') if cf else '-'} |")
    worse = [r["seed"] for r in rows if r["ours"]["acc16"] < r["plain"]["acc16"] - 1e-9]
    lines += ["", f"Users where ours classifies worse than plain: {len(worse)}/{len(rows)} "
                  f"(seeds {worse[:20]})", "",
              "Pipelines chosen by cross-validation (ours): " + ", ".join(
                  f"{p} {sum(r['ours'].get('pipeline') == p for r in rows)}"
                  for p in ("excursion", "trial-centroid")),
              "(cue-free detection runs the excursion pipeline for every user)", "",
              "Saccade thresholds chosen by cross-validation (ours, x the speed noise): " +
              ", ".join(f"{lam:g}: {sum(r['ours'].get('saccade_lambda') == lam for r in rows)}"
                        for lam in SACCADE_LAMBDAS), "",
              "Speed low-passes chosen by cross-validation (ours): " +
              ", ".join(f"{hz:g} Hz: {sum(r['ours'].get('speed_cutoff_hz') == hz for r in rows)}"
                        for hz in SPEED_CUTOFFS_HZ), "",
              *cue_free_by_recording(rows)]
    return lines


def cue_free_by_recording(rows: list[dict[str, Any]]) -> list[str]:
    """Markdown: ours cue-free, continuous recordings apart from stitched baseline-corrected."""
    lines = ["| recordings | users | cue-free correct | cue-free false/min |", "|---|---|---|---|"]
    for name, stitched in (("continuous", False), ("baseline-corrected epochs end to end", True)):
        sel = [r["ours"] for r in rows
               if "cf_correct" in r["ours"] and bool(r["user"]["baseline_corrected"]) == stitched]
        if sel:
            lines.append(f"| {name} | {len(sel)} | "
                         f"{distribution([c['cf_correct'] for c in sel])} | "
                         f"{distribution([c['cf_false_per_min'] for c in sel], 'high')} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, OUT_DEFAULT)
    ap.add_argument("--lowpass-hz", type=float, default=SEED_LOWPASS_HZ,
                    help="ours: the preprocessing's upper edge [Hz] (default: the seed's)")
    args = ap.parse_args(argv)
    rows, wall_s = run(partial(evaluate_user, lowpass_hz=args.lowpass_hz), seeds(args),
                       args.jobs, _describe)
    lines = [f"# Gaze commands on the {args.population} population", "",
             f"`.venv/bin/python scripts/eog_population.py {population_options(args, OUT_DEFAULT)} "
             f"--lowpass-hz {args.lowpass_hz:g}` ({wall_s:.0f} s)", "",
             *summary(rows), ""]
    write(Path(args.out), rows, lines)
    print("\n".join(lines[4:]))
    return 0


def _describe(r: dict[str, Any]) -> str:
    return f"ours {r['ours']['acc16']:.2f} plain {r['plain']['acc16']:.2f}"


if __name__ == "__main__":
    sys.exit(main())
