"""The work behind ``python -m bci`` subcommands (argument parsing lives in ``__main__``)."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bci.calibrate import TARGET_FP_PER_MIN, BrainSwitchCalibrator, CalibrationData
from bci.erds import erds_map, plot_erds
from bci.metrics import chance_tpr, score
from bci.node import BciNode
from bci.online import BrainSwitchDetector
from bci.stim_artifacts import ArtifactPatient, StimPeriod, with_stimulation
from bci.synthetic import EEGUser, make_eeg_session
from gateway.node import announce_calibration, client_config, serve
from gateway.profile import StimProfile
from gateway.recordings import Recording, derivation_labels, read_input, write_recording
from gateway.stim_frequency import choose_frequency
from gateway.stim_template import Pulses, chunk_pulses, recording_pulses
from gateway.tools.calibrate import CalibrationKind, bci_schedule, run_live
from safety.cli import (
    EXIT_NOT_USABLE,
    EXIT_OK,
    emit,
    print_json,
    table,
)
from safety.errors import ConfigError, RecordingError
from safety.limits import StimLimits

_log = logging.getLogger(__name__)

DEFAULT_DERIVATION = "Cz-FCz"
"""The derivation read when neither the command line nor a JSON calibration names one."""
DEFAULT_TARGET_LABEL = "feet"
"""The foot-imagery annotation when neither the command line nor a JSON calibration names one."""

__all__ = ["calibrate", "detect", "erds", "evaluate", "run_detector", "span_hz",
           "stim_frequency", "synth"]



def _crop(rec: Recording, spec: str | None) -> Recording:
    if not spec:
        return rec
    try:
        a, _, b = spec.partition(":")
        lo = float(a) if a else 0.0
        hi = float(b) if b else None
    except ValueError as err:
        raise RecordingError(f"crop must be START:STOP in seconds, got {spec!r}") from err
    if hi is not None and hi <= 0:
        hi = rec.duration_s + hi
    return rec.crop(lo, hi)


def load_calibration(args: argparse.Namespace) -> BrainSwitchCalibrator:
    """Load a JSON calibration, or fit one on a recording (``--calibration``).

    Parameters
    ----------
    args : argparse.Namespace
        ``--calibration`` (a JSON file, or a recording to fit on) and its options.

    Returns
    -------
    BrainSwitchCalibrator
        The fitted calibration.
    """
    path = Path(args.calibration)
    if path.suffix.lower() == ".json":
        return BrainSwitchCalibrator.load(path)
    rec = _crop(read_input(args, path, channels=_derivation(derivation_of(args))),
                getattr(args, "calibration_crop", None))
    return calibrator(args, args.target_label or DEFAULT_TARGET_LABEL).fit(rec)


def calibrator(args: argparse.Namespace, target_label: str) -> BrainSwitchCalibrator:
    """Return the unfitted calibrator the command line asks for.

    Parameters
    ----------
    args : argparse.Namespace
        ``--derivation``, ``--target-fp-per-min`` and ``--extrapolate-fp``.
    target_label : str
        Annotation text of the foot-imagery events.

    Returns
    -------
    BrainSwitchCalibrator
        Not fitted.
    """
    return BrainSwitchCalibrator(
        derivation=derivation_of(args), target_label=target_label,
        target_fp_per_min=getattr(args, "target_fp_per_min", TARGET_FP_PER_MIN),
        extrapolate_fp=bool(getattr(args, "extrapolate_fp", False)))


OFFLINE_CHUNK_S = 10.0
"""Chunk length of the offline commands [s]: the streaming detector gives the same detections
for any chunking (tests/bci/test_online.py); 10 s chunks run an hour of 1 kHz EEG in about
half the time of 1 s chunks (fewer calls, still in the cache; ``bench/bci_detect_cli.py``)."""


def run_detector(detector: BrainSwitchDetector, x: np.ndarray, fs_hz: float,
                 chunk_s: float = OFFLINE_CHUNK_S, pulses: Pulses | None = None) -> list[float]:
    """Feed ``x`` to the streaming detector in chunks of ``chunk_s`` [s]; return detections [s].

    The default is :data:`OFFLINE_CHUNK_S`; a live node's chunks are about 32 ms, which gives
    the same detections (the detector is chunk-invariant, tests/bci/test_online.py) at about
    60 times the cost offline. ``pulses``: the stimulation given meanwhile (each chunk gets
    those up to its end, as a live node learns them from the gateway's ``stim`` before the
    EEG they reach).

    Parameters
    ----------
    detector : BrainSwitchDetector
        A fresh streaming detector.
    x : ndarray
        The derivation [uV].
    fs_hz : float
        Its rate [Hz].
    chunk_s : float
        Chunk length [s].
    pulses : Pulses or None
        The stimulation pulses of the recording, if any.

    Returns
    -------
    list of float
        Detection times [s].
    """
    n = max(1, round(chunk_s * fs_hz))
    found: list[float] = []
    for i in range(0, x.size, n):
        given = chunk_pulses(pulses, i, n, x.size, fs_hz)
        found.extend(detector.update(x[i:i + n], i / fs_hz, given).detections_s)
    return found


def _derivation(*specs: str) -> Callable[[Sequence[str]], list[str]]:
    """Return a chooser of the derivations' channels among a file's.

    Only they are read: other channels may have other rates or NaN.
    """
    def choose(labels: Sequence[str]) -> list[str]:
        names = [n for spec in specs for n in derivation_labels(spec, labels)]
        return list(dict.fromkeys(names))
    return choose


def derivation_of(args: argparse.Namespace, cal: BrainSwitchCalibrator | None = None) -> str:
    """Return the derivation to read: ``--derivation`` when given, else the calibration's.

    Parameters
    ----------
    args : argparse.Namespace
        The command line (``derivation`` None when not given).
    cal : BrainSwitchCalibrator, optional
        The calibration in use: a JSON file knows the derivation it was calibrated on.

    Returns
    -------
    str
        ``A-B`` or one label; ``Cz-FCz`` when neither names one.
    """
    return args.derivation or (cal.derivation if cal is not None else DEFAULT_DERIVATION)


def _input(args: argparse.Namespace, derivation: str) -> tuple[Recording, np.ndarray]:
    rec = _crop(read_input(args, args.input, channels=_derivation(derivation)),
                getattr(args, "input_crop", None))
    return rec, rec.derivation(derivation)


def detect(args: argparse.Namespace) -> int:
    """``detect``: calibrate, then run the streaming switch over the input as if live.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0; an error raises and the CLI prints one line, status 1).
    """
    cal = load_calibration(args)
    derivation = derivation_of(args, cal)
    rec, x = _input(args, derivation)
    found = run_detector(cal.detector(rec.fs_hz), x, rec.fs_hz, args.chunk_s,
                         pulses=recording_pulses(rec))
    emit(args, {"detections_s": [round(d, 6) for d in found],
                 "calibration": _public(cal)}, _detections_text)
    return 0


def _detections_text(obj: dict[str, Any]) -> str:
    c = obj["calibration"]
    q = c["quality"]
    head = (f"calibration: band {c['band_hz'][0]:g}-{c['band_hz'][1]:g} Hz, dwell "
            f"{c['dwell_s']:g} s, {q.get('pipeline', '')}; usable: "
            f"{'yes' if c['usable'] else 'no'} (held-out TPR {q['cv_tpr']:.2f} at "
            f"{q['cv_fp_per_min']:.2f} FP/min)")
    rows = [(k + 1, t) for k, t in enumerate(obj["detections_s"])]
    lines = [head, f"{len(rows)} detections", table(rows, ("#", "t [s]"))]
    m = obj.get("metrics")
    if m:
        lines.append(f"TPR {m['tpr']:.2f} ({m['hits']}/{m['n_events']}, chance "
                     f"{m['chance_tpr']:.2f}), {m['fp_per_min']:.2f} false positives/min, "
                     f"median latency {m['median_latency_s'] or float('nan'):.2f} s")
    return "\n".join(lines)


def evaluate(args: argparse.Namespace) -> int:
    """``evaluate``: :func:`detect` plus the scores against the input's target events.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0; an error raises and the CLI prints one line, status 1).
    """
    cal = load_calibration(args)
    derivation = derivation_of(args, cal)
    rec, x = _input(args, derivation)
    found = run_detector(cal.detector(rec.fs_hz), x, rec.fs_hz, args.chunk_s,
                         pulses=recording_pulses(rec))
    label = args.target_label or cal.target_label
    events = list(CalibrationData.from_recording(rec, derivation, label).events)
    if not events and rec.annotations:
        _log.warning("%s: no %r annotations to score against; its annotations: %s "
                     "(--target-label)", rec.source, label, rec.annotation_texts())
    metrics: dict[str, Any] = dict(score(found, events, rec.duration_s).as_dict())
    metrics["chance_tpr"] = round(chance_tpr(found, events, rec.duration_s, args.seed), 4)
    emit(args, {"detections_s": [round(d, 6) for d in found], "calibration": _public(cal),
                 "metrics": metrics}, _detections_text)
    return 0


def calibrate(args: argparse.Namespace) -> int:
    """``calibrate``: fit on a recording (or a live session), write the JSON, say if usable.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status: 0 when the calibration is usable, 3 when it is not.
    """
    if args.session is not None:
        return run_live(args, CalibrationKind.BCI, bci_schedule(args.trials or 20, seed=args.seed),
                        calibrator(args, "feet").fit)
    cal = load_calibration(args)
    if args.out:
        cal.save(args.out)
    if args.json:
        print_json(cal.to_dict())
    else:
        q = cal.quality_
        unit = " (exp of the score z)" if cal.discriminant_ is not None else " uV^2"
        sys.stdout.write(f"{cal.pipeline_}: band {cal.band_hz_[0]:g}-{cal.band_hz_[1]:g} Hz, "
                         f"threshold {cal.threshold_:.3g}{unit}, dwell {cal.dwell_s_:g} s, "
                         f"refractory "
                         f"{cal.refractory_s_:g} s\nheld-out TPR {q['cv_tpr']:.2f} at "
                         f"{q['cv_fp_per_min']:.2f} FP/min (AUC {q['auc']:.2f})\n"
                         f"{q['verdict']}\n")
    return EXIT_OK if cal.usable_ else EXIT_NOT_USABLE


def erds(args: argparse.Namespace) -> int:
    """``erds``: ERD/ERS time-frequency maps around the target events, saved as PNG.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0; an error raises and the CLI prints one line, status 1).
    """
    derivations = [derivation_of(args), *(args.derivation_list or [])]
    rec = read_input(args, args.input, channels=_derivation(*derivations))
    maps = [erds_map(rec, d, args.target_label) for d in derivations]
    path = plot_erds(maps, args.out)
    emit(args, {"png": str(path), "derivations": derivations,
                 "n_events": [m.n_events for m in maps]})
    return 0


def run(args: argparse.Namespace) -> int:
    """``run``: the brain switch as a zenoh node until SIGTERM/SIGINT.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0; an error raises and the CLI prints one line, status 1).
    """
    cal = load_calibration(args)
    announce_calibration("bci", cal.usable_, cal.quality_,
                         f"band {cal.band_hz_[0]:g}-{cal.band_hz_[1]:g} Hz, dwell "
                         f"{cal.dwell_s_:g} s ({cal.pipeline_})")
    return serve(args.session, args.name, client_config(args),
                 lambda node: BciNode(node, cal, derivation_of(args, cal)))


def synth(args: argparse.Namespace) -> int:
    """``synth``: write a synthetic EEG recording (EDF+) with ``feet`` annotations.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0; an error raises and the CLI prints one line, status 1).
    """
    rng = np.random.default_rng(args.seed)
    user = EEGUser(responder=not args.non_responder)
    at = [float(v) for v in args.imagery_at.split(",")] if args.imagery_at else None
    duration = args.duration_s
    if getattr(args, "schedule", None) == "calibrate":  # calibrate --session's own cues
        cues = bci_schedule(args.n_trials, imagery_s=args.imagery_s,
                            seed=args.schedule_seed)
        at = [c.onset_s for c in cues if c.kind == "feet"]
        duration = cues[-1].onset_s + 5.0
    rec = make_eeg_session(rng, user, fs_hz=args.fs_hz, n_trials=args.n_trials,
                           imagery_s=args.imagery_s, imagery_at_s=at,
                           duration_s=duration, emg_per_min=args.emg_per_min,
                           blinks_per_min=args.blinks_per_min, mains_hz=args.mains_hz,
                           mains_uV=args.mains_uv, label=args.target_label)
    periods = [_stim_period(spec, args) for spec in getattr(args, "stimulation", None) or []]
    if periods:
        patient = ArtifactPatient.draw(rng, peak_ratio=args.artifact_ratio,
                                       beta_uV=user.upper_beta_uV)
        rec = with_stimulation(rec, periods, patient, rng)
    n_events = len(rec.events(args.target_label))
    asked = len(at) if at is not None else args.n_trials
    if n_events < asked:
        _log.warning("%d of the %d trials asked for do not end within the recording (%.1f s): "
                     "not annotated", asked - n_events, asked, rec.duration_s)
    path = write_recording(args.out, rec)
    emit(args, {"path": str(path), "duration_s": rec.duration_s,
                 "events": n_events, "responder": user.responder,
                 "stimulated_s": round(sum(p.stop_s - p.start_s for p in periods), 3),
                 "pulse_trains": sum(1 for a in rec.annotations if a.text.startswith("stim "))})
    return 0


def stim_frequency(args: argparse.Namespace) -> int:
    """``stim-frequency``: a stimulation frequency whose harmonics avoid the switch's band.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status: 0 when the frequency is clear of the band, 3 when no allowed one is.
    """
    limits = StimLimits()
    allowed = span_hz(args.allowed_hz)
    if not limits.frequency_min_hz <= allowed[0] <= allowed[1] <= limits.frequency_max_hz:
        raise ConfigError(f"--allowed-hz {args.allowed_hz}: must lie within the limits' "
                          f"{limits.frequency_min_hz:g}-{limits.frequency_max_hz:g} Hz")
    current = args.current_hz
    if current is None:
        current = (StimProfile.from_toml(args.profile, limits).frequency_hz if args.profile
                   else 40.0)
    cal = load_calibration(args)
    fs = float(args.fs_hz or cal.fs_hz_)
    band = (float(cal.band_hz_[0]), float(cal.band_hz_[1]))
    choice = choose_frequency(band, fs, allowed, float(current), margin_hz=args.margin_hz)
    obj = {"band_hz": list(band), "fs_hz": fs, "allowed_hz": list(allowed),
           "current_hz": float(current), **choice.as_dict()}
    emit(args, obj, lambda o: (f"stimulate at {choice.frequency_hz:g} Hz: {choice.reason} "
                               f"(switch band {band[0]:g}-{band[1]:g} Hz, EEG at {fs:g} Hz)"))
    return EXIT_OK if choice.clear else EXIT_NOT_USABLE


def span_hz(spec: str) -> tuple[float, float]:
    """Parse ``LOW:HIGH`` [Hz] (``--allowed-hz``); a malformed one is a ConfigError.

    Parameters
    ----------
    spec : str
        ``LOW:HIGH`` in hertz, e.g. ``20:50``.

    Returns
    -------
    tuple of float
        (low, high) [Hz], 0 < low <= high.
    """
    try:
        lo, hi = (float(v) for v in spec.split(":"))
    except ValueError:
        raise ConfigError(f"expected LOW:HIGH in hertz, e.g. 20:50; got {spec!r}") from None
    if not 0 < lo <= hi:
        raise ConfigError(f"expected 0 < LOW <= HIGH, got {spec!r}")
    return lo, hi


def _stim_period(spec: str, args: argparse.Namespace) -> StimPeriod:
    """Parse ``START:STOP[@LEVEL]`` of ``--stimulation``."""
    span, _, level = spec.partition("@")
    try:
        start, stop = (float(v) for v in span.split(":"))
        scale = float(level) if level else 1.0
    except ValueError:
        raise ConfigError(f"--stimulation {spec!r}: expected START:STOP[@LEVEL] in seconds, "
                          "e.g. 60:120 or 60:120@0.3") from None
    if not (0 <= start < stop and 0 < scale <= 1.5):
        raise ConfigError(f"--stimulation {spec!r}: needs 0 <= START < STOP and 0 < LEVEL "
                          "<= 1.5")
    return StimPeriod(start, stop, cadence_rpm=args.cadence_rpm,
                      frequency_hz=args.stim_frequency_hz, level=scale)


def _public(cal: BrainSwitchCalibrator) -> dict[str, Any]:
    d = cal.to_dict()
    return {k: d[k] for k in ("band_hz", "threshold", "dwell_s", "refractory_s", "usable",
                              "quality")}

