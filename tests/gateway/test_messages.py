"""Message versions and compatible extensions of the payloads (``contracts.md``)."""

from __future__ import annotations

import pytest

from gateway.messages import StimMsg
from safety.errors import MessageError


def test_stim_timing_is_a_compatible_extension() -> None:
    """A ``stim`` without ``train_t0_s`` (an older gateway) decodes; a bad one is refused."""
    old = (b'{"v":1,"node":"gateway","epoch":1,"seq":1,"t_s":2.0,"frequency_hz":40.0,'
           b'"channels":[]}')
    msg = StimMsg.from_bytes(old)
    assert msg.train_t0_s is None and msg.inter_pulse_s is None
    new = StimMsg("gateway", 1, 2, t_s=2.0, frequency_hz=40.0, channels=[], train_t0_s=1.5)
    assert StimMsg.from_bytes(new.to_bytes()).train_t0_s == 1.5
    with pytest.raises(MessageError, match="train_t0_s"):
        StimMsg.from_bytes(old.replace(b'"channels":[]', b'"channels":[],"train_t0_s":-3'))
    with pytest.raises(MessageError, match="missing field 't_s'"):
        StimMsg.from_bytes(old.replace(b'"t_s":2.0,', b''))


def test_gaze_directions_are_defined_once() -> None:
    """``cmd/eog``, the menu and eog's classes use the same directions and sizes (issue 19)."""
    from eog.directions import Direction as EogDirection
    from eog.directions import Size as EogSize
    from gateway import messages
    from gateway.gaze import DIRECTIONS, SIZES, Direction, Size

    assert EogDirection is Direction and EogSize is Size
    assert messages.DIRECTIONS is DIRECTIONS and SIZES == ("short", "long")
    assert [d.opposite for d in Direction][:2] == [Direction.L, Direction.DL]
