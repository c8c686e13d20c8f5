"""``python -m bci``: calibrate, detect, evaluate, ERD/ERS maps, synthetic EEG."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bci import commands
from bci.calibrate import TARGET_FP_PER_MIN
from gateway import stim_frequency
from gateway.node import add_client_arguments
from gateway.recordings import add_recording_arguments
from gateway.tools.calibrate import add_live_arguments
from safety.cli import (
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    POSITIVE,
    SIGNAL_RATE_HZ,
    make_parser,
    run_main,
)

PROG = "python -m bci"


def _fit_options(p: argparse.ArgumentParser) -> None:
    """Add the false-positive rate a calibration fitted here aims at, and its certification."""
    p.add_argument("--target-fp-per-min", type=POSITIVE, default=TARGET_FP_PER_MIN,
                   help="false switches per minute of rest the threshold aims at (it aims at "
                        "half of it; default %(default)g; a stop switch for a whole session "
                        "may want 0.1). Ignored with a calibration JSON")
    p.add_argument("--extrapolate-fp", action="store_true",
                   help="certify a threshold by the log-linear fit of its false positives "
                        "over the thresholds, where the calibration's rest is too short to "
                        "count the target rate (rest minutes x target < 1)")


def _common(p: argparse.ArgumentParser, *, calibration: bool = True) -> None:
    if calibration:
        p.add_argument("--calibration", required=True,
                       help="calibration recording (EDF+/BDF+/GDF) or a calibration JSON")
        p.add_argument("--calibration-crop", metavar="START:STOP",
                       help="use only this part of the calibration recording [s]")
        _fit_options(p)
    p.add_argument("--input", required=True, help="recording to process")
    p.add_argument("--input-crop", metavar="START:STOP", help="use only this part [s]")
    p.add_argument("--derivation", default=None,
                   help="'A-B' or one label (default: a JSON calibration's, else Cz-FCz)")
    p.add_argument("--target-label", default=None,
                   help="annotation of the imagery events (default: a JSON calibration's, "
                        "else feet)")
    p.add_argument("--chunk-s", type=POSITIVE, default=commands.OFFLINE_CHUNK_S,
                   help="chunk length fed to the streaming detector [s] (default "
                        f"{commands.OFFLINE_CHUNK_S:g}; any chunking gives the same detections)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_recording_arguments(p)


def _fitted_calibration(p: argparse.ArgumentParser) -> None:
    """``--calibration`` (a JSON, or a recording fitted at start) and what fitting needs."""
    p.add_argument("--calibration", required=True, help="calibration JSON or recording")
    p.add_argument("--calibration-crop", metavar="START:STOP",
                   help="use only this part of the calibration recording [s]")
    p.add_argument("--derivation", default=None,
                   help="bipolar 'A-B' or one channel label (default: a JSON calibration's, "
                        "else Cz-FCz)")
    p.add_argument("--target-label", default="feet",
                   help="annotation text of the foot-imagery events")
    _fit_options(p)


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``python -m bci``."""
    parser = make_parser(PROG, "fesgate brain switch (EEG foot-imagery detector).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("detect", help="calibrate, then run the streaming switch over a recording")
    _common(p)
    p.set_defaults(func=commands.detect)
    p = sub.add_parser("evaluate", help="detect, then score against the input's events")
    _common(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the chance-level shuffles")
    p.set_defaults(func=commands.evaluate)
    p = sub.add_parser("calibrate", help="fit a calibration on a recording (--input) or in a "
                       "live session with cues (--session), and write it as JSON")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--input", dest="calibration", help="calibration recording")
    p.add_argument("--calibration-crop", metavar="START:STOP",
                   help="use only this part of the calibration recording [s]")
    p.add_argument("--derivation", default="Cz-FCz", help="bipolar 'A-B' or one channel label")
    p.add_argument("--target-label", default="feet",
                   help="annotation text of the foot-imagery events (--input)")
    _fit_options(p)
    p.add_argument("--out", help="with --input: the calibration JSON to write; with --session: "
                                 "the folder for the EDF+ recording and the JSON (default .)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_recording_arguments(p)
    add_live_arguments(p, source, trials_help="foot-imagery trials (default 20)")
    p.set_defaults(func=commands.calibrate)
    p = sub.add_parser("erds", help="ERD/ERS maps around the target events (PNG)")
    p.add_argument("--input", required=True, help="recording with the target-event annotations")
    p.add_argument("--derivation", default="Cz-FCz", help="bipolar 'A-B' or one channel label")
    p.add_argument("--also", dest="derivation_list", action="append",
                   help="more derivations or channels to map (repeatable)")
    p.add_argument("--target-label", default="feet",
                   help="annotation text of the foot-imagery events")
    p.add_argument("--out", required=True, help="PNG file")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_recording_arguments(p)
    p.set_defaults(func=commands.erds)
    p = sub.add_parser("run", help="the brain switch as a zenoh node (signal/eeg -> cmd/bci)")
    p.add_argument("--session", required=True, help="session id")
    _fitted_calibration(p)
    add_client_arguments(p)
    p.add_argument("--name", default="bci", help="node name")
    p.set_defaults(func=commands.run, long_running=True)
    p = sub.add_parser("stim-frequency", help="a stimulation frequency whose harmonics avoid "
                       "the switch's band (where the clinician allows a range)")
    _fitted_calibration(p)
    p.add_argument("--allowed-hz", required=True, metavar="LOW:HIGH",
                   help="the frequencies the clinician allows [Hz], within the limits' "
                        "10-50 Hz")
    p.add_argument("--profile", help="the patient's stimulation profile (its frequency_hz is "
                                     "the one to keep if it is clear)")
    p.add_argument("--current-hz", type=POSITIVE,
                   help="the present frequency [Hz] (default: the profile's, else 40)")
    p.add_argument("--fs-hz", type=POSITIVE,
                   help="the EEG's sampling rate [Hz] (default: the calibration's)")
    p.add_argument("--margin-hz", type=NON_NEGATIVE, default=stim_frequency.MARGIN_HZ,
                   help="distance every harmonic keeps from the band [Hz]")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_recording_arguments(p)
    p.set_defaults(func=commands.stim_frequency)
    p = sub.add_parser("synth", help="write synthetic EEG with foot-imagery trials (EDF+)")
    p.add_argument("--out", required=True, help="EDF+ file to write")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--non-responder", action="store_true", help="no ERS, no rebound")
    p.add_argument("--n-trials", type=NON_NEGATIVE_INT, default=20, help="foot-imagery trials")
    p.add_argument("--imagery-s", type=POSITIVE, default=4.0, help="imagery (cue) duration [s]")
    p.add_argument("--imagery-at", help="comma-separated imagery onsets [s]")
    p.add_argument("--schedule", choices=("calibrate",),
                   help="imagery at the cues of 'bci calibrate --session' (with "
                        "--n-trials as its --trials and --schedule-seed as its --seed): "
                        "replay the file into a calibration to rehearse it")
    p.add_argument("--schedule-seed", type=int, default=0,
                   help="--seed of bci calibrate --session")
    p.add_argument("--duration-s", type=POSITIVE,
                   help="recording length [s] (default: long enough for the trials)")
    p.add_argument("--fs-hz", type=SIGNAL_RATE_HZ, default=250.0, help="sampling rate [Hz]")
    p.add_argument("--emg-per-min", type=NON_NEGATIVE, default=0.0, help="EMG bursts per minute")
    p.add_argument("--blinks-per-min", type=NON_NEGATIVE, default=0.0, help="blinks per minute")
    p.add_argument("--mains-hz", type=float, choices=(50.0, 60.0),
                   help="mains frequency to add [Hz] (50 or 60)")
    p.add_argument("--mains-uv", type=NON_NEGATIVE, default=0.0, help="mains amplitude [uV]")
    p.add_argument("--target-label", default="feet",
                   help="annotation text of the foot-imagery events")
    p.add_argument("--stimulation", metavar="START:STOP[@LEVEL]", action="append",
                   help="an FES-cycling period (repeatable): the example profile's eight "
                        "channels in their arcs, their pulse and pedalling artefacts added, "
                        "each pulse train annotated ('stim chN 40Hz 40mA 300us'); LEVEL "
                        "scales the 40 mA (default 1)")
    p.add_argument("--stim-frequency-hz", type=POSITIVE, default=40.0,
                   help="stimulation frequency of --stimulation [Hz]")
    p.add_argument("--cadence-rpm", type=NON_NEGATIVE, default=35.0,
                   help="pedalling cadence of --stimulation [rpm]")
    p.add_argument("--artifact-ratio", type=NON_NEGATIVE, default=20.0,
                   help="pulse spike at Cz of the strongest channel over the user's upper-beta "
                        "RMS (issue 23's worst case: 50)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=commands.synth)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the bci CLI; return the exit status."""
    parser = build_parser()
    return run_main(parser, argv, PROG)


if __name__ == "__main__":
    sys.exit(main())
