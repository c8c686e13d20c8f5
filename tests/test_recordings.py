from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

from gateway.recordings import (
    Annotation,
    Recording,
    normalise_label,
    read_recording,
    write_recording,
)
from safety.errors import FesError, RecordingError

HAS_MNE = importlib.util.find_spec("mne") is not None


def test_s001r06_channels_rate_and_annotations(data_dir: Path) -> None:
    rec = read_recording(data_dir / "eeg" / "S001R06.edf")
    assert len(rec.labels) == 64
    assert rec.fs_hz == 160.0
    assert rec.n_samples == 20000
    texts = {a.text for a in rec.annotations}
    assert texts == {"T0", "T1", "T2"}
    t2 = rec.events("T2")
    assert len(t2) == 8
    assert all(a.duration_s is not None and 4.0 <= a.duration_s <= 4.3 for a in t2)
    assert [a.onset_s for a in rec.annotations] == sorted(a.onset_s for a in rec.annotations)
    assert set(rec.units) == {"uV"}


_DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
EEG_DIR = Path(os.environ.get("FESGATE_DATA", _DEFAULT_DATA)) / "eeg"


@pytest.mark.parametrize("name", sorted(p.name for p in EEG_DIR.glob("*.edf")) or ["S001R06.edf"])
def test_every_eegmmidb_file_reads(data_dir: Path, name: str) -> None:
    rec = read_recording(data_dir / "eeg" / name)
    assert rec.fs_hz == 160.0 and len(rec.labels) == 64
    cz_fcz = rec.derivation("Cz-FCz")
    assert cz_fcz.shape == (rec.n_samples,)
    assert 1.0 < float(np.std(cz_fcz)) < 500.0  # a real EEG difference in microvolts
    if name.endswith(("R01.edf", "R02.edf")):
        assert not rec.events("T2")
    else:
        assert rec.events("T1") and rec.events("T2")


@pytest.mark.parametrize("name", ["eogert_test001.edf", "abbrash_test.edf"])
def test_eog_files_read(data_dir: Path, name: str) -> None:
    rec = read_recording(data_dir / "eog" / name)
    assert rec.fs_hz == 250.0
    assert rec.has_channel("H") and rec.has_channel("eog v")
    assert rec.annotations == ()
    assert set(rec.units) == {"uV"}
    assert rec.channel("EOG H").shape == (rec.n_samples,)


def test_abbrash_converted_from_millivolts(data_dir: Path, tmp_path: Path) -> None:
    import pyedflib

    path = data_dir / "eog" / "abbrash_test.edf"
    with pyedflib.EdfReader(str(path)) as reader:
        assert reader.getPhysicalDimension(0).strip().lower() == "mv"
        raw_mv = reader.readSignal(0)
    rec = read_recording(path)
    np.testing.assert_allclose(rec.channel("EOG H"), raw_mv * 1e3)


@pytest.mark.skipif(not HAS_MNE, reason="needs the 'formats' extra (mne)")
def test_gdf_through_mne(data_dir: Path) -> None:
    rec = read_recording(data_dir / "eeg" / "tie-fighter-freetime.gdf")
    assert rec.fs_hz == 512.0
    assert rec.has_channel("Cz")
    assert 120 < rec.duration_s < 135
    moves = rec.events("33282")
    assert len(moves) == 10
    assert all(0 <= a.onset_s < rec.duration_s for a in moves)


def test_gdf_without_mne_names_the_extra(data_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "mne", None)
    with pytest.raises(RecordingError, match=r"fesgate\[formats\]"):
        read_recording(data_dir / "eeg" / "tie-fighter-freetime.gdf")


@pytest.mark.parametrize(("label", "want"), [
    ("Cz..", "cz"), ("Fcz.", "fcz"), ("EEG Cz", "cz"), ("eog  V", "v"), ("C Z", "cz"),
    ("FCz", "fcz"), ("EEG Fpz-Cz", "fpz-cz"),
])
def test_normalise_label(label: str, want: str) -> None:
    assert normalise_label(label) == want


def _toy(n: int = 1000, fs: float = 250.0) -> Recording:
    rng = np.random.default_rng(1)
    data = rng.normal(0, 50, size=(3, n))
    return Recording(data, fs, ("EEG Cz", "Fcz.", "EEG Fpz-Cz"), ("uV", "uV", "uV"),
                     (Annotation(1.0, 3.0, "feet"), Annotation(0.5, None, "rest")))


def test_label_lookup_and_derivation() -> None:
    rec = _toy()
    assert rec.index("cz") == 0 and rec.index("FCZ") == 1
    np.testing.assert_array_equal(rec.derivation("Cz-FCz"), rec.data[0] - rec.data[1])
    np.testing.assert_array_equal(rec.derivation("Fpz-Cz"), rec.data[2])  # whole label first
    np.testing.assert_array_equal(rec.derivation("Cz"), rec.data[0])
    assert rec.annotations[0].text == "rest"  # sorted by onset


def test_unknown_label_lists_the_labels_present() -> None:
    rec = _toy()
    with pytest.raises(RecordingError, match=r"no channel 'C3'.*EEG Cz, Fcz\., EEG Fpz-Cz"):
        rec.channel("C3")
    with pytest.raises(RecordingError, match="no channel 'Pz'"):
        rec.derivation("Cz-Pz")
    with pytest.raises(ValueError, match="no channel"):  # RecordingError is a ValueError
        rec.channel("nope")


@pytest.mark.parametrize("suffix", [".edf", ".bdf"])
def test_write_read_round_trip(tmp_path: Path, suffix: str) -> None:
    rec = _toy(n=1000)
    path = write_recording(tmp_path / f"toy{suffix}", rec)
    back = read_recording(path)
    assert back.labels == rec.labels and back.fs_hz == rec.fs_hz
    assert back.n_samples == 1000  # 4 whole records of 250 samples
    bound = float(np.ceil(np.abs(rec.data).max() * 1.0001))
    step = 2 * bound / (2 ** (24 if suffix == ".bdf" else 16) - 1)
    np.testing.assert_allclose(back.data, rec.data, atol=step)
    assert [(a.onset_s, a.duration_s, a.text) for a in back.annotations] == \
        [(0.5, None, "rest"), (1.0, 3.0, "feet")]
    assert not list(tmp_path.glob(".*part"))


def test_partial_record_is_padded(tmp_path: Path) -> None:
    rec = _toy(n=1100)
    back = read_recording(write_recording(tmp_path / "p.edf", rec))
    assert back.n_samples == 1250
    np.testing.assert_allclose(back.data[:, :1100], rec.data, atol=0.01 * np.abs(rec.data).max())


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="not found"):
        read_recording(tmp_path / "absent.edf")


def test_a_folder_named_as_a_recording_says_so(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="is a folder"):
        read_recording(tmp_path)


def test_flat_seconds_counts_whole_windows_of_a_constant_channel() -> None:
    from gateway.recordings import flat_seconds

    fs = 100.0
    row = np.random.default_rng(0).normal(size=1000)
    assert flat_seconds(row, fs) == 0.0
    row[250:620] = 3.0  # 3.7 s constant: windows 3, 4 and 5 are wholly inside
    assert flat_seconds(row, fs) == pytest.approx(3.0)
    assert flat_seconds(np.zeros(50), fs) == 0.0  # shorter than a window


def test_the_cli_reader_warns_of_a_flat_channel(tmp_path: Path,
                                                caplog: pytest.LogCaptureFixture) -> None:
    import types

    from gateway.recordings import read_input

    rng = np.random.default_rng(1)
    data = np.vstack([rng.normal(size=2500), np.r_[rng.normal(size=500), np.zeros(2000)]])
    path = tmp_path / "half_off.edf"
    write_recording(path, Recording(data, 250.0, ("Cz", "FCz"), ("uV", "uV")))
    args = types.SimpleNamespace(allow_truncated=False, stream=None)
    with caplog.at_level("WARNING", logger="gateway.recordings"):
        read_input(args, path)
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 1 and "channel FCz is flat for 8 of 10 s" in msgs[0], msgs


def test_truncated_file_error_and_recovery(tmp_path: Path) -> None:
    rec = _toy(n=2500)
    path = write_recording(tmp_path / "t.edf", rec)
    raw = path.read_bytes()
    cut = tmp_path / "cut.edf"
    cut.write_bytes(raw[: len(raw) - 700])  # the last record is incomplete
    with pytest.raises(RecordingError, match="truncated"):
        read_recording(cut)
    back = read_recording(cut, allow_truncated=True)
    assert back.n_samples < 2500 and back.n_samples % 250 == 0 and back.n_samples >= 2000
    np.testing.assert_allclose(back.data, rec.data[:, : back.n_samples],
                               atol=0.01 * np.abs(rec.data).max())
    tiny = tmp_path / "tiny.edf"
    tiny.write_bytes(raw[:100])
    with pytest.raises(RecordingError):
        read_recording(tiny, allow_truncated=True)


def test_garbage_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.edf"
    bad.write_bytes(b"this is not an EDF file" * 20)
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(bad)


def test_nan_is_rejected() -> None:
    data = np.zeros((1, 100))
    data[0, 50] = np.nan
    with pytest.raises(RecordingError, match=r"NaN.*0\.200 s"):
        Recording(data, 250.0, ("Cz",))


def _edf_of_rates(path: Path, signals: list[tuple[str, float, np.ndarray]]) -> Path:
    """Write an EDF+ whose channels (label, rate [Hz], 1 s of samples [uV]) may differ in rate."""
    import pyedflib

    w = pyedflib.EdfWriter(str(path), len(signals), file_type=pyedflib.FILETYPE_EDFPLUS)
    hdr = {"dimension": "uV", "physical_min": -100, "physical_max": 100,
           "digital_min": -32768, "digital_max": 32767, "transducer": "", "prefilter": ""}
    w.setSignalHeaders([{**hdr, "label": label, "sample_frequency": fs}
                        for label, fs, _ in signals])
    w.writeSamples([x for _, _, x in signals])
    w.close()
    return path


def test_mixed_rates(tmp_path: Path) -> None:
    path = _edf_of_rates(tmp_path / "mixed.edf", [("Cz", 250, np.zeros(250)),
                                                  ("FCz", 125, np.zeros(125))])
    with pytest.raises(RecordingError, match=r"mixed sampling rates.*Cz=250 Hz, FCz=125 Hz"):
        read_recording(path)
    assert read_recording(path, channels=["FCz"]).fs_hz == 125.0


def test_bad_shapes_and_rates() -> None:
    with pytest.raises(RecordingError):
        Recording(np.zeros(10), 100.0, ("a",))
    with pytest.raises(RecordingError):
        Recording(np.zeros((2, 10)), 100.0, ("a",))
    with pytest.raises(RecordingError):
        Recording(np.zeros((1, 10)), 0.0, ("a",))
    with pytest.raises(RecordingError, match="whole number"):
        write_recording("x.edf", Recording(np.zeros((1, 10)), 100.5, ("a",)))


def test_recording_is_read_only_and_error_tree() -> None:
    rec = _toy()
    with pytest.raises(ValueError, match="read-only"):
        rec.data[0, 0] = 1.0
    assert issubclass(RecordingError, FesError) and issubclass(RecordingError, ValueError)


def test_crop_and_select() -> None:
    rec = _toy(n=1000)
    part = rec.crop(0.8, 2.0)
    assert part.n_samples == 300 and [a.text for a in part.annotations] == ["feet"]
    assert part.annotations[0].onset_s == pytest.approx(0.2)
    sel = rec.select(["fcz", "cz"])
    assert sel.labels == ("Fcz.", "EEG Cz")


def test_many_annotations_are_all_written_or_refused(tmp_path: Path) -> None:
    """EDF+ holds one annotation per annotation signal and record: none is dropped silently."""
    data = np.zeros((1, 250 * 10))
    many = tuple(Annotation(0.01 * k, 0.005, f"stim ch{k % 8 + 1} 40Hz 40mA 300us")
                 for k in range(300))  # 30 per record of 10 records
    back = read_recording(write_recording(tmp_path / "a.edf",
                                          Recording(data, 250.0, ("Cz",), ("uV",), many)))
    assert [a.text for a in back.annotations] == [a.text for a in many]
    too_many = tuple(Annotation(0.001 * k, None, "x") for k in range(10 * 64 + 1))
    with pytest.raises(RecordingError, match="do not fit"):
        write_recording(tmp_path / "b.edf", Recording(data, 250.0, ("Cz",), ("uV",), too_many))
    assert not (tmp_path / "b.edf").exists()


def test_a_chooser_reads_only_the_channels_a_derivation_needs(tmp_path: Path) -> None:
    from gateway.recordings import derivation_labels

    path = _edf_of_rates(tmp_path / "mixed.edf", [("Cz..", 250, np.full(250, 10.0)),
                                                  ("SpO2", 1, np.zeros(1)),
                                                  ("EEG Fpz-Cz", 250, np.full(250, 4.0))])
    rec = read_recording(path, channels=lambda labels: derivation_labels("cz-fpz-cz", labels))
    assert rec.labels == ("Cz..", "EEG Fpz-Cz")
    assert np.allclose(rec.derivation("Cz-Fpz-Cz"), 6.0, atol=0.01)
    assert read_recording(path, channels=lambda labels: derivation_labels("Fpz-Cz", labels)
                          ).labels == ("EEG Fpz-Cz",)
    with pytest.raises(RecordingError, match=r"mixed.edf: no channel 'Pz'; channels present: "
                                             r"Cz\.\., SpO2, EEG Fpz-Cz"):
        read_recording(path, channels=lambda labels: derivation_labels("Cz-Pz", labels))
    assert derivation_labels("cz-fcz", ["Fcz.", "Cz..", "Oz.."]) == ("Cz..", "Fcz.")


def test_a_file_that_fails_to_open_on_another_thread_cannot_spoil_a_read(tmp_path: Path) -> None:
    """edflib is not thread-safe: without the process-wide lock, a truncated file opened beside
    a good one spoiled about one read in four of the good one (wrong samples, no annotations)."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(5)
    good = write_recording(tmp_path / "good.edf", Recording(
        rng.normal(0.0, 20.0, (2, 16_000)), 160.0, ("Cz", "FCz"), ("uV", "uV"),
        tuple(Annotation(5.0 + 7.0 * k, 4.0, "feet") for k in range(12))))
    cut = tmp_path / "cut.edf"
    cut.write_bytes(good.read_bytes()[:300])
    want = read_recording(good)
    spoiled = 0
    with ThreadPoolExecutor(2) as pool:
        for _ in range(30):
            bad = pool.submit(read_recording, cut)
            got = pool.submit(read_recording, good).result()
            with pytest.raises(RecordingError):
                bad.result()
            spoiled += not (np.array_equal(got.data, want.data)
                            and got.annotations == want.annotations)
    assert spoiled == 0
