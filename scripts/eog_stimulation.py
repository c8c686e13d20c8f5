"""Gaze commands while the legs are stimulated: false commands with stimulation off and on.

Usage::

    .venv/bin/python scripts/eog_stimulation.py [--population dev|test] [--n 30] [--jobs 2]
        [--peak-ratio 50] [--lowpass-hz 15] [--out docs/results/eog_stimulation]

Each user (``eog.population``, seeded) calibrates on a session without stimulation; the
cue-free detector (``eog detect``'s) then runs over a test session as recorded ("off") and with
FES cycling's artefacts on both EOG channels for its whole length ("on": the example
profile's eight channels at 40 Hz and 35 rpm; pulse spikes ``--peak-ratio`` x 1.2 uV at the
channel that takes most, per-channel and per-electrode transfer drawn per user; head and cable
motion at the cadence, 5-30 uV; ``bci.stim_artifacts``), once with the pulse trains
annotated as the gateway's ``stim`` tells them (the detector regresses them out,
``eog.stim_cancel``: "on") and once without ("on-blind"). False commands per minute outside the
gaze trials and correct commands are compared; issue 23's target: <= 0.2 false commands per
minute added by stimulation and pedalling.
"""

from __future__ import annotations

import argparse
import warnings
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from eog_population import _cue_free
from population_common import add_arguments, distribution, report, run, save_figure, seeds

from bci.stim_artifacts import ArtifactPatient, StimPeriod, artifact_signals, period_annotations
from eog.classify import GazeCalibrator
from eog.dsp import SEED_LOWPASS_HZ
from eog.population import draw_user, make_session
from gateway.recordings import Recording

PEAK_RATIO = 50.0
TARGET_ADDED_PER_MIN = 0.2
"""Issue 23's bound on the false gaze commands stimulation and pedalling add [1/min]."""
CONDITIONS = ("off", "on", "on-blind")
"""No stimulation; stimulated with the pulses known to the detector; stimulated, not known."""


def with_artifacts(rec: Recording, rng: np.random.Generator, peak_ratio: float,
                   annotate: bool) -> Recording:
    """Return the EOG recording with FES-cycling artefacts on ``EOG H`` and ``EOG V``.

    ``annotate``: the pulse trains as ``stim`` annotations too (what the gateway commanded,
    which the detector then uses), otherwise the detector is blind to them.
    """
    n = rec.data.shape[1]
    patient = ArtifactPatient.draw(rng, peak_ratio=peak_ratio, beta_uV=1.2)
    period = StimPeriod(0.0, n / rec.fs_hz, angle0_rad=float(rng.uniform(0, 2 * np.pi)))
    art = artifact_signals(n, rec.fs_hz, [period], patient, rng)
    data = rec.data.copy()
    data[rec.labels.index("EOG H")] += art[0]
    data[rec.labels.index("EOG V")] += art[1]
    notes = rec.annotations + (period_annotations([period]) if annotate else ())
    return Recording(data, rec.fs_hz, rec.labels, rec.units, notes, rec.source)


def evaluate_user(seed: int, peak_ratio: float = PEAK_RATIO,
                  lowpass_hz: float = SEED_LOWPASS_HZ) -> dict[str, Any]:
    """Calibrate without stimulation; run the cue-free detector with stimulation off and on."""
    warnings.simplefilter("ignore")
    rng = np.random.default_rng(seed)
    user = draw_user(rng)
    cal, test = make_session(rng, user), make_session(rng, user)
    stim = {c: with_artifacts(test, np.random.default_rng([seed, 23]), peak_ratio, c == "on")
            for c in ("on", "on-blind")}
    row: dict[str, Any] = {"seed": seed, "fs_hz": user.fs_hz}
    try:
        fitted = GazeCalibrator(lowpass_hz=lowpass_hz).fit(cal)
    except Exception as err:  # a calibration that fails is a result, not a crash
        row["error"] = str(err)[:200]
        return row
    row["usable"] = bool(fitted.usable_)
    row["off"] = _cue_free(fitted, test)
    for c, rec in stim.items():
        row[c] = _cue_free(fitted, test, rec)
    return row


def summary(rows: list[dict[str, Any]]) -> list[str]:
    """Markdown: cue-free false commands and correct commands, off against on."""
    ok = [r for r in rows if "on" in r]
    lines = [f"{len(ok)} of {len(rows)} users calibrated.", "",
             "| condition | false commands/min | correct commands |", "|---|---|---|"]
    for c in CONDITIONS:
        lines.append(f"| {c} | {distribution([r[c]['cf_false_per_min'] for r in ok], 'high')} "
                     f"| {distribution([r[c]['cf_correct'] for r in ok])} |")
    for c in CONDITIONS[1:]:
        added = [r[c]["cf_false_per_min"] - r["off"]["cf_false_per_min"] for r in ok]
        over = sum(a > TARGET_ADDED_PER_MIN for a in added)
        lines += ["", f"False commands the stimulation added ({c}, mean {c} - off): "
                      f"{np.mean(added):+.3f}/min; users above +{TARGET_ADDED_PER_MIN:g}/min: "
                      f"{over}/{len(added)}"]
    return lines


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Per user: false commands/min and correct commands while stimulating against off."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if "on" in r]
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.2))
    for ax, (k, lim, label) in zip(axes, (("cf_false_per_min", 3.0, "false commands/min"),
                                          ("cf_correct", 1.0, "correct commands")), strict=True):
        for c, mark in (("on", "o"), ("on-blind", "x")):
            ax.scatter([r["off"][k] for r in ok], [r[c][k] for r in ok], s=18, marker=mark,
                       label=c)
        top = max([lim, *[min(r[c][k], 20.0) for r in ok for c in CONDITIONS]])
        ax.plot([0, top], [0, top], "k:")
        ax.set_xlim(0, top)
        ax.set_ylim(0, top)
        ax.set_xlabel(f"{label} without stimulation")
        ax.set_ylabel(f"{label} while stimulating")
        ax.legend()
    save_figure(fig, path)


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
    from_seed = f"--seeds-from {args.seeds_from} " if args.seeds_from else ""
    lines = [f"# Gaze commands with stimulation off and on ({args.population} population)", "",
             f"`.venv/bin/python scripts/eog_stimulation.py --population {args.population} "
             f"{from_seed}--n {args.n} --peak-ratio {args.peak_ratio:g} "
             f"--lowpass-hz {args.lowpass_hz:g}` "
             f"({wall_s:.0f} s)", "",
             *summary(rows), "",
             f"![on against off per user]({out.with_suffix('.png').name})", ""]
    report(out, rows, lines, plot)
    return 0


def _describe(r: dict[str, Any]) -> str:
    if "on" not in r:
        return "calibration failed"
    return "  ".join(f"{c} {r[c]['cf_false_per_min']:.2f}/min {r[c]['cf_correct']:.2f}"
                     for c in CONDITIONS)


if __name__ == "__main__":
    raise SystemExit(main())
