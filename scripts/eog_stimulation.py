"""Gaze commands while the legs are stimulated: false commands with stimulation off and on.

Usage::

    .venv/bin/python scripts/eog_stimulation.py [--population dev|test] [--n 30] [--jobs 2]
        [--peak-ratio 50] [--out docs/results/eog_stimulation]

Each user (``eog.population``, seeded) calibrates on a session without stimulation; the
cue-free detector (``eog detect``'s) then runs over a test session as recorded ("off") and with
FES cycling's artefacts on both EOG channels for its whole length ("on": the example
profile's eight channels at 40 Hz and 35 rpm; pulse spikes ``--peak-ratio`` x 1.2 uV at the
channel that takes most, per-channel and per-electrode transfer drawn per user; head and cable
motion at the cadence, 5-30 uV; ``bci.stim_artifacts``). The gaze detector does not yet
handle stimulation artefacts (issue 23, item 4, open): this measures what they do to it.
False commands per minute outside the gaze trials and correct commands are compared; issue
23's target: <= 0.2 false commands per minute from stimulation and pedalling.
"""

from __future__ import annotations

import argparse
import warnings
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from eog_population import _cue_free
from population_common import add_arguments, distribution, report, run, seeds

from bci.stim_artifacts import ArtifactPatient, StimPeriod, artifact_signals
from eog.classify import GazeCalibrator
from eog.directions import parse_trial_label
from eog.dsp import SEED_LOWPASS_HZ
from eog.population import draw_user, make_session
from gateway.recordings import Recording

PEAK_RATIO = 50.0


def with_artifacts(rec: Recording, rng: np.random.Generator, peak_ratio: float) -> Recording:
    """Return the EOG recording with FES-cycling artefacts on ``EOG H`` and ``EOG V``."""
    n = rec.data.shape[1]
    patient = ArtifactPatient.draw(rng, peak_ratio=peak_ratio, beta_uV=1.2)
    period = StimPeriod(0.0, n / rec.fs_hz, angle0_rad=float(rng.uniform(0, 2 * np.pi)))
    art = artifact_signals(n, rec.fs_hz, [period], patient, rng)
    data = rec.data.copy()
    data[rec.labels.index("EOG H")] += art[0]
    data[rec.labels.index("EOG V")] += art[1]
    return Recording(data, rec.fs_hz, rec.labels, rec.units, rec.annotations, rec.source)


def evaluate_user(seed: int, peak_ratio: float = PEAK_RATIO,
                  lowpass_hz: float = SEED_LOWPASS_HZ) -> dict[str, Any]:
    """Calibrate without stimulation; run the cue-free detector with stimulation off and on."""
    warnings.simplefilter("ignore")
    rng = np.random.default_rng(seed)
    user = draw_user(rng)
    cal, test = make_session(rng, user), make_session(rng, user)
    stim = with_artifacts(test, np.random.default_rng([seed, 23]), peak_ratio)
    kinds = [parse_trial_label(a.text) for a in test.annotations]
    row: dict[str, Any] = {"seed": seed, "fs_hz": user.fs_hz}
    try:
        fitted = GazeCalibrator(lowpass_hz=lowpass_hz).fit(cal)
    except Exception as err:  # a calibration that fails is a result, not a crash
        row["error"] = str(err)[:200]
        return row
    row["usable"] = bool(fitted.usable_)
    row["off"] = _cue_free(fitted, test, kinds)
    row["on"] = _cue_free(fitted, stim, kinds)
    return row


def summary(rows: list[dict[str, Any]]) -> list[str]:
    """Markdown: cue-free false commands and correct commands, off against on."""
    ok = [r for r in rows if "on" in r]
    lines = [f"{len(ok)} of {len(rows)} users calibrated.", "",
             "| condition | false commands/min | correct commands |", "|---|---|---|"]
    for c in ("off", "on"):
        lines.append(f"| {c} | {distribution([r[c]['cf_false_per_min'] for r in ok], 'high')} "
                     f"| {distribution([r[c]['cf_correct'] for r in ok])} |")
    added = [r["on"]["cf_false_per_min"] - r["off"]["cf_false_per_min"] for r in ok]
    lines += ["", f"False commands the stimulation added (mean on - off): "
                  f"{np.mean(added):+.3f}/min"]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, "docs/results/eog_stimulation")
    ap.add_argument("--peak-ratio", type=float, default=PEAK_RATIO,
                    help="pulse spike over 1.2 uV at the channel that takes most")
    ap.add_argument("--lowpass-hz", type=float, default=SEED_LOWPASS_HZ,
                    help="the preprocessing's upper edge [Hz] (default: the seed's)")
    args = ap.parse_args(argv)
    rows, wall_s = run(partial(evaluate_user, peak_ratio=args.peak_ratio,
                               lowpass_hz=args.lowpass_hz), seeds(args), args.jobs, _describe)
    out = Path(args.out)
    lines = [f"# Gaze commands with stimulation off and on ({args.population} population)", "",
             f"`.venv/bin/python scripts/eog_stimulation.py --population {args.population} "
             f"--n {args.n} --peak-ratio {args.peak_ratio:g} --lowpass-hz {args.lowpass_hz:g}` "
             f"({wall_s:.0f} s)", "",
             *summary(rows), ""]
    report(out, rows, lines)
    return 0


def _describe(r: dict[str, Any]) -> str:
    if "on" not in r:
        return "calibration failed"
    return "  ".join(f"{c} {r[c]['cf_false_per_min']:.2f}/min {r[c]['cf_correct']:.2f}"
                     for c in ("off", "on"))


if __name__ == "__main__":
    raise SystemExit(main())
