from __future__ import annotations

import pytest

from bci.metrics import Event, Metrics, score
from bci.selection import Choice, _pick


def test_hit_window_and_counting_rules() -> None:
    events = [Event(10.0, 4.0), Event(40.0, 4.0)]  # windows [10.5, 17] and [40.5, 47]
    m = score([10.2, 12.0, 13.0, 17.0, 25.0, 47.1], events, 60.0)
    # 10.2 too early -> FP; 12.0 hit; 13.0 in a hit window -> neither; 17.0 in window -> neither
    assert m.hits == 1 and m.n_events == 2 and m.tpr == 0.5
    assert m.false_positives == 3  # 10.2, 25.0, 47.1
    assert m.minutes_outside == pytest.approx((60 - 13.0) / 60)
    assert m.fp_per_min == pytest.approx(3 / ((60 - 13.0) / 60))
    assert m.median_latency_s == pytest.approx(2.0)


def test_overlapping_windows_take_the_first_free_event() -> None:
    events = [Event(0.0, 4.0), Event(5.0, 4.0)]  # [0.5, 7] and [5.5, 12]
    m = score([2.0, 6.0], events, 20.0)
    assert m.hits == 2 and m.false_positives == 0


def test_no_detections() -> None:
    m = score([], [Event(5.0)], 30.0)
    assert m.tpr == 0.0 and m.median_latency_s is None and m.fp_per_min == 0.0


def test_unresolvable_choice_takes_the_widest_plateau_at_its_top() -> None:
    def m(hits: int, fp: int) -> Metrics:
        return Metrics(hits / 5, fp / 0.5, 4.0, hits, 5, fp, 0.5)

    narrow = [Choice((21.0, 25.0), t, 0.25, 0.75, m(5, 0 if t == 10.0 else 1)) for t in
              (8.0, 9.0, 10.0)]
    wide = [Choice((22.0, 26.0), t, 0.25, 0.70, m(5, 0 if 4.0 <= t <= 7.0 or t == 12.0 else 2))
            for t in (3.0, 4.0, 5.0, 6.0, 7.0, 11.0, 12.0)]  # 12: an island, not the plateau
    worse = [Choice((14.0, 24.0), t, 0.5, 0.80, m(4, 0)) for t in (2.0, 20.0)]
    got = _pick([*narrow, *wide, *worse], target_fp_per_min=0.3)  # 0.5 min: unresolvable
    assert (got.band_hz, got.threshold) == ((22.0, 26.0), 7.0)
