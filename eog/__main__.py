"""``python -m eog``: cue-based classification, cue-free detection, calibration, plots."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from eog import commands
from gateway.node import add_client_arguments
from gateway.recordings import add_recording_arguments
from gateway.tools.calibrate import add_live_arguments
from safety.cli import (
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    SIGNAL_RATE_HZ,
    make_parser,
    run_main,
)

PROG = "python -m eog"


def _channels(p: argparse.ArgumentParser) -> None:
    p.add_argument("--horizontal", default=None,
                   help="horizontal channel label (default: a JSON calibration's, else EOG H)")
    p.add_argument("--vertical", default=None,
                   help="vertical channel label (default: a JSON calibration's, else EOG V)")
    p.add_argument("--dc-coupled", action="store_true",
                   help="input is DC coupled (default: AC coupled as the seed's amplifier)")
    p.add_argument("--lowpass-hz", type=POSITIVE, default=None,
                   help="calibrate with a low-pass at this frequency [Hz] (15 for sessions "
                        "steered by gaze while stimulating; default: the seed's 100 Hz band)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_recording_arguments(p)


def _with_calibration(sub: argparse._SubParsersAction, name: str, text: str,
                      func: object) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=text)
    p.add_argument("--calibration", required=True, help="calibration EDF+/BDF+ or JSON")
    p.add_argument("--input", required=True, help="recording to process")
    p.add_argument("--chunk-s", type=POSITIVE, default=0.032, help="live chunk length [s]")
    _channels(p)
    p.set_defaults(func=func)
    return p


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``python -m eog``."""
    parser = make_parser(PROG, "fesgate gaze commands from EOG.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _with_calibration(sub, "classify", "cue-based: one result per trial annotation",
                      commands.classify)
    _with_calibration(sub, "detect", "cue-free commands over a recording", commands.detect)
    p = _with_calibration(sub, "plot", "the seed's Fig. 1 for one trial (PNG)", commands.plot)
    p.add_argument("--trial", type=NON_NEGATIVE_INT, default=0, help="gaze trial number (0-based)")
    p.add_argument("--out", required=True, help="PNG file")
    p = sub.add_parser("run", help="cue-free gaze commands as a zenoh node (signal/eog -> cmd/eog)")
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--calibration", required=True, help="calibration JSON or recording")
    add_client_arguments(p)
    p.add_argument("--name", default="eog", help="node name")
    _channels(p)
    p.set_defaults(func=commands.run, long_running=True)
    p = sub.add_parser("calibrate", help="fit a calibration on a recording (--input) or in a "
                       "live session with cues (--session), and write it as JSON")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--input", dest="calibration",
                        help="calibration recording with gaze:/blink/rest annotations")
    p.add_argument("--out", help="with --input: the calibration JSON to write; with --session: "
                                 "the folder for the EDF+ recording and the JSON (default .)")
    _channels(p)
    add_live_arguments(p, source, trials_help="trials per gaze class (default 3)")
    p.set_defaults(func=commands.calibrate)
    p = sub.add_parser("blinks", help="blink times of an unlabelled recording")
    p.add_argument("--input", required=True, help="recording (no annotations needed)")
    _channels(p)
    p.set_defaults(func=commands.blinks)
    p = sub.add_parser("synth", help="write synthetic EOG with cue annotations (EDF+)")
    p.add_argument("--out", required=True, help="EDF+ file to write")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--gain", type=POSITIVE, default=17.0, help="horizontal gain [uV/deg]")
    p.add_argument("--fs-hz", type=SIGNAL_RATE_HZ, default=250.0, help="sampling rate [Hz]")
    p.add_argument("--n-per-class", type=POSITIVE_INT, default=5, help="trials per gaze class")
    p.add_argument("--blinks-per-min", type=NON_NEGATIVE, default=0.0, help="blinks per minute")
    p.add_argument("--one-size", action="store_true", help="one size (annotations gaze:DIR)")
    p.add_argument("--four", action="store_true", help="4 directions only")
    p.add_argument("--schedule", choices=("calibrate",),
                   help="trials at the cues of 'eog calibrate --session' (with "
                        "--n-per-class as its --trials and --schedule-seed as its --seed)")
    p.add_argument("--schedule-seed", type=int, default=0,
                   help="--seed of eog calibrate --session")
    p.add_argument("--dc-coupled", action="store_true",
                   help="DC-coupled amplifier (no 0.5 Hz high-pass)")
    p.add_argument("--mains-hz", type=float, choices=(50.0, 60.0),
                   help="mains frequency to add [Hz] (50 or 60)")
    p.add_argument("--mains-uv", type=NON_NEGATIVE, default=0.0, help="mains amplitude [uV]")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=commands.synth)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the eog CLI; return the exit status."""
    parser = build_parser()
    return run_main(parser, argv, PROG)


if __name__ == "__main__":
    sys.exit(main())
