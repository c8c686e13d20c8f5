"""Gaze on labelled *trial sets* like the public ones: 4 directions, blinks, rest, short epochs.

Issue 17 reports two real labelled sets (4 directions + blink + rest, trials of about 1.4 s,
already band-limited and baseline-corrected) on which ours got 0.70 and 0.85 of the directions
where the seed's plain centroid + k-NN got 0.95 and 0.96. This script builds such sets from
the population's users (:mod:`eog.population`): one session of 4 directions (one size, the
user's long look), blink and rest trials; then only the epochs are kept (``--pre-s`` before each
cue to ``--epoch-s`` after its start), each low-passed (``--lowpass-hz``, zero phase, on the
whole recording first) and baseline-corrected on its own pre-cue part, and the epochs are
concatenated end to end with one annotation ``gaze:DIR`` / ``blink`` / ``rest`` each. Ours
(``GazeCalibrator``) and plain (``PlainGazeClassifier``) are fitted on one half of the epochs
and scored on the other, then the halves swap (two folds, same split for both).

    .venv/bin/python scripts/eog_trial_sets.py --population dev --n 30
"""

from __future__ import annotations

import argparse
import sys
import warnings
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from population_common import add_arguments, distribution, run, seeds, write

from eog.classify import GazeCalibrator
from eog.directions import Direction, GazeClass, Size, parse_trial_label
from eog.plain import PlainGazeClassifier
from eog.population import draw_user, make_session, trial_set
from gateway.recordings import Annotation, Recording

FOUR = (Direction.R, Direction.U, Direction.L, Direction.D)


def halves(rec: Recording, rng: np.random.Generator) -> tuple[Recording, Recording]:
    """Two recordings, each with the annotations of one random half of every kind's trials."""
    by_kind: dict[str, list[Annotation]] = {}
    for a in rec.annotations:
        by_kind.setdefault(a.text, []).append(a)
    first: list[Annotation] = []
    second: list[Annotation] = []
    for group in by_kind.values():
        order = rng.permutation(len(group))
        first += [group[int(k)] for k in order[: len(group) // 2]]
        second += [group[int(k)] for k in order[len(group) // 2:]]
    return (replace(rec, annotations=tuple(sorted(first, key=lambda a: a.onset_s))),
            replace(rec, annotations=tuple(sorted(second, key=lambda a: a.onset_s))))


def _scores(got: list[GazeClass | None], rec: Recording) -> tuple[list[bool], list[bool]]:
    kinds = [parse_trial_label(a.text) for a in rec.annotations]
    gaze = [g is not None and g.direction == k.direction
            for g, k in zip(got, kinds, strict=True) if isinstance(k, GazeClass)]
    quiet = [g is None for g, k in zip(got, kinds, strict=True) if not isinstance(k, GazeClass)]
    return gaze, quiet


def evaluate_user(seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """Ours and plain on one user's trial set, two folds."""
    warnings.simplefilter("ignore")
    rng = np.random.default_rng(seed)
    user = draw_user(rng)
    user = replace(user, trial_s=max(user.trial_s, args.epoch_s - args.pre_s),
                   band_limit_hz=None, baseline_corrected=False)
    session = make_session(rng, user, n_per_class=args.per_class, n_null=args.per_class,
                           directions=FOUR, sizes=(Size.LONG,))
    trials = trial_set(session, pre_s=args.pre_s, epoch_s=args.epoch_s, lowpass_hz=args.lowpass_hz,
                    shift_s=args.shift_s)
    a, b = halves(trials, rng)
    row: dict[str, Any] = {"seed": seed, "user": user.as_dict()}
    for name in ("ours", "plain"):
        gaze: list[bool] = []
        quiet: list[bool] = []
        chosen: list[str] = []
        offsets: list[float] = []
        for cal, test in ((a, b), (b, a)):
            try:
                model: Any = (GazeCalibrator() if name == "ours" else PlainGazeClassifier())
                model.fit(cal)
                got = [r.gaze for r in model.classify(test)] if name == "ours" else list(
                    model.classify(test))
            except Exception as err:  # a calibration that fails is a result
                row[name] = {"error": str(err)[:200], "directions": 0.0, "quiet": 0.0}
                break
            g, q = _scores(got, test)
            gaze += g
            quiet += q
            chosen.append(getattr(model, "pipeline_", "plain"))
            offsets.append(float(getattr(model, "cue_offset_s_", 0.0)))
        else:
            row[name] = {"directions": float(np.mean(gaze)), "quiet": float(np.mean(quiet)),
                         "pipelines": chosen, "cue_offsets_s": offsets}
    return row


def summary(rows: list[dict[str, Any]]) -> list[str]:
    """Distributions of both methods and the users where ours is below plain."""
    lines = ["| method | 4 directions correct | blink/rest given no command |", "|---|---|---|"]
    for m in ("ours", "plain"):
        lines.append(f"| {m} | {distribution([r[m]['directions'] for r in rows])} | "
                     f"{distribution([r[m]['quiet'] for r in rows])} |")
    worse = [r["seed"] for r in rows
             if r["ours"]["directions"] < r["plain"]["directions"] - 1e-9]
    errors = [r["seed"] for r in rows if "error" in r["ours"]]
    return [*lines, "", f"Users where ours is below plain on the directions: {len(worse)}/"
            f"{len(rows)} (seeds {worse})", f"Calibrations that failed (ours): {errors}"]


def main(argv: list[str] | None = None) -> int:
    """Run the evaluation; write ``--out``.md/.json."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, "docs/results/eog_trial_sets")
    ap.add_argument("--per-class", type=int, default=20, help="trials per direction, blink, rest")
    ap.add_argument("--pre-s", type=float, default=0.2, help="epoch start before the cue [s]")
    ap.add_argument("--epoch-s", type=float, default=1.4, help="epoch length [s]")
    ap.add_argument("--lowpass-hz", type=float, default=10.0, help="the sets' low-pass [Hz]")
    ap.add_argument("--shift-s", type=float, default=0.0,
                    help="annotations this much after the cue [s] (a labelling offset)")
    args = ap.parse_args(argv)
    rows, took = run(partial(evaluate_user, args=args), seeds(args), args.jobs,
                     lambda r: f"ours {r['ours']['directions']:.2f} plain "
                               f"{r['plain']['directions']:.2f}")
    cmd = " ".join(["scripts/eog_trial_sets.py", *(argv if argv is not None else sys.argv[1:])])
    head = [f"# Gaze on labelled trial sets ({args.population} population)", "",
            f"`.venv/bin/python {cmd}` ({took:.0f} s)", "",
            f"{len(rows)} users; epochs of {args.epoch_s} s from {args.pre_s} s before the cue, "
            f"{args.lowpass_hz} Hz low-pass, each baseline-corrected; {args.per_class} trials of"
            " each of 4 directions, blink and rest; two folds.", ""]
    write(Path(args.out), rows, head + summary(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
