from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bci.switch import SwitchFSM, SwitchMode, SwitchState, switch_events


def test_exact_timeline() -> None:
    # 10 Hz samples; above from 1.0 to 3.0 s and from 3.5 to 9.0 s
    t = np.round(np.arange(100) * 0.1, 10)
    above = ((t >= 1.0) & (t < 3.0)) | ((t >= 3.5) & (t < 9.0))
    fsm = SwitchFSM(dwell_s=0.5, refractory_s=2.0)
    got = [float(tt) for tt, a in zip(t, above, strict=True) if fsm.step(float(tt), bool(a))]
    # event at 1.5 (dwell), refractory to 3.5; the run from 3.5 dwells again -> 4.0; then 6.5
    assert got == [1.5, 4.0, 6.5]
    ev, st_ = switch_events(t, above, 0.5, 2.0)
    assert ev == got and st_.mode is SwitchMode.IDLE


def test_dwell_needs_continuous_supra_threshold_samples() -> None:
    t = np.arange(20) * 0.1
    above = np.array([True, True, True, False] * 5)
    assert switch_events(t, above, 0.3, 1.0)[0] == []


@settings(max_examples=300, deadline=None)
@given(pattern=st.lists(st.booleans(), min_size=1, max_size=300),
       repeat=st.integers(1, 8), fs=st.sampled_from([10.0, 100.0, 160.0, 250.0]),
       dwell=st.sampled_from([0.0, 0.01, 0.05, 0.2, 0.5]),
       refractory=st.sampled_from([0.0, 0.03, 0.3, 1.0]),
       cuts=st.lists(st.integers(1, 60), max_size=20), t0=st.floats(0, 1000))
def test_vectorised_equals_state_machine(pattern: list[bool], repeat: int, fs: float,
                                         dwell: float, refractory: float, cuts: list[int],
                                         t0: float) -> None:
    above = np.repeat(np.array(pattern), repeat)
    t = t0 + np.arange(above.size) / fs
    fsm = SwitchFSM(dwell, refractory)
    want = [float(tt) for tt, a in zip(t, above, strict=True) if fsm.step(float(tt), bool(a))]
    got: list[float] = []
    state, i = SwitchState(), 0
    for n in [*cuts, above.size]:
        ev, state = switch_events(t[i:i + n], above[i:i + n], dwell, refractory, state)
        got += ev
        i += n
        if i >= above.size:
            break
    assert got == want
    assert state == fsm.state
