"""Waiting on a condition with a timeout (tests never sleep a fixed time to synchronise)."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(pred: Callable[[], bool], timeout: float = 2.0) -> bool:
    """Poll ``pred`` every 10 ms until it is true or ``timeout`` [s] passed; return it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return bool(pred())
