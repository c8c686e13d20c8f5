"""The brain switch stimulated at the clinician's frequency and at one that avoids its band.

Usage::

    .venv/bin/python scripts/bci_stim_frequency.py [--population dev|test] [--n 16] [--jobs 2]
        [--frequency-hz 30] [--allowed-hz 20:50] [--peak-ratio 50]
        [--out docs/results/bci_stim_frequency]

Each user (``bci.population``, seeded, as ``scripts/bci_stimulation.py``) calibrates on a
recording whose last minute is stimulated rest at 30 % at ``--frequency-hz`` (the clinician's
frequency). ``gateway.stim_frequency.choose_frequency`` then picks, in ``--allowed-hz``, the
frequency nearest the clinician's whose harmonics keep 3 Hz from the band the calibration
chose (``python -m bci stim-frequency``). The test recording is scored off, stimulated at the
clinician's frequency ("fixed") and stimulated at the chosen one ("chosen"), with the same
artefact patient and the pulses known to the detector. Methods: ours (the default calibrator)
and the seed's plain switch (20-30 Hz). Writes ``<out>.json``, ``<out>.md``, ``<out>.png``.
"""

from __future__ import annotations

import argparse
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from bci_stimulation import user_recordings
from population_common import add_arguments, distribution, report, run, save_figure, seeds

from bci.calibrate import BrainSwitchCalibrator, CalibrationData, plain_calibrator
from bci.commands import run_detector, span_hz
from bci.metrics import score
from bci.stim_artifacts import ArtifactPatient, StimPeriod, with_stimulation
from gateway.stim_frequency import choose_frequency
from gateway.stim_template import pulses_from_annotations

METHODS = ("ours", "plain")
CONDITIONS = ("off", "fixed", "chosen")
PEAK_RATIO = 50.0


def _stimulated(test: Any, patient: ArtifactPatient, seed: int, frequency_hz: float) -> Any:
    rng = np.random.default_rng([seed, 23, 1])  # the same sway phases at either frequency
    return with_stimulation(test, [StimPeriod(0.0, test.duration_s, frequency_hz=frequency_hz,
                                              angle0_rad=1.0)], patient, rng)


def evaluate_user(seed: int, frequency_hz: float = 30.0,
                  allowed_hz: tuple[float, float] = (20.0, 50.0),
                  peak_ratio: float = PEAK_RATIO) -> dict[str, Any]:
    """Calibrate at the clinician's frequency; score off, at it and at the chosen one."""
    user, cal, test, patient, _ = user_recordings(seed, peak_ratio, frequency_hz)
    events = list(CalibrationData.from_recording(test, "Cz-FCz", "feet").events)
    row: dict[str, Any] = {"seed": seed, "responder": user.responder, "fs_hz": user.fs_hz}
    for name, est in (("ours", BrainSwitchCalibrator()), ("plain", plain_calibrator())):
        t0 = time.perf_counter()
        fitted = est.fit(cal)
        choice = choose_frequency(fitted.band_hz_, test.fs_hz, allowed_hz, frequency_hz)
        row[name] = {"usable": bool(fitted.usable_), "band_hz": list(fitted.band_hz_),
                     "choice": choice.as_dict()}
        for cond, f in (("off", None), ("fixed", frequency_hz), ("chosen", choice.frequency_hz)):
            rec = test if f is None else _stimulated(test, patient, seed, f)
            pulses = None if f is None else pulses_from_annotations(
                [(a.onset_s, a.duration_s or 0.0, a.text) for a in rec.annotations])
            m = score(run_detector(fitted.detector(rec.fs_hz), rec.derivation("Cz-FCz"),
                                   rec.fs_hz, pulses=pulses), events, rec.duration_s)
            row[name][cond] = {"tpr": m.tpr, "fp_per_min": m.fp_per_min}
        row[name]["wall_s"] = time.perf_counter() - t0
    return row


def summary(rows: list[dict[str, Any]], frequency_hz: float) -> list[str]:
    """Markdown: per method, off, fixed and chosen over the users it calls usable."""
    lines = ["| method | users | frequency changed | TPR off | TPR fixed | TPR chosen | "
             "FP/min off | FP/min fixed | FP/min chosen |", "|---|---|---|---|---|---|---|---|---|"]
    for m in METHODS:
        for who, sel in (("usable", [r for r in rows if r[m]["usable"]]), ("all", rows)):
            if not sel:
                lines.append(f"| {m} | 0 {who} | | | | | | | |")
                continue
            changed = sum(r[m]["choice"]["changed"] for r in sel)
            cells = [distribution([r[m][c]["tpr"] for r in sel], "low") for c in CONDITIONS]
            cells += [distribution([r[m][c]["fp_per_min"] for r in sel], "high")
                      for c in CONDITIONS]
            lines.append(f"| {m} | {len(sel)} {who} | {changed}/{len(sel)} | "
                         + " | ".join(cells) + " |")
    for m in METHODS:
        sel = [r for r in rows if r[m]["choice"]["changed"]]
        if sel:
            fp = {c: float(np.mean([r[m][c]["fp_per_min"] for r in sel])) for c in CONDITIONS}
            tpr = {c: float(np.mean([r[m][c]["tpr"] for r in sel])) for c in CONDITIONS}
            lines += ["", f"{m}, the {len(sel)} users whose frequency was changed "
                      f"(from {frequency_hz:g} Hz): mean FP/min off {fp['off']:.2f}, fixed "
                      f"{fp['fixed']:.2f}, chosen {fp['chosen']:.2f}; mean TPR off "
                      f"{tpr['off']:.2f}, fixed {tpr['fixed']:.2f}, chosen {tpr['chosen']:.2f}"]
    return lines


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Per usable user: FP/min stimulated at the fixed and at the chosen frequency, against off."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METHODS), figsize=(5 * len(METHODS), 4.2))
    for ax, m in zip(axes, METHODS, strict=True):
        sel = [r for r in rows if r[m]["usable"]]
        off = [r[m]["off"]["fp_per_min"] for r in sel]
        for cond, mark in (("fixed", "x"), ("chosen", "o")):
            ax.scatter(off, [r[m][cond]["fp_per_min"] for r in sel], marker=mark, label=cond)
        top = max([3.0, *off, *[r[m][c]["fp_per_min"] for r in sel for c in CONDITIONS]])
        ax.plot([0, top], [0, top], "k:")
        ax.set_xlabel("FP/min without stimulation")
        ax.set_ylabel("FP/min while stimulating")
        ax.set_title(f"{m} ({len(sel)} usable)")
        ax.legend()
    save_figure(fig, path)


def _describe(r: dict[str, Any]) -> str:
    return ", ".join(f"{m} {r[m]['choice']['frequency_hz']:g} Hz FP "
                     + "/".join(f"{r[m][c]['fp_per_min']:.2f}" for c in CONDITIONS)
                     for m in METHODS)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap, "docs/results/bci_stim_frequency")
    ap.add_argument("--frequency-hz", type=float, default=30.0,
                    help="the clinician's frequency (calibration and 'fixed') [Hz]")
    ap.add_argument("--allowed-hz", default="20:50", help="what the clinician allows [Hz]")
    ap.add_argument("--peak-ratio", type=float, default=PEAK_RATIO,
                    help="pulse spike at Cz over the user's beta RMS")
    args = ap.parse_args(argv)
    rows, wall_s = run(partial(evaluate_user, frequency_hz=args.frequency_hz,
                               allowed_hz=span_hz(args.allowed_hz),
                               peak_ratio=args.peak_ratio),
                       seeds(args), args.jobs, _describe)
    out = Path(args.out)
    lines = [f"# Brain switch stimulated at {args.frequency_hz:g} Hz and at a frequency that "
             f"avoids its band ({args.population} population)", "",
             f"`.venv/bin/python scripts/bci_stim_frequency.py --population {args.population} "
             f"--n {args.n} --frequency-hz {args.frequency_hz:g} --allowed-hz {args.allowed_hz} "
             f"--peak-ratio {args.peak_ratio:g}` ({wall_s:.0f} s)", "",
             *summary(rows, args.frequency_hz), "",
             f"![FP/min at the fixed and the chosen frequency]({out.with_suffix('.png').name})",
             ""]
    report(out, rows, lines, plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
