"""Cue-free commands scored against cued trials (eog.scoring)."""

from __future__ import annotations

import pytest

from eog.directions import Direction, Size
from eog.online import GazeCommand
from eog.scoring import TRIAL_TAIL_S, score_commands
from gateway.recording import Annotation

TRIALS = (Annotation(10.0, 2.0, "gaze:R:long"), Annotation(20.0, 2.0, "gaze:U:short"),
          Annotation(30.0, 2.0, "blink"), Annotation(40.0, 2.0, "rest"))


def _cmd(onset_s: float, d: Direction, s: Size) -> GazeCommand:
    return GazeCommand(onset_s + 0.45, onset_s, d, s)


def test_right_wrong_second_and_outside_commands_are_told_apart() -> None:
    cmds = [_cmd(10.3, Direction.R, Size.LONG),  # right
            _cmd(11.5, Direction.L, Size.LONG),  # a second one in the same trial: false
            _cmd(20.3, Direction.U, Size.LONG),  # the trial's, wrong size: not right, not false
            _cmd(30.2, Direction.U, Size.SHORT),  # in a blink trial: false
            _cmd(40.5, Direction.D, Size.SHORT),  # in a rest trial: false
            _cmd(50.0, Direction.R, Size.SHORT)]  # outside every trial: false
    s = score_commands(cmds, TRIALS, 60.0)
    assert (s.n_gaze, s.correct, s.false) == (2, 1, 4)
    assert s.correct_fraction == 0.5
    outside_min = (60.0 - 2 * (2.0 + TRIAL_TAIL_S)) / 60.0
    assert s.false_per_min == pytest.approx(4 / outside_min)
    assert s.latencies_s == pytest.approx((0.45, 0.45))


def test_a_command_just_past_the_trial_still_counts_for_it() -> None:
    late = _cmd(12.0 + TRIAL_TAIL_S - 0.01, Direction.R, Size.LONG)
    assert score_commands([late], TRIALS, 60.0).correct == 1
    assert score_commands([_cmd(12.0 + TRIAL_TAIL_S + 0.01, Direction.R, Size.LONG)],
                          TRIALS, 60.0).false == 1
