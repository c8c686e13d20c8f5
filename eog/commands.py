"""The work behind ``python -m eog`` subcommands."""

from __future__ import annotations

import argparse
import copy
import logging
import sys
from pathlib import Path

import numpy as np

from eog.blinks import find_blinks
from eog.classify import GazeCalibrator
from eog.directions import Direction, Size
from eog.dsp import SEED_LOWPASS_HZ
from eog.node import EogNode
from eog.online import GazeDetector, run_detector
from eog.plot import plot_trial
from eog.synthetic import EOGUser, Trial, make_eog_session
from gateway.node import announce_calibration, client_config, serve
from gateway.recordings import read_input, write_recording
from gateway.tools.calibrate import CalibrationKind, eog_schedule, run_live
from safety.cli import EXIT_NOT_USABLE, EXIT_OK, emit, table
from safety.errors import ConfigError

_log = logging.getLogger(__name__)

DEFAULT_LABELS = ("EOG H", "EOG V")
"""The EOG channels read when neither the command line nor a calibration names others."""

__all__ = ["blinks", "calibrate", "classify", "detect", "run_detector", "synth"]



def load_calibration(args: argparse.Namespace) -> GazeCalibrator:
    """Load a JSON calibration, or fit one on a recording (``--calibration``).

    Parameters
    ----------
    args : argparse.Namespace
        ``--calibration`` (a JSON file, or a recording to fit on) and its options.

    Returns
    -------
    GazeCalibrator
        The fitted calibration.
    """
    path = Path(args.calibration)
    if path.suffix.lower() == ".json":
        cal = GazeCalibrator.load(path)
        if getattr(args, "dc_coupled", False) and not cal.dc_coupled:
            raise ConfigError(f"--dc-coupled does not apply to {path}: it was calibrated AC "
                              "coupled; calibrate again on a recording with --dc-coupled")
        lowpass_hz = getattr(args, "lowpass_hz", None)
        if lowpass_hz is not None and lowpass_hz != cal.lowpass_hz:
            raise ConfigError(f"--lowpass-hz {lowpass_hz:g} does not apply to {path}: it was "
                              f"calibrated with {cal.lowpass_hz:g} Hz; calibrate again")
        return _reading(cal, args)
    return _calibrator(args).fit(read_input(args, path, channels=_pair(args)))


def _pair(args: argparse.Namespace, cal: GazeCalibrator | None = None) -> list[str]:
    """Return the two EOG channels to read.

    ``--horizontal``/``--vertical`` when given, else the calibration's, else ``EOG H``/``EOG V``.
    Only they are read: other channels may have other rates or NaN.
    """
    fallback = (cal.horizontal, cal.vertical) if cal is not None else DEFAULT_LABELS
    return [args.horizontal or fallback[0], args.vertical or fallback[1]]


def _reading(cal: GazeCalibrator, args: argparse.Namespace) -> GazeCalibrator:
    """Return ``cal`` reading the channels :func:`_pair` names.

    A copy when they differ from the labels it was calibrated on (a session recorded with
    other labels than the calibration).
    """
    horizontal, vertical = _pair(args, cal)
    if (horizontal, vertical) == (cal.horizontal, cal.vertical):
        return cal
    out = copy.copy(cal)
    out.horizontal, out.vertical = horizontal, vertical
    return out


def _calibrator(args: argparse.Namespace) -> GazeCalibrator:
    """Return the unfitted calibrator of the command line's settings."""
    lowpass_hz = getattr(args, "lowpass_hz", None)
    horizontal, vertical = _pair(args)
    return GazeCalibrator(horizontal=horizontal, vertical=vertical,
                          dc_coupled=getattr(args, "dc_coupled", False),
                          lowpass_hz=SEED_LOWPASS_HZ if lowpass_hz is None else lowpass_hz)


def classify(args: argparse.Namespace) -> int:
    """``classify``: cue-based, one result per gaze/blink/rest annotation of the input.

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
    rec = read_input(args, args.input, channels=[cal.horizontal, cal.vertical])
    trials = cal.classify(rec)
    outside = sum(1 for r in trials if not 0.0 <= r.onset_s < rec.duration_s)
    if outside:
        _log.warning("%s: %d of %d trial annotation(s) outside the recording (0-%.1f s): given "
                     "no command", rec.source, outside, len(trials), rec.duration_s)
    emit(args, {"trials": [r.as_dict() for r in trials]}, lambda o: table(
        [(t["onset_s"], t["direction"], t["size"]) for t in o["trials"]],
        ("onset [s]", "direction", "size")))
    return 0


def detect(args: argparse.Namespace) -> int:
    """``detect``: cue-free over the input, ignoring its annotations.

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
    rec = read_input(args, args.input, channels=[cal.horizontal, cal.vertical])
    cmds = run_detector(GazeDetector(cal, rec.fs_hz), rec, cal.horizontal, cal.vertical,
                        args.chunk_s)
    emit(args, {"commands": [c.as_dict() for c in cmds]}, lambda o: f"{len(o['commands'])} "
         "commands\n" + table([(c["t_s"], c["onset_s"], c["direction"], c["size"])
                               for c in o["commands"]],
                              ("decided [s]", "onset [s]", "direction", "size")))
    return 0


def calibrate(args: argparse.Namespace) -> int:
    """``calibrate``: fit on a recording (or a live session) and write the JSON calibration.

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
        return run_live(args, CalibrationKind.EOG, eog_schedule(args.trials or 3, seed=args.seed),
                        _calibrator(args).fit)
    cal = load_calibration(args)
    if args.out:
        cal.save(args.out)
    emit(args, {"usable": cal.usable_, "quality": cal.quality_, "out": args.out})
    if not getattr(args, "json", False):
        sys.stderr.write(("usable: " if cal.usable_ else "NOT USABLE YET: ")
                         + str(cal.quality_["verdict"]).removeprefix("not usable yet: ") + "\n")
    return EXIT_OK if cal.usable_ else EXIT_NOT_USABLE


def blinks(args: argparse.Namespace) -> int:
    """``blinks``: blink times of an unlabelled recording (default shape rule).

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0; an error raises and the CLI prints one line, status 1).
    """
    horizontal, vertical = _pair(args)
    rec = read_input(args, args.input, channels=[horizontal, vertical])
    t = find_blinks(rec, horizontal, vertical, dc_coupled=args.dc_coupled)
    emit(args, {"blinks_s": [float(x) for x in t], "per_min": len(t) / rec.duration_s * 60})
    return 0


def plot(args: argparse.Namespace) -> int:
    """``plot``: the seed's Fig. 1 for one trial of the input.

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
    path = plot_trial(cal, read_input(args, args.input, channels=[cal.horizontal, cal.vertical]),
                      args.trial, args.out)
    emit(args, {"png": str(path)})
    return 0


def run(args: argparse.Namespace) -> int:
    """``run``: cue-free gaze commands as a zenoh node until SIGTERM/SIGINT.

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
    announce_calibration("eog", getattr(cal, "usable_", False), cal.quality_,
                         f"{len(cal.classes_)} gaze classes")
    return serve(args.session, args.name, client_config(args), lambda node: EogNode(node, cal))


def synth(args: argparse.Namespace) -> int:
    """``synth``: synthetic EOG with cue annotations (EDF+).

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
    user = EOGUser(gain_h_uV_per_deg=args.gain)
    sizes = (Size.LONG,) if args.one_size else (Size.SHORT, Size.LONG)
    dirs = tuple(Direction) if not args.four else (Direction.R, Direction.U, Direction.L,
                                                   Direction.D)
    trials, duration = None, None
    if getattr(args, "schedule", None) == "calibrate":  # calibrate --session's own cues
        cues = eog_schedule(args.n_per_class, seed=args.schedule_seed)
        trials = [Trial(c.onset_s, c.kind, Direction(c.direction) if c.direction else None,
                        Size(c.size) if c.size else None)
                  for c in cues if c.annotation is not None]
        duration = cues[-1].onset_s + 3.0
    rec = make_eog_session(rng, user, fs_hz=args.fs_hz, n_per_class=args.n_per_class,
                           directions=dirs, sizes=sizes, blinks_per_min=args.blinks_per_min,
                           ac_coupled=not args.dc_coupled, mains_hz=args.mains_hz,
                           mains_uV=args.mains_uv, trials=trials, duration_s=duration)
    path = write_recording(args.out, rec)
    emit(args, {"path": str(path), "duration_s": rec.duration_s,
                 "trials": len(rec.annotations)})
    return 0

