"""A new user's first day (issue 18): each defect met as a process, as the user met it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bci.synthetic import EEGUser, make_eeg_session
from gateway.recordings import Recording, write_recording
from tests.gateway.helpers import free_port

ROOT = Path(__file__).resolve().parents[1]
Cap = pytest.CaptureFixture[str]


def _run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=env, check=False)


def _inproc(capfd: Cap, *args: str) -> subprocess.CompletedProcess[str]:
    """Run ``python -m TOOL ARGS`` as its ``main(argv)`` in this process.

    The same code path without the interpreter's start-up (about 2 s of CPU per call);
    stdout and stderr are captured at the file descriptors, so a C library's stray line
    shows as it would. Tests that need a process of their own (a port, a signal) use
    :func:`_run`.
    """
    import importlib

    main = importlib.import_module(f"{args[0]}.__main__").main
    capfd.readouterr()
    try:
        code = main(list(args[1:]))
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
    out, err = capfd.readouterr()
    return subprocess.CompletedProcess(list(args), code, out, err)


def _one_line_error(p: subprocess.CompletedProcess[str]) -> str:
    assert p.returncode == 1, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    lines = [x for x in p.stderr.splitlines() if ": error: " in x]
    assert len(lines) == 1, p.stderr  # log lines before it (a node's start-up) may remain
    assert p.stderr.rstrip().endswith(lines[0])
    return lines[0]


@pytest.mark.parametrize("cli", [
    ("gateway", "console", "--session", "s", "arm"),
    ("bci", "run", "--session", "s", "--calibration", "none.json"),
    ("gateway", "monitor", "--session", "s"),
])
def test_no_gateway_is_one_line_naming_the_endpoint(cli: tuple[str, ...],
                                                    tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = list(cli)
    if "none.json" in args:  # bci run needs a calibration before it connects
        cal = tmp_path / "cal.json"
        _fitted_bci(cal)
        args[args.index("none.json")] = str(cal)
    line = _one_line_error(_run(*args, "--connect", endpoint, "--connect-timeout-s", "1"))
    assert "no zenoh router or gateway answers at " + endpoint in line
    assert "python -m gateway run" in line


def _fitted_bci(path: Path) -> None:
    from bci.calibrate import BrainSwitchCalibrator

    rec = make_eeg_session(np.random.default_rng(3), EEGUser(), n_trials=12)
    BrainSwitchCalibrator().fit(rec).save(path)


def test_a_port_in_use_is_one_line(tmp_path: Path) -> None:
    import zenoh

    from gateway.node import zenoh_config

    port = free_port()
    cfg = tmp_path / "g.toml"
    text = (ROOT / "examples" / "gateway.toml").read_text()
    cfg.write_text(text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}").replace(
        '"profile.toml"', f'"{ROOT / "examples" / "profile.toml"}"').replace(
        '# journal_dir = "journal"', f'journal_dir = "{tmp_path / "journal"}"'))
    with zenoh.open(zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"])):
        line = _one_line_error(_run("gateway", "run", "--config", str(cfg), timeout=60))
    assert f"cannot listen on tcp/127.0.0.1:{port}" in line and "in use" in line


def test_calibrate_checks_its_output_folder_before_the_first_cue(tmp_path: Path) -> None:
    notadir = tmp_path / "notadir"
    notadir.write_text("x")
    p = _run("bci", "calibrate", "--session", "s", "--out",
             str(notadir / "cal"), "--connect", f"tcp/127.0.0.1:{free_port()}",
             "--connect-timeout-s", "1", timeout=30)
    line = _one_line_error(p)
    assert "cannot create the folder" in line or "is a file" in line


def test_a_text_file_is_not_a_recording(tmp_path: Path, capfd: Cap) -> None:
    txt = tmp_path / "readme.txt"
    txt.write_text("not EEG\n")
    for args in (("bci", "detect", "--calibration", str(txt), "--input", str(txt)),
                 ("eog", "detect", "--calibration", str(txt), "--input", str(txt)),
                 ("bci", "calibrate", "--input", str(txt))):
        line = _one_line_error(_inproc(capfd, *args))
        assert "not a recording format fesgate reads" in line and "EDF+ .edf" in line


def test_a_truncated_edf_says_how_to_read_it(tmp_path: Path, capfd: Cap) -> None:
    rec = make_eeg_session(np.random.default_rng(4), EEGUser(), n_trials=8)
    full = write_recording(tmp_path / "full.edf", rec)
    cut = tmp_path / "cut.edf"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size * 2 // 3])
    p = _inproc(capfd, "bci", "calibrate", "--input", str(cut))
    assert p.stdout == ""  # no stray line from the EDF library
    assert "--allow-truncated" in _one_line_error(p)
    p = _inproc(capfd, "bci", "calibrate", "--input", str(cut), "--allow-truncated", "--json")
    assert p.returncode in (0, 3), p.stderr
    assert json.loads(p.stdout)["format"] == "fesgate.bci.calibration/1"


def test_calibrate_exits_3_when_not_usable(tmp_path: Path, capfd: Cap) -> None:
    rec = make_eeg_session(np.random.default_rng(5), EEGUser(responder=False), n_trials=15)
    path = write_recording(tmp_path / "non.edf", rec)
    p = _inproc(capfd, "bci", "calibrate", "--input", str(path), "--out", str(tmp_path / "c.json"))
    assert p.returncode == 3, p.stderr
    assert "not usable" in p.stdout.lower() and (tmp_path / "c.json").is_file()


def test_eog_calibrate_says_usable_and_refuses_a_silent_dc_flag(tmp_path: Path, capfd: Cap) -> None:
    from eog.synthetic import make_eog_session

    rec = make_eog_session(np.random.default_rng(6), n_per_class=4)
    edf = write_recording(tmp_path / "eog.edf", rec)
    p = _inproc(capfd, "eog", "calibrate", "--input", str(edf), "--out",
                str(tmp_path / "e.json"), "--json")
    out = json.loads(p.stdout)
    assert isinstance(out["usable"], bool) and p.returncode == (0 if out["usable"] else 3)
    line = _one_line_error(_inproc(capfd, "eog", "classify", "--calibration",
                                   str(tmp_path / "e.json"), "--input", str(edf),
                                   "--dc-coupled"))
    assert "--dc-coupled does not apply" in line


def test_the_emulator_pty_can_be_opened_again() -> None:
    from gateway.links.base import open_link
    from safety.limits import StimLimits

    env = os.environ | {"PYTHONPATH": str(ROOT)}
    with subprocess.Popen([sys.executable, "-m", "plant_sim", "emulate", "--device",
                           "rehastim2"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                          text=True, cwd=ROOT, env=env) as emu:
        try:
            assert emu.stdout is not None
            port = json.loads(emu.stdout.readline())["port"]
            for _ in range(3):  # a gateway restarted, a threshold search run again
                link = open_link(f"sciencemode2://{port}", StimLimits())
                link.close()
        finally:
            emu.terminate()
            emu.wait(10)


def test_a_hand_edited_calibration_is_one_line_in_both(tmp_path: Path, capfd: Cap) -> None:
    from eog.synthetic import make_eog_session

    rec = make_eog_session(np.random.default_rng(7), n_per_class=3)
    edf = write_recording(tmp_path / "eog.edf", rec)
    _inproc(capfd, "eog", "calibrate", "--input", str(edf), "--out", str(tmp_path / "e.json"))
    good = json.loads((tmp_path / "e.json").read_text())
    for edit, words in ((lambda d: d.pop("blink"), "incomplete or invalid"),
                        (lambda d: d.update(min_norm=-1.0), "min_norm = -1.0 is out of range")):
        d = json.loads(json.dumps(good))
        edit(d)
        (tmp_path / "bad.json").write_text(json.dumps(d))
        line = _one_line_error(_inproc(capfd, "eog", "detect", "--calibration",
                                       str(tmp_path / "bad.json"), "--input", str(edf)))
        assert words in line
    cal = tmp_path / "b.json"
    _fitted_bci(cal)
    d = json.loads(cal.read_text())
    d["dwell_s"] = -0.5
    cal.write_text(json.dumps(d))
    eeg = write_recording(tmp_path / "eeg.edf",
                          make_eeg_session(np.random.default_rng(8), EEGUser(), n_trials=3))
    line = _one_line_error(_inproc(capfd, "bci", "detect", "--calibration", str(cal),
                                   "--input", str(eeg)))
    assert "dwell_s = -0.5 is out of range" in line


def test_an_unknown_label_lists_the_labels_and_output_is_a_table(tmp_path: Path,
                                                                 capfd: Cap) -> None:
    rec = make_eeg_session(np.random.default_rng(9), EEGUser(), n_trials=10)
    edf = write_recording(tmp_path / "eeg.edf", rec)
    line = _one_line_error(_inproc(capfd, "bci", "calibrate", "--input", str(edf), "--target-label",
                                "T2"))
    assert "no 'T2' annotations" in line and "'feet'" in line
    p = _inproc(capfd, "bci", "detect", "--calibration", str(edf), "--input", str(edf))
    assert p.returncode == 0, p.stderr
    assert "detections" in p.stdout and "t [s]" in p.stdout and "{" not in p.stdout
    from eog.synthetic import make_eog_session

    eog = write_recording(tmp_path / "eog.edf", make_eog_session(np.random.default_rng(9),
                                                                 n_per_class=3))
    for cmd, column in (("detect", "direction"), ("classify", "onset [s]")):
        p = _inproc(capfd, "eog", cmd, "--calibration", str(eog), "--input", str(eog))
        assert p.returncode == 0 and column in p.stdout and "{" not in p.stdout, p.stderr


def test_status_says_why_a_start_is_refused(tmp_path: Path) -> None:
    from tests.gateway.service.test_processes import gateway
    from tests.waiting import wait_until

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with gateway(tmp_path, endpoint, "sciencemode2+emulator://", 'required_nodes=["bci"]'):
        def status() -> subprocess.CompletedProcess[str]:
            return _run("gateway", "status", "--session", "p", "--connect", endpoint,
                        "--connect-timeout-s", "5")

        assert wait_until(lambda: status().returncode == 0, 30)
        _run("gateway", "console", "--session", "p", "arm", "--connect", endpoint)
        text = status().stdout
        assert "node(s) not alive: bci" in text and "no crank state yet" in text
        assert "not armed" not in text  # armed now
        p = _run("gateway", "status", "--session", "p", "--connect", endpoint, "--json")
        assert "no crank state yet: start plant_sim serve or the ergometer" in \
            json.loads(p.stdout)["start_blockers"]


def _with_accelerometer(rec: Recording, path: Path) -> Path:
    """Write ``rec`` as EDF+ beside an accelerometer channel at 50 Hz (as clinical files do)."""
    import pyedflib

    n_acc = round(rec.duration_s * 50.0)
    w = pyedflib.EdfWriter(str(path), len(rec.labels) + 1, file_type=pyedflib.FILETYPE_EDFPLUS)
    hdr = {"dimension": "uV", "physical_min": -2000.0, "physical_max": 2000.0,
           "digital_min": -32768, "digital_max": 32767, "transducer": "", "prefilter": ""}
    w.setSignalHeaders([{**hdr, "label": label, "sample_frequency": rec.fs_hz}
                        for label in rec.labels]
                       + [{**hdr, "label": "Accel X", "dimension": "mg",
                           "sample_frequency": 50.0}])
    w.writeSamples([*rec.data, np.linspace(-900.0, 900.0, n_acc)])
    for a in rec.annotations:
        w.writeAnnotation(a.onset_s, a.duration_s or -1, a.text)
    w.close()
    return path


def test_a_channel_at_another_rate_beside_the_signals_is_not_read(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from bci.__main__ import main as bci_main
    from eog.__main__ import main as eog_main
    from eog.synthetic import make_eog_session

    eeg = make_eeg_session(np.random.default_rng(21), EEGUser(), n_trials=8)
    eog = make_eog_session(np.random.default_rng(21), n_per_class=2)
    for main, rec, cmd, key in ((bci_main, eeg, "detect", "detections_s"),
                                (eog_main, eog, "detect", "commands"),
                                (eog_main, eog, "classify", "trials")):
        plain = write_recording(tmp_path / f"{key}.edf", rec)
        mixed = _with_accelerometer(rec, tmp_path / f"{key}-acc.edf")
        out = {}
        for path in (plain, mixed):
            assert main([cmd, "--calibration", str(path), "--input", str(path), "--json"]) == 0
            out[path] = json.loads(capsys.readouterr().out)[key]
        assert out[mixed] == out[plain] and out[plain], (cmd, key)  # something to compare
    mixed = tmp_path / "detections_s-acc.edf"
    line = _one_line_error(_run("bci", "detect", "--calibration", str(mixed), "--input",
                                str(mixed), "--derivation", "Cz-Accel X"))
    assert "mixed sampling rates" in line and "Accel X=50 Hz" in line


def test_a_flat_calibration_channel_is_named(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    from bci.__main__ import main as bci_main
    from eog.__main__ import main as eog_main
    from eog.synthetic import make_eog_session

    eeg = write_recording(tmp_path / "eeg.edf", make_eeg_session(
        np.random.default_rng(4), EEGUser(), n_trials=4))
    assert bci_main(["calibrate", "--input", str(eeg), "--derivation", "Cz-Cz"]) == 1
    assert "the calibration's Cz-Cz is flat (standard deviation 0 uV)" in capsys.readouterr().err
    rec = make_eog_session(np.random.default_rng(4), n_per_class=1)
    flat = Recording(rec.data * np.array([[0.0], [1.0]]), rec.fs_hz, rec.labels, rec.units,
                     rec.annotations)
    eog = write_recording(tmp_path / "eog.edf", flat)
    assert eog_main(["calibrate", "--input", str(eog)]) == 1
    assert "the calibration's EOG H is flat" in capsys.readouterr().err


def test_annotations_past_the_end_are_neither_learnt_nor_missed(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        caplog: pytest.LogCaptureFixture) -> None:
    """A truncated recording (or a cue list longer than it) keeps its whole annotation list:
    the trials it does not hold are left out of the calibration and of the scores, with a
    warning, instead of counting as missed trials."""
    from bci.__main__ import main as bci_main

    rec = make_eeg_session(np.random.default_rng(8), EEGUser(), n_trials=14)
    end_s = rec.annotations[8].onset_s + 2.0  # mid-trial: 8 trials recorded, 6 not
    n = round(end_s * rec.fs_hz)
    inside = tuple(a for a in rec.annotations if a.onset_s < end_s - 0.5)
    assert len(inside) == 9 and len(rec.annotations) == 14
    paths = {}
    for name, ann in (("listed", rec.annotations), ("recorded", inside)):
        paths[name] = write_recording(tmp_path / f"{name}.edf", Recording(
            rec.data[:, :n], rec.fs_hz, rec.labels, rec.units, ann))
    out = {}
    for name, path in paths.items():
        caplog.clear()
        assert bci_main(["evaluate", "--calibration", str(path), "--input", str(path),
                         "--json"]) == 0
        out[name] = json.loads(capsys.readouterr().out)
        assert ("5 of 14 target annotation(s) outside the recording" in caplog.text) == (
            name == "listed")
    assert out["listed"]["metrics"]["n_events"] == 9
    assert out["listed"] == out["recorded"]


def test_synth_annotates_only_the_trials_its_duration_holds(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        caplog: pytest.LogCaptureFixture) -> None:
    from bci.__main__ import main as bci_main
    from gateway.recordings import read_recording

    path = tmp_path / "short.edf"
    assert bci_main(["synth", "--out", str(path), "--duration-s", "120", "--json"]) == 0
    captured = capsys.readouterr()
    events = read_recording(path).events("feet")
    assert json.loads(captured.out)["events"] == len(events) > 0
    assert all(a.onset_s + a.duration_s <= 120.0 for a in events)
    assert f"{20 - len(events)} of the 20 trials asked for do not end" in caplog.text


def test_eog_classify_says_which_trials_the_recording_does_not_hold(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        caplog: pytest.LogCaptureFixture) -> None:
    from eog.__main__ import main as eog_main
    from eog.synthetic import make_eog_session

    rec = make_eog_session(np.random.default_rng(5), n_per_class=2)
    cal = write_recording(tmp_path / "cal.edf", rec)
    n = rec.data.shape[1] // 2
    cut = write_recording(tmp_path / "cut.edf", Recording(
        rec.data[:, :n], rec.fs_hz, rec.labels, rec.units, rec.annotations))
    assert eog_main(["classify", "--calibration", str(cal), "--input", str(cut), "--json"]) == 0
    trials = json.loads(capsys.readouterr().out)["trials"]
    past = [t for t in trials if t["onset_s"] >= n / rec.fs_hz]
    assert len(trials) == len(rec.annotations) and past  # one result each (contracts)
    assert all(t["direction"] is None for t in past)
    assert f"{len(past)} of {len(trials)} trial annotation(s) outside the recording" in caplog.text


def test_eog_reads_the_calibrations_labels_unless_told_others(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A JSON calibration names its channels: ``detect`` and ``classify`` read them without
    flags (``detect`` asked for ``EOG H`` whatever the calibration said), and
    ``--horizontal``/``--vertical`` name the input's channels for every command
    (``classify`` ignored them and asked for the calibration's)."""
    from eog.__main__ import main as eog_main
    from eog.synthetic import make_eog_session

    rec = make_eog_session(np.random.default_rng(6), n_per_class=2)
    std = write_recording(tmp_path / "std.edf", rec)
    other = write_recording(tmp_path / "other.edf", Recording(
        rec.data, rec.fs_hz, ("HEOG", "VEOG"), rec.units, rec.annotations))
    flags = ["--horizontal", "heog", "--vertical", "VEOG."]  # matched as contracts.md says

    def run(*args: str) -> object:
        assert eog_main([*args, "--json"]) == 0, args
        return json.loads(capsys.readouterr().out)

    run("calibrate", "--input", str(other), *flags, "--out", str(tmp_path / "other.json"))
    run("calibrate", "--input", str(std), "--out", str(tmp_path / "std.json"))
    for cmd in ("detect", "classify"):
        want = run(cmd, "--calibration", str(std), "--input", str(std))
        assert want and want == run(cmd, "--calibration", str(tmp_path / "other.json"),
                                    "--input", str(other))
        assert want == run(cmd, "--calibration", str(tmp_path / "std.json"), "--input",
                           str(other), *flags)


def _strict(text: str) -> object:
    def refuse(name: str) -> object:
        raise AssertionError(f"{name} is not JSON")
    return json.loads(text, parse_constant=refuse)


def test_a_figure_not_computed_is_null_not_nan(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """One trial per class leaves the cross-validation's figures uncomputed: ``eog calibrate
    --json`` failed with "Out of range float values are not JSON compliant", and the file it
    saved held ``NaN``, which is not JSON."""
    from eog.__main__ import main as eog_main
    from eog.synthetic import make_eog_session

    rec = write_recording(tmp_path / "one.edf", make_eog_session(np.random.default_rng(0),
                                                                 n_per_class=1))
    out = tmp_path / "one.json"
    code = eog_main(["calibrate", "--input", str(rec), "--out", str(out), "--json"])
    assert code in (0, 3)
    printed = _strict(capsys.readouterr().out)
    assert isinstance(printed, dict) and printed["quality"]["cv_accuracy_excursion"] is None
    saved = _strict(out.read_text())
    assert isinstance(saved, dict) and saved["quality"]["cv_accuracy_excursion"] is None


def test_bci_reads_the_derivation_its_calibration_was_made_on(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A JSON calibration made with ``--derivation C3-C4`` is run on C3-C4 of the input, not
    silently on the default Cz-FCz (which this file also holds)."""
    from bci.__main__ import main as bci_main

    rng = np.random.default_rng(9)
    imagery = make_eeg_session(rng, EEGUser(), n_trials=12)
    idle = make_eeg_session(rng, EEGUser(responder=False), n_trials=0,
                            duration_s=imagery.duration_s)
    both = write_recording(tmp_path / "four.edf", Recording(
        np.vstack([idle.data, imagery.data]), imagery.fs_hz,
        ("Cz", "FCz", "C3", "C4"), ("uV",) * 4, imagery.annotations))
    cal = tmp_path / "c3c4.json"
    assert bci_main(["calibrate", "--input", str(both), "--derivation", "C3-C4", "--out",
                     str(cal), "-q"]) == 0
    capsys.readouterr()

    def evaluate(*args: str) -> object:
        assert bci_main(["evaluate", "--input", str(both), *args, "--json"]) == 0
        return json.loads(capsys.readouterr().out)["metrics"]

    want = evaluate("--calibration", str(both), "--derivation", "C3-C4")
    assert evaluate("--calibration", str(cal)) == want
    assert evaluate("--calibration", str(cal), "--derivation", "C3-C4") == want
    assert evaluate("--calibration", str(cal), "--derivation", "Cz-FCz") != want


def test_bci_evaluate_scores_against_its_calibrations_label(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        caplog: pytest.LogCaptureFixture) -> None:
    """A calibration made on EEGMMIDB-style ``T2`` annotations is scored on the input's ``T2``
    (it scored against ``feet``: 0 events, TPR 0, without a word); a label the input lacks
    is said."""
    from bci.__main__ import main as bci_main
    from gateway.recording import Annotation

    rec = make_eeg_session(np.random.default_rng(10), EEGUser(), n_trials=10)
    t2 = write_recording(tmp_path / "t2.edf", Recording(
        rec.data, rec.fs_hz, rec.labels, rec.units,
        tuple(Annotation(a.onset_s, a.duration_s, "T2") for a in rec.annotations)))
    cal = tmp_path / "t2.json"
    assert bci_main(["calibrate", "--input", str(t2), "--target-label", "T2", "--out", str(cal),
                     "-q"]) == 0
    capsys.readouterr()

    def metrics(*args: str) -> dict[str, float]:
        assert bci_main(["evaluate", "--input", str(t2), *args, "--json"]) == 0
        out: dict[str, float] = json.loads(capsys.readouterr().out)["metrics"]
        return out

    want = metrics("--calibration", str(t2), "--target-label", "T2")
    assert want["n_events"] == 10 and metrics("--calibration", str(cal)) == want
    caplog.clear()
    assert metrics("--calibration", str(cal), "--target-label", "feet")["n_events"] == 0
    assert "no 'feet' annotations to score against; its annotations: 'T2'" in caplog.text


def test_annotations_written_twice_are_one_trial(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        caplog: pytest.LogCaptureFixture) -> None:
    """An event list merged into a file that already held it: each trial twice. Counted
    twice, every trial is also a miss (TPR halved) and, in a calibration, the same trial on
    both sides of a cross-validation split."""
    from bci.__main__ import main as bci_main
    from eog.__main__ import main as eog_main
    from eog.synthetic import make_eog_session

    eeg = make_eeg_session(np.random.default_rng(11), EEGUser(), n_trials=12)
    eog = make_eog_session(np.random.default_rng(11), n_per_class=3)
    for main, rec, cmd in ((bci_main, eeg, "evaluate"), (eog_main, eog, "calibrate")):
        out = {}
        for name, ann in (("once", rec.annotations), ("twice", rec.annotations * 2)):
            path = write_recording(tmp_path / f"{cmd}-{name}.edf", Recording(
                rec.data, rec.fs_hz, rec.labels, rec.units, ann))
            args = (["--calibration", str(path), "--input", str(path)] if cmd == "evaluate"
                    else ["--input", str(path)])
            caplog.clear()
            assert main([cmd, *args, "--json"]) == 0
            out[name] = json.loads(capsys.readouterr().out)
            assert ("repeat another's onset: counted once" in caplog.text) == (name == "twice")
        assert out["twice"] == out["once"], cmd


def test_eog_calibrates_on_the_trials_it_holds_as_if_alone(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A truncated calibration recording keeps its whole cue list: the calibration is the
    one of the trials it holds (the trial-centroid pipeline now takes its features from the
    same trials as its labels; with the trials outside at the end of the list, as here, the
    old code's rows happened to line up: the duplicates test above is the one they did not)."""
    from eog.__main__ import main as eog_main
    from eog.synthetic import make_eog_session

    rec = make_eog_session(np.random.default_rng(12), n_per_class=8)
    end_s = rec.duration_s * 0.8
    inside = tuple(a for a in rec.annotations if a.onset_s + (a.duration_s or 1.5) <= end_s)
    assert 0 < len(inside) < len(rec.annotations)
    out = {}
    for name, ann in (("listed", rec.annotations), ("held", inside)):
        path = write_recording(tmp_path / f"{name}.edf", Recording(
            rec.data[:, :round(end_s * rec.fs_hz)], rec.fs_hz, rec.labels, rec.units, ann))
        assert eog_main(["calibrate", "--input", str(path), "--json"]) == 0
        out[name] = json.loads(capsys.readouterr().out)
    assert out["listed"] == out["held"]
