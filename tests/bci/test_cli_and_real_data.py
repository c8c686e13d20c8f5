from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bci.__main__ import main
from bci.erds import erds_map
from bci.synthetic import EEGUser, make_eeg_session
from gateway.recordings import write_recording

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def edf_pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("bci")
    cal = write_recording(d / "cal.edf", make_eeg_session(np.random.default_rng(1), EEGUser(),
                                                          n_trials=12))
    rec = write_recording(d / "rec.edf", make_eeg_session(np.random.default_rng(2), EEGUser(),
                                                          n_trials=8))
    return cal, rec


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict, str]:
    code = main(args)
    out = capsys.readouterr()
    return code, (json.loads(out.out) if code == 0 and "--json" in args else {}), out.err


def test_detect_contract(edf_pair: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    cal, rec = edf_pair
    code, out, _ = _run(["detect", "--calibration", str(cal), "--input", str(rec), "--json"],
                        capsys)
    assert code == 0
    assert set(out) == {"detections_s", "calibration"}
    c = out["calibration"]
    assert {"band_hz", "threshold", "dwell_s", "refractory_s", "usable", "quality"} <= set(c)
    assert len(c["band_hz"]) == 2 and isinstance(c["usable"], bool)
    assert all(isinstance(t, float) for t in out["detections_s"])
    assert 4 <= len(out["detections_s"]) <= 14


def test_evaluate_contract_and_json_calibration(edf_pair: tuple[Path, Path], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    cal, rec = edf_pair
    code, out, _ = _run(["evaluate", "--calibration", str(cal), "--input", str(rec), "--json"],
                        capsys)
    assert code == 0
    m = out["metrics"]
    assert {"tpr", "fp_per_min", "median_latency_s"} <= set(m)
    assert m["tpr"] >= 0.75 and m["tpr"] > m["chance_tpr"]
    code, _, _ = _run(["calibrate", "--input", str(cal), "--out", str(tmp_path / "c.json")],
                      capsys)
    assert code == 0
    code, out2, _ = _run(["detect", "--calibration", str(tmp_path / "c.json"), "--input",
                          str(rec), "--json"], capsys)
    assert code == 0 and out2["calibration"]["threshold"] == out["calibration"]["threshold"]


@pytest.mark.parametrize(("extra", "message"), [
    (["--derivation", "C3-C4"], "no channel 'C3'"),
    (["--target-label", "T9"], "no 'T9' annotations"),  # and the labels present
])
def test_bad_input_one_line_error(edf_pair: tuple[Path, Path], extra: list[str], message: str,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    cal, rec = edf_pair
    code, _, err = _run(["detect", "--calibration", str(cal), "--input", str(rec), *extra,
                         "--json"], capsys)
    assert code == 1
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_the_clinician_sets_the_false_positive_rate(edf_pair: tuple[Path, Path], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    cal, rec = edf_pair
    out = tmp_path / "stop-switch.json"
    code, _, _ = _run(["calibrate", "--input", str(cal), "--target-fp-per-min", "0.1",
                       "--extrapolate-fp", "--out", str(out)], capsys)
    assert code in (0, 3)  # usable or not: the file is written either way
    saved = json.loads(out.read_text())
    assert saved["settings"]["target_fp_per_min"] == 0.1
    assert saved["settings"]["extrapolate_fp"] is True
    code, strict, _ = _run(["detect", "--calibration", str(out), "--input", str(rec), "--json"],
                           capsys)
    assert code == 0 and strict["calibration"]["threshold"] == saved["threshold"]
    with pytest.raises(SystemExit) as exit_:  # a usage error, before anything is read
        main(["detect", "--calibration", str(cal), "--input", str(rec),
              "--target-fp-per-min", "-1", "--json"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.rstrip().splitlines()[-1].endswith(
        "argument --target-fp-per-min: must be a number > 0, got '-1'")


def test_missing_file_exit_code(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "bci", "detect", "--calibration",
                           str(tmp_path / "a.edf"), "--input", str(tmp_path / "b.edf"), "--json"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 1 and proc.stdout == ""
    assert "recording not found" in proc.stderr


def test_synth_writes_annotated_edf(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(["synth", "--out", str(tmp_path / "s.edf"), "--n-trials", "3",
                         "--imagery-at", "20,40,60", "--json"], capsys)
    assert code == 0 and out["events"] == 3
    from gateway.recordings import read_recording

    rec = read_recording(tmp_path / "s.edf")
    assert [a.onset_s for a in rec.events("feet")] == [20.0, 40.0, 60.0]


def test_erds_map_shows_the_seed_pattern(tmp_path: Path) -> None:
    rec = make_eeg_session(np.random.default_rng(4), EEGUser(), n_trials=20)
    m = erds_map(rec, "Cz-FCz", "feet")
    t, f = m.times_s, m.freqs_hz
    during = (t > 1.0) & (t < 3.5)
    after = (t > 4.5) & (t < 6.0)
    upper = (f >= 26) & (f <= 29)
    mu = (f >= 9) & (f <= 11)
    lower = (f >= 21) & (f <= 24)
    assert m.erd_percent[np.ix_(upper, during)].mean() > 100  # sustained upper-beta ERS
    assert m.erd_percent[np.ix_(mu, during)].mean() < -20  # mu ERD
    assert m.erd_percent[np.ix_(lower, after)].mean() > 50  # post-imagery rebound
    from bci.erds import plot_erds

    png = plot_erds([m], tmp_path / "m.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_synthetic_generator_is_seeded() -> None:
    a = make_eeg_session(np.random.default_rng(9), EEGUser(), n_trials=2, lead_s=5.0)
    b = make_eeg_session(np.random.default_rng(9), EEGUser(), n_trials=2, lead_s=5.0)
    np.testing.assert_array_equal(a.data, b.data)
    assert a.labels == ("Cz", "FCz") and a.annotations == b.annotations


def test_tie_fighter_positive_control(data_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("mne")
    gdf = str(data_dir / "eeg" / "tie-fighter-freetime.gdf")
    code, out, _ = _run(["evaluate", "--calibration", gdf, "--calibration-crop", "0:62",
                         "--input", gdf, "--input-crop", "62:", "--derivation", "Cz",
                         "--target-label", "33282", "--json"], capsys)
    assert code == 0
    m = out["metrics"]
    assert m["hits"] >= 4  # target: >= 4 of the 5 imagined movements
    assert m["tpr"] > m["chance_tpr"] + 0.3
    # only 0.63 min lie outside the hit windows here: one false positive is 1.6/min, and
    # the per-user choice (the plain pipeline wins the cross-validation on these 5 trials)
    # makes one; scripts/bci_real.py reports the leave-one-trial-out figures of all 10
    assert m["false_positives"] <= 1


def test_eegmmidb_pipeline_runs(data_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = data_dir / "eeg"
    code, out, _ = _run(["evaluate", "--calibration", str(d / "S001R06.edf"), "--input",
                         str(d / "S001R10.edf"), "--target-label", "T2", "--json"], capsys)
    assert code == 0
    q = out["calibration"]["quality"]
    assert q["n_events"] == 7  # 8 T2 events; the last one's hit window runs past the end
    # the verdict must agree with the held-out metrics it is built from
    assert out["calibration"]["usable"] == (q["cv_tpr"] >= 0.5 and q["cv_fp_per_min"] <= 1.0
                                            and q["cv_chance_p"] <= 0.01)
