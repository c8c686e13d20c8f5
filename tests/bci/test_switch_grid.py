"""The calibration's vectorised threshold search equals the switch it calibrates."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bci.metrics import Event
from bci.selection import SpanScorer
from bci.switch import SwitchFSM, switch_events
from bci.switch_grid import grid_events, grid_runs


@settings(max_examples=300, deadline=None)
@given(rows=st.lists(st.lists(st.booleans(), min_size=1, max_size=60), min_size=1,
                     max_size=6),
       repeat=st.integers(1, 6), fs=st.sampled_from([10.0, 50.0, 160.0, 250.0]),
       dwell=st.sampled_from([0.0, 0.01, 0.05, 0.2, 0.5, 1.0 / 3.0]),
       refractory=st.sampled_from([0.0, 0.03, 0.3, 1.0, 7.3]), t0=st.floats(0, 1000))
def test_each_row_gets_the_events_of_the_switch(rows: list[list[bool]], repeat: int,
                                               fs: float, dwell: float, refractory: float,
                                               t0: float) -> None:
    n = max(len(r) for r in rows)
    above = np.repeat(np.array([r + [False] * (n - len(r)) for r in rows]), repeat, axis=1)
    t = t0 + np.arange(above.shape[1]) / fs
    got = grid_events(t, above, dwell, refractory)
    for row, found in zip(above, got, strict=True):
        fsm = SwitchFSM(dwell, refractory)
        want = [float(tt) for tt, a in zip(t, row, strict=True) if fsm.step(float(tt), bool(a))]
        assert found == want == switch_events(t, row, dwell, refractory)[0]


def test_runs_do_not_cross_rows() -> None:
    above = np.array([[True, True], [True, False], [False, True]])
    r, s, e = grid_runs(above)
    assert list(zip(r.tolist(), s.tolist(), e.tolist(), strict=True)) == [
        (0, 0, 2), (1, 0, 1), (2, 1, 2)]


@settings(max_examples=200, deadline=None)
@given(onsets=st.lists(st.floats(0, 500), min_size=0, max_size=12, unique=True),
       found=st.lists(st.lists(st.floats(-10, 520), max_size=15), min_size=1, max_size=5),
       cut=st.floats(50, 450))
def test_metrics_of_many_rows_equal_one_at_a_time(onsets: list[float],
                                                 found: list[list[float]], cut: float) -> None:
    events = [Event(o, 4.0) for o in sorted(onsets)]
    scorer = SpanScorer(events, [(0.0, cut), (cut + 5.0, 510.0)])
    assert scorer.metrics_many(found) == [scorer.metrics(f) for f in found]
