"""How far a band-power brain switch can go on a population: calibrated on the test itself.

Usage::

    .venv/bin/python scripts/bci_oracle.py [--population dev] [--n 60] [--jobs 2]
        [--ours docs/results/bci_population.json] [--out docs/results/bci_ceiling]

A ceiling, not a method: for each user of ``scripts/bci_population.py`` (same seeds, same
test recording) the switch is calibrated *on the test recording it is then scored on*, so
its threshold and dwell are the in-sample best at <= 0.5 false positives per minute:

- ``plain_in_sample``: the seed's 20-30 Hz band;
- ``true_band_in_sample``: the user's own band (the stronger of its rebound and ERS, centre
  +/- half its width, as drawn by ``bci.population.draw_user``);
- ``search_in_sample``: the best of the searched bands (14-35 Hz, 4-10 Hz wide);
- ``discriminant_in_sample``: the discriminant fitted on the test recording.

If even these do not reach the issue's target on the responders, the target is out of reach
of the switch's structure (band power, 1 s average, threshold, dwell) on these users, and
what separates ours from it is shown by the gap to ``bci_population.py``'s ``ours``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from population_common import add_arguments, distribution, run, seeds, write

from bci.calibrate import BrainSwitchCalibrator, CalibrationData
from bci.commands import run_detector
from bci.metrics import score
from bci.population import BrainUser, draw_user, make_session
from bci.selection import trace
from safety.errors import FesError

COMMON: dict[str, Any] = {"target_fp_per_min": 0.5, "subtract_stimulation": False,
                          "refine_stimulation": False}


def true_band(user: BrainUser) -> tuple[float, float]:
    """The stronger response's band [Hz] (centre +/- half its width, at least 4 Hz wide)."""
    if user.rebound_gain >= user.ers_gain:
        c, w = user.rebound_hz, user.rebound_width_hz
    else:
        c, w = user.ers_hz, user.ers_width_hz
    w = max(w, 4.0)
    return (round(c - w / 2, 1), round(c + w / 2, 1))


def measured_rise(user: BrainUser, seed: int, n_trials: int = 60) -> float:
    """The user's band power after (or during) imagery over rest, as an ERS map would show.

    A clean session of ``n_trials`` (no EMG, blinks or mains; its own seed, so the scored
    recordings are untouched): the 1 s band power in :func:`true_band`, averaged over the
    trials at each time from the onset, its peak from 0.5 s after the onset to 4 s after the
    imagery ends, over its mean from 3 to 0.5 s before the onsets.
    """
    clean = replace(user, emg_per_min=0.0, blinks_per_min=0.0, mains_uV=0.0,
                    distractor_fraction=0.0)
    rec = make_session(np.random.default_rng(10**7 + seed), clean, kind="test",
                       n_trials=n_trials)
    tr = trace(rec.derivation("Cz-FCz"), rec.fs_hz, true_band(user), average_s=1.0,
               mains_hz=())
    step = tr.t_s[1] - tr.t_s[0]
    rel = np.arange(-3.0, 8.0 + 4.0, step)
    onsets = [e.onset_s for e in rec.events("feet")]
    avg = np.mean([np.interp(o + rel, tr.t_s, tr.power) for o in onsets], axis=0)
    peak = avg[(rel >= 0.5) & (rel <= 8.0)].max()  # imagery 4 s + 4 s after
    return float(peak / avg[(rel >= -3.0) & (rel <= -0.5)].mean())


def settings(user: BrainUser) -> dict[str, dict[str, Any]]:
    """The in-sample calibrators."""
    band = true_band(user)
    return {"plain_in_sample": {"pipelines": ("plain",)},
            "true_band_in_sample": {"pipelines": ("band-search",), "band_range_hz": band,
                                    "band_widths_hz": (band[1] - band[0],)},
            "search_in_sample": {"pipelines": ("band-search",)},
            "discriminant_in_sample": {"pipelines": ("discriminant",)}}


def evaluate_user(seed: int) -> dict[str, Any]:
    """Same user and test recording as ``bci_population.py``; calibrate on the test."""
    rng = np.random.default_rng(seed)
    user = draw_user(rng)
    make_session(rng, user, kind="calibration")  # drawn so that the test is the same
    test = make_session(rng, user, kind="test", idle_s=120.0)
    events = list(CalibrationData.from_recording(test, "Cz-FCz", "feet").events)
    x = test.derivation("Cz-FCz")
    row: dict[str, Any] = {"seed": seed, "responder": user.responder,
                           "non_responder": user.non_responder, "peak_gain": user.peak_gain,
                           "true_band_hz": list(true_band(user)),
                           "measured_rise": measured_rise(user, seed)}
    for name, kw in settings(user).items():
        try:
            fitted = BrainSwitchCalibrator(**(COMMON | kw)).fit(test)
        except FesError as exc:  # a band the rate cannot carry: say so in the row
            row[name] = {"error": str(exc)}
            continue
        m = score(run_detector(fitted.detector(test.fs_hz), x, test.fs_hz), events,
                  test.duration_s)
        row[name] = {"tpr": m.tpr, "fp_per_min": m.fp_per_min, "band_hz": list(fitted.band_hz_)}
    return row


def summary(rows: list[dict[str, Any]], ours: dict[int, dict[str, Any]] | None = None
            ) -> list[str]:
    """Per slice of users, the distributions per in-sample calibrator (and ours, if given)."""
    slices = {"responders (rhythm power gain >= 2)": [r for r in rows if r["responder"]],
              "measured band power rise >= 2x": [r for r in rows if r["measured_rise"] >= 2],
              "measured band power rise >= 3x": [r for r in rows if r["measured_rise"] >= 3]}
    lines = ["| users | in-sample calibrator | TPR | FP/min | TPR >= 0.9 at <= 0.5 FP/min |",
             "|---|---|---|---|---|"]
    for label, sel in slices.items():
        for name in [*settings(BrainUser()), *(("ours", "plain") if ours else ())]:
            ok = ([ours[r["seed"]][name] for r in sel] if name in ("ours", "plain") and ours
                  else [r[name] for r in sel if "tpr" in r[name]])
            good = sum(m["tpr"] >= 0.9 and m["fp_per_min"] <= 0.5 for m in ok)
            lines.append(f"| {label}, {len(sel)} | {name} | "
                         f"{distribution([m['tpr'] for m in ok], 'low')} | "
                         f"{distribution([m['fp_per_min'] for m in ok], 'high')} | "
                         f"{good}/{len(ok)} |")
    rises = [r["measured_rise"] for r in rows if r["responder"]]
    lines += ["", "Measured band power rise of the responders: "
              + distribution(rises, "low")]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, "docs/results/bci_ceiling")
    ap.add_argument("--ours", type=Path, help="a bci_population.py JSON of the same users: "
                    "its ours and plain (calibrated on the calibration) beside the ceilings")
    args = ap.parse_args(argv)
    rows, wall_s = run(evaluate_user, seeds(args), args.jobs, _describe)
    ours = ({r["seed"]: r for r in json.loads(args.ours.read_text())} if args.ours else None)
    lines = [f"# Brain switch calibrated on its own test ({args.population}, a ceiling)", "",
             f"`.venv/bin/python scripts/bci_oracle.py --population {args.population} "
             f"--n {args.n}` ({wall_s:.0f} s)", "", *summary(rows, ours), ""]
    write(Path(args.out), rows, lines)
    print("\n".join(lines[4:]))
    return 0


def _describe(r: dict[str, Any]) -> str:
    return f"gain {r['peak_gain']:.2f} rise {r['measured_rise']:.2f} " + " ".join(
        f"{k.split('_')[0]} {v['tpr']:.2f}@{v['fp_per_min']:.2f}" for k, v in r.items()
        if isinstance(v, dict) and "tpr" in v)


if __name__ == "__main__":
    sys.exit(main())
