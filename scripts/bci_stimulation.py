"""The brain switch while the legs are stimulated: the same users with stimulation off and on.

Usage::

    .venv/bin/python scripts/bci_stimulation.py [--population dev|test] [--n 40] [--jobs 2]
        [--peak-ratio 50] [--out docs/results/bci_stimulation]

Each user (``bci.population.draw_user``, seeded) gives a calibration recording (its last
minute stimulated rest at 30 % of the session's level, as a protocol would calibrate with
tolerable stimulation) and a test recording (20 feet trials, distractors, 2 min idle). The test
recording is scored twice by the streaming detector (32 ms chunks): as recorded ("off") and
with the artefacts of FES cycling added ("on": the example profile's eight channels in their
arcs at 40 Hz and 35 rpm for the whole session, pulse artefacts whose spike at Cz is
``--peak-ratio`` x the user's beta RMS, pedalling motion; ``bci.stim_artifacts``, the
patient's transfer drawn from the user's seed). Same brain, same trials: the difference is the
stimulation alone. Methods: ours (``BrainSwitchCalibrator``: artefacts subtracted with the
template learned on the calibration's stimulated minute, ``gateway.stim_template``, then with
the waveforms learned on the session's own stimulation once they hold enough pulses), ours with
the calibration's template only, ours without the subtraction, and the seed's plain switch.
Writes ``<out>.json``, ``<out>.md``, ``<out>.png``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import population_common as pop

from bci.calibrate import BrainSwitchCalibrator, CalibrationData, plain_calibrator
from bci.commands import run_detector
from bci.metrics import Event, score
from bci.online import BrainSwitchDetector
from bci.population import BrainUser, draw_user, make_session
from bci.stim_artifacts import (
    CALIBRATION_STIM_S,
    ArtifactPatient,
    StimPeriod,
    with_stimulated_rest,
    with_stimulation,
)
from gateway.recordings import Recording
from gateway.stim_template import Pulses, pulses_from_annotations
from plant_sim.e2e import STOP_SWITCH_FP_PER_MIN

OUT_DEFAULT = "docs/results/bci_stimulation"

ALL_METHODS = ("ours", "ours-template-only", "ours-no-subtraction", "plain", "ours-stop-switch")
"""``ours``: the calibration's template, refined on the session's own stimulation (the default);
``ours-template-only``: the calibration's template alone (before issue 23's refinement);
``ours-stop-switch``: ours calibrated for a stop switch's rate, ``target_fp_per_min`` 0.1 (as
``./run demo``; ``docs/results/stop_switch_rate.md``)."""
DEFAULT_METHODS = ALL_METHODS[:4]
METHODS: tuple[str, ...] = DEFAULT_METHODS
"""The methods of this run (``--methods``; the workers inherit it)."""
PEAK_RATIO = 50.0


UserRecordings = tuple[BrainUser, Recording, Recording, ArtifactPatient, np.random.Generator]


def user_recordings(seed: int, peak_ratio: float, frequency_hz: float = 40.0) -> UserRecordings:
    """A user's calibration (its last minute stimulated at 30 %) and clean test recording.

    Also the user, the artefact patient and the generator the artefacts go on drawing from.
    """
    rng = np.random.default_rng(seed)
    user = draw_user(rng)
    cal = make_session(rng, user, kind="calibration", idle_s=CALIBRATION_STIM_S)
    test = make_session(rng, user, kind="test", idle_s=120.0)
    art_rng = np.random.default_rng([seed, 23])
    patient = ArtifactPatient.draw(art_rng, peak_ratio=peak_ratio, beta_uV=user.beta_uV)
    cal = with_stimulated_rest(cal, patient, art_rng, frequency_hz=frequency_hz)
    return user, cal, test, patient, art_rng


def stimulated(test: Recording, patient: ArtifactPatient, art_rng: np.random.Generator
               ) -> tuple[Recording, Pulses, list[Event]]:
    """The test session stimulated throughout (40 Hz, 35 rpm), its pulses and its events."""
    stim = with_stimulation(test, [StimPeriod(0.0, test.duration_s,
                                              angle0_rad=float(art_rng.uniform(0, 6.28)))],
                            patient, art_rng)
    pulses = pulses_from_annotations([(a.onset_s, a.duration_s or 0.0, a.text)
                                      for a in stim.annotations])
    return stim, pulses, list(CalibrationData.from_recording(test, "Cz-FCz", "feet").events)


def evaluate_user(seed: int, peak_ratio: float = PEAK_RATIO) -> dict[str, Any]:
    """Calibrate on the clean calibration; score the test session with stimulation off and on."""
    user, cal, test, patient, art_rng = user_recordings(seed, peak_ratio)
    stim, pulses, events = stimulated(test, patient, art_rng)
    row: dict[str, Any] = {"seed": seed, "responder": user.responder, "fs_hz": user.fs_hz,
                           "peak_gain": user.peak_gain}
    ests = {"ours": BrainSwitchCalibrator,
            "ours-no-subtraction": partial(BrainSwitchCalibrator, subtract_stimulation=False),
            "plain": plain_calibrator,
            "ours-stop-switch": partial(BrainSwitchCalibrator,
                                        target_fp_per_min=STOP_SWITCH_FP_PER_MIN)}
    wanted = [n for n in ests if n in METHODS or (n == "ours" and "ours-template-only" in METHODS)]
    for name in wanted:
        est = ests[name]()
        t0 = time.perf_counter()
        fitted = est.fit(cal)
        variants = [v for v in [(name, est.refine_stimulation),
                                *([("ours-template-only", False)] if name == "ours" else [])]
                    if v[0] in METHODS]
        for shown, refine in variants:
            row[shown] = {"usable": bool(fitted.usable_), "fit_s": time.perf_counter() - t0}
            for cond, rec in (("off", test), ("on", stim)):
                det = BrainSwitchDetector(replace(fitted.params(rec.fs_hz),
                                                  refine_stimulation=refine))
                m = score(run_detector(det, rec.derivation("Cz-FCz"), rec.fs_hz,
                                       pulses=pulses if cond == "on" else None),
                          events, rec.duration_s)
                row[shown][cond] = {"tpr": m.tpr, "fp_per_min": m.fp_per_min}
    return row


def summary(rows: list[dict[str, Any]]) -> list[str]:
    """Markdown: per method, off against on over the users it calls usable."""
    lines = ["| method | users (usable) | TPR off | TPR on | FP/min off | FP/min on | "
             "mean TPR on/off | mean FP/min on - off |", "|---|---|---|---|---|---|---|---|"]
    for m in METHODS:
        sel = [r for r in rows if r[m]["usable"]]
        if not sel:
            lines.append(f"| {m} | 0 | | | | | | |")
            continue
        tpr = {c: [r[m][c]["tpr"] for r in sel] for c in ("off", "on")}
        fp = {c: [r[m][c]["fp_per_min"] for r in sel] for c in ("off", "on")}
        ratio = np.mean(tpr["on"]) / max(np.mean(tpr["off"]), 1e-9)
        cells = [pop.distribution(tpr[c], "low") for c in ("off", "on")] + [
            pop.distribution(fp[c], "high") for c in ("off", "on")]
        lines.append(f"| {m} | {len(sel)} | {' | '.join(cells)} | {ratio:.3f} | "
                     f"{np.mean(fp['on']) - np.mean(fp['off']):+.3f} |")
    return lines


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Per user: TPR and FP/min with stimulation on against off, per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(METHODS), figsize=(4 * len(METHODS), 7.5), squeeze=False)
    for j, m in enumerate(METHODS):
        sel = [r for r in rows if r[m]["usable"]]
        for i, (k, lim) in enumerate((("tpr", 1.0), ("fp_per_min", 3.0))):
            ax = axes[i, j]
            ax.scatter([r[m]["off"][k] for r in sel], [r[m]["on"][k] for r in sel], s=18)
            top = max([lim, *[r[m][c][k] for r in sel for c in ("off", "on")]])
            ax.plot([0, top], [0, top], "k:")
            ax.set_xlabel(f"{k} without stimulation")
            ax.set_ylabel(f"{k} while stimulating")
            ax.set_title(f"{m} ({len(sel)} usable)")
    pop.save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    pop.add_arguments(ap, OUT_DEFAULT)
    ap.add_argument("--peak-ratio", type=float, default=PEAK_RATIO,
                    help="pulse spike at Cz over the user's beta RMS")
    ap.add_argument("--methods", nargs="+", choices=ALL_METHODS, default=list(DEFAULT_METHODS),
                    help="methods to run (default: the first four)")
    args = ap.parse_args(argv)
    global METHODS
    METHODS = tuple(args.methods)
    ratio = args.peak_ratio
    rows, wall_s = pop.run(partial(evaluate_user, peak_ratio=ratio), pop.seeds(args), args.jobs,
                       _describe)
    out = Path(args.out)
    lines = [f"# Brain switch with stimulation off and on ({args.population} population, "
             f"pulse spikes {ratio:g}x beta)", "",
             f"`.venv/bin/python scripts/bci_stimulation.py "
             f"{pop.population_options(args, OUT_DEFAULT)} --peak-ratio {ratio:g}"
             + ("" if DEFAULT_METHODS == METHODS else f" --methods {' '.join(METHODS)}")
             + f"` ({wall_s:.0f} s)", "", *summary(rows), "",
             f"![on against off per user]({out.with_suffix('.png').name})", ""]
    pop.report(out, rows, lines, plot)
    return 0


def _describe(r: dict[str, Any]) -> str:
    return "  ".join(f"{m} {r[m]['off']['tpr']:.2f}@{r[m]['off']['fp_per_min']:.2f} -> "
                     f"{r[m]['on']['tpr']:.2f}@{r[m]['on']['fp_per_min']:.2f}"
                     f"{'U' if r[m]['usable'] else '-'}" for m in METHODS)


if __name__ == "__main__":
    raise SystemExit(main())
