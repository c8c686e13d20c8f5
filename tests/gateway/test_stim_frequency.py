"""The stimulation frequency whose harmonics avoid a detector's band (issue 23, item 3)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.stim_frequency import MARGIN_HZ, choose_frequency, clearance_hz, lines_hz
from safety.errors import ConfigError


def test_lines_are_the_harmonics_below_nyquist() -> None:
    assert lines_hz(40.0, 250.0) == [40.0, 80.0, 120.0]
    assert lines_hz(30.0, 1000.0)[-1] == 480.0
    assert lines_hz(100.0, 200.0) == []  # at Nyquist: nothing sampled as a line


def test_clearance_is_zero_inside_and_counts_harmonics() -> None:
    assert clearance_hz(25.0, (20.0, 30.0), 250.0) == 0.0
    assert clearance_hz(40.0, (20.0, 30.0), 250.0) == 10.0
    assert clearance_hz(12.0, (20.0, 30.0), 250.0) == 0.0  # its 2nd harmonic, 24 Hz
    assert clearance_hz(16.0, (20.0, 30.0), 250.0) == 2.0  # 16 and 32 Hz
    assert math.isinf(clearance_hz(200.0, (20.0, 30.0), 250.0))


def test_the_clinicians_frequency_is_kept_when_it_is_clear() -> None:
    c = choose_frequency((20.0, 30.0), 250.0, (20.0, 50.0), 40.0)
    assert (c.frequency_hz, c.clear, c.changed) == (40.0, True, False)


def test_the_nearest_clear_frequency_replaces_one_in_the_band() -> None:
    c = choose_frequency((20.0, 30.0), 250.0, (20.0, 50.0), 30.0)
    assert (c.frequency_hz, c.clear, c.changed) == (33.0, True, True)
    assert c.clearance_hz == pytest.approx(3.0)
    below = choose_frequency((24.0, 34.0), 500.0, (10.0, 30.0), 30.0)
    assert below.frequency_hz == 21.0  # 21 and 42 Hz; 22 Hz would be 2 Hz from 24


def test_no_clear_frequency_gives_the_best_and_says_so() -> None:
    c = choose_frequency((14.0, 35.0), 250.0, (20.0, 30.0), 25.0)
    assert not c.clear and c.clearance_hz == 0.0  # every one of 20-30 Hz is in the band
    assert 20.0 <= c.frequency_hz <= 30.0
    assert "no allowed frequency" in c.reason


@pytest.mark.parametrize("allowed", [(0.0, 50.0), (40.0, 30.0)])
def test_bad_ranges_are_refused(allowed: tuple[float, float]) -> None:
    with pytest.raises(ConfigError):
        choose_frequency((20.0, 30.0), 250.0, allowed, 40.0)


@settings(max_examples=200, deadline=None)
@given(lo=st.floats(8.0, 34.0), width=st.floats(2.0, 12.0), fs=st.sampled_from([160.0, 250.0,
       500.0, 1000.0]), a=st.integers(10, 50), b=st.integers(10, 50), current=st.integers(10, 50))
def test_a_clear_choice_keeps_every_line_out_of_the_band(lo: float, width: float, fs: float,
                                                         a: int, b: int, current: int) -> None:
    allowed = (float(min(a, b)), float(max(a, b)))
    band = (lo, lo + width)
    c = choose_frequency(band, fs, allowed, float(current))
    assert allowed[0] <= c.frequency_hz <= allowed[1]
    if c.clear:
        assert all(f <= band[0] - MARGIN_HZ + 1e-9 or f >= band[1] + MARGIN_HZ - 1e-9
                   for f in lines_hz(c.frequency_hz, fs))
    if allowed[0] <= current <= allowed[1] and clearance_hz(current, band, fs) >= MARGIN_HZ:
        assert not c.changed
