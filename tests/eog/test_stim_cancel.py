"""The EOG's stimulation canceller (issue 23, item 4): chunking, removal, no work unstimulated."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from bci.stim_artifacts import (
    ArtifactPatient,
    StimPeriod,
    artifact_signals,
    period_annotations,
    pulses_of,
)
from eog.__main__ import main
from eog.classify import GazeCalibrator
from eog.commands import run_detector
from eog.dsp import EOGFilter
from eog.online import GazeDetector
from eog.stim_cancel import PulseCanceller
from gateway.recordings import Recording, read_recording, write_recording
from gateway.stim_template import Pulses, chunk_pulses, recording_pulses

FS_HZ = 128.0
SECONDS = 240.0


def _scene(seed: int, *, gaze_uV: float, sway_uV: float = 0.0
           ) -> tuple[np.ndarray, np.ndarray, Pulses]:
    """Filtered (H, V) of the artefacts only and of artefacts plus a gaze-like step trace.

    ``sway_uV``: the pedalling sway's amplitude (0: pulse artefacts only).
    """
    rng = np.random.default_rng(seed)
    n = round(SECONDS * FS_HZ)
    period = StimPeriod(0.0, SECONDS, angle0_rad=float(rng.uniform(0, 2 * np.pi)))
    patient = ArtifactPatient.draw(rng, peak_ratio=50.0, beta_uV=1.2)
    patient = type(patient)(**{**patient.__dict__, "motion_uV": sway_uV})
    art = artifact_signals(n, FS_HZ, [period], patient, rng)
    # fixations of 0.5-3 s at +-gaze_uV joined by 40 ms saccades, plus 2 uV noise
    steps = np.repeat(rng.uniform(-1, 1, size=(2, 200)) * gaze_uV,
                      rng.integers(64, 384, size=200), axis=1)[:, :n]
    kernel = np.ones(5) / 5
    gaze = np.vstack([np.convolve(s, kernel, "same") for s in steps])
    gaze += rng.normal(0.0, 2.0, size=gaze.shape)
    art_f = EOGFilter(FS_HZ, lowpass_hz=15.0).update(art)
    return art_f, EOGFilter(FS_HZ, lowpass_hz=15.0).update(art + gaze), pulses_of([period])


def _run(y: np.ndarray, pulses: Pulses | None, sizes: list[int],
         c: PulseCanceller | None = None) -> np.ndarray:
    c = c or PulseCanceller(FS_HZ, EOGFilter(FS_HZ, lowpass_hz=15.0).sos)
    out, i, k = [], 0, 0
    while i < y.shape[1]:
        n = sizes[k % len(sizes)]
        k += 1
        p = chunk_pulses(pulses, i, n, y.shape[1], FS_HZ)
        if p is not None:
            c.add_pulses(p)
        out.append(c.update(y[:, i:i + n], i / FS_HZ))
        i += n
    return np.concatenate(out, axis=1)


def test_any_chunking_gives_the_one_pass_output() -> None:
    art, _, pulses = _scene(1, gaze_uV=0.0)
    y = art[:, : round(60 * FS_HZ)]
    one = _run(y, pulses, [y.shape[1]])
    for sizes in ([1, 7, 300], [4], [128, 3]):
        assert np.allclose(_run(y, pulses, sizes), one, rtol=1e-9, atol=1e-9)
    assert not np.allclose(one, y)  # it did subtract something


@pytest.mark.parametrize("seed", [2, 3])
def test_it_removes_most_of_the_pulses_filtered_artefact(seed: int) -> None:
    art, _, pulses = _scene(seed, gaze_uV=0.0)
    late = slice(round(60 * FS_HZ), None)
    left = _run(art, pulses, [32])[:, late]
    assert np.all(left.std(axis=1) < 0.15 * art[:, late].std(axis=1))


def test_with_eye_movements_in_the_signal_it_still_removes_most_of_it() -> None:
    art, dirty, pulses = _scene(4, gaze_uV=60.0)
    late = slice(round(120 * FS_HZ), None)
    gaze = dirty - art
    left = _run(dirty, pulses, [32])[:, late] - gaze[:, late]
    speed = lambda x: np.percentile(np.abs(np.diff(x, axis=1)) * FS_HZ, 99)  # noqa: E731
    assert speed(left) < 0.5 * speed(art[:, late])


def _slow(x: np.ndarray) -> np.ndarray:
    """The 0.3-4 Hz part (the cadence's first harmonics), where the sway is."""
    sos = signal.butter(2, (0.3, 4.0), btype="bandpass", fs=FS_HZ, output="sos")
    return np.asarray(signal.sosfiltfilt(sos, x, axis=1))


@pytest.mark.parametrize("seed", [6, 7])
def test_the_pedalling_sway_is_taken_out_with_the_pulses(seed: int) -> None:
    art, dirty, pulses = _scene(seed, gaze_uV=60.0, sway_uV=25.0)
    pulse_only, _, _ = _scene(seed, gaze_uV=60.0)
    sway = art - pulse_only
    late = slice(round(120 * FS_HZ), None)
    left = _slow(_run(dirty, pulses, [32]) - (dirty - art))[:, late]
    assert np.all(left.std(axis=1) < 0.5 * _slow(sway)[:, late].std(axis=1))  # without: 1.0


def test_the_sway_is_taken_out_from_the_first_weights_on() -> None:
    """The sway fit learns on the stream kept since the first pulse: no sway-only seconds."""
    art, dirty, pulses = _scene(8, gaze_uV=60.0, sway_uV=25.0)
    pulse_only, _, _ = _scene(8, gaze_uV=60.0)
    sway = art - pulse_only
    y = dirty[:, : round(60 * FS_HZ)]
    c = PulseCanceller(FS_HZ, EOGFilter(FS_HZ, lowpass_hz=15.0).sos)
    one = _run(y, pulses, [y.shape[1]], c)
    for sizes in ([32], [5, 333]):  # the kept blocks do not depend on the chunks
        assert np.allclose(_run(y, pulses, sizes), one, rtol=1e-9, atol=1e-9), sizes
    assert c._ready_from is not None and c.sway_weights_ is not None
    first = slice(c._ready_from, c._ready_from + round(10 * FS_HZ))  # the first 10 s
    residual = _slow(one - (y - art[:, :y.shape[1]]))[:, first]
    assert np.all(residual.std(axis=1) < 0.7 * _slow(sway[:, :y.shape[1]])[:, first].std(axis=1))


def test_without_pulses_the_signal_passes_unchanged() -> None:
    y = np.random.default_rng(5).normal(size=(2, 1000))
    c = PulseCanceller(FS_HZ, EOGFilter(FS_HZ, lowpass_hz=15.0).sos)
    assert c.update(y, 0.0) is y
    c.add_pulses(Pulses.empty())
    assert np.array_equal(c.update(y, 1000 / FS_HZ), y)
    assert c.weights_ is None


def _stimulated(rec: Recording, seed: int, seconds: float = 100.0) -> Recording:
    """``rec``'s first ``seconds`` with pulse artefacts (spikes 50x 1.2 uV) on both channels,
    the trains annotated."""
    n = round(seconds * rec.fs_hz)
    rec = Recording(rec.data[:, :n], rec.fs_hz, rec.labels, rec.units,
                    tuple(a for a in rec.annotations if a.onset_s + (a.duration_s or 0) < seconds),
                    rec.source)
    rng = np.random.default_rng(seed)
    period = StimPeriod(0.0, rec.duration_s, angle0_rad=1.0)
    patient = ArtifactPatient.draw(rng, peak_ratio=50.0, beta_uV=1.2)
    art = artifact_signals(rec.data.shape[1], rec.fs_hz, [period], patient, rng)
    data = rec.data.copy()
    data[rec.labels.index("EOG H")] += art[0]
    data[rec.labels.index("EOG V")] += art[1]
    return Recording(data, rec.fs_hz, rec.labels, rec.units,
                     rec.annotations + period_annotations([period]), rec.source)


def test_the_detector_with_pulses_is_chunk_invariant_and_uses_them(
        calibrated: GazeCalibrator, sessions: tuple[Recording, Recording]) -> None:
    cal = GazeCalibrator(lowpass_hz=15.0)
    cal.__dict__.update({k: v for k, v in calibrated.__dict__.items() if k.endswith("_")})
    rec = _stimulated(sessions[1], 6)
    pulses = recording_pulses(rec)
    assert pulses is not None
    runs = []
    for chunk in (1000, 13):
        det = GazeDetector(cal, rec.fs_hz)
        hv = np.vstack([rec.channel("EOG H"), rec.channel("EOG V")])
        cmds = []
        for i in range(0, hv.shape[1], chunk):
            cmds += det.update(hv[:, i:i + chunk], i / rec.fs_hz,
                               chunk_pulses(pulses, i, chunk, hv.shape[1], rec.fs_hz))
        runs.append([c.as_dict() for c in cmds])
        assert det._cancel.weights_ is not None
    assert runs[0] == runs[1]
    blind = GazeDetector(cal, rec.fs_hz)
    hv = np.vstack([rec.channel("EOG H"), rec.channel("EOG V")])
    assert [c.as_dict() for c in blind.update(hv, 0.0)] != runs[0]


def test_eog_detect_on_a_stimulated_edf_uses_its_stim_annotations(
        sessions: tuple[Recording, Recording], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        assert main(["calibrate", "--input", str(write_recording(tmp_path / "cal.edf",
                                                                 sessions[0])),
                     "--lowpass-hz", "15", "--out", str(tmp_path / "cal.json"), "--json"]) == 0
    cal = GazeCalibrator.load(tmp_path / "cal.json")
    assert cal.lowpass_hz == 15.0
    stimulated = _stimulated(sessions[1], 7)
    path = write_recording(tmp_path / "stim.edf", stimulated)
    capsys.readouterr()
    assert main(["detect", "--calibration", str(tmp_path / "cal.json"), "--input", str(path),
                 "--json"]) == 0
    got = json.loads(capsys.readouterr().out)["commands"]
    back = read_recording(path)
    want = run_detector(GazeDetector(cal, back.fs_hz), back, "EOG H", "EOG V")
    blind = Recording(back.data, back.fs_hz, back.labels, back.units,
                      tuple(a for a in back.annotations if not a.text.startswith("stim ")),
                      back.source)
    unaware = run_detector(GazeDetector(cal, back.fs_hz), blind, "EOG H", "EOG V")
    assert got == [c.as_dict() for c in want] != [c.as_dict() for c in unaware]
    assert main(["detect", "--calibration", str(tmp_path / "cal.json"), "--input", str(path),
                 "--lowpass-hz", "100"]) == 1
    assert "calibrated with 15 Hz" in capsys.readouterr().err
