"""The paced ring delivery of the gateway's intake, over a real zenoh session."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from gateway.node import zenoh_config
from gateway.service.delivery import PacedSubscriber
from tests.waiting import wait_until


@pytest.fixture
def z() -> Iterator[zenoh.Session]:
    with zenoh.open(zenoh_config(mode="peer")) as session:
        yield session


def test_accepted_samples_are_all_delivered_in_order(z: zenoh.Session) -> None:
    got: list[tuple[str, bytes]] = []
    sub = PacedSubscriber(z, "t/a/**", lambda k, p: got.append((k, p)) is None)
    try:
        pub = z.declare_publisher("t/a/x")
        for i in range(100):
            pub.put(str(i).encode())
            time.sleep(0.0005)
        assert wait_until(lambda: len(got) == 100, 10)
    finally:
        sub.undeclare()
    assert [int(p) for _, p in got] == list(range(100))
    assert {k for k, _ in got} == {"t/a/x"}


def test_a_refused_flood_reaches_the_handler_at_a_bounded_rate(z: zenoh.Session) -> None:
    calls = []
    sub = PacedSubscriber(z, "t/b", lambda k, p: calls.append(p) is None and False,
                          capacity=64, refused_pause_s=0.005)
    pub = z.declare_publisher("t/b")
    t0 = time.monotonic()
    sent = 0
    while time.monotonic() - t0 < 1.0:
        for _ in range(100):
            pub.put(b"x")
        sent += 100
    sub.undeclare()
    elapsed = time.monotonic() - t0
    assert sent > 5_000
    # one call per pause, plus what the ring held when the flood ended
    assert len(calls) <= elapsed / 0.005 + 64 + 10
    assert sub.refused == len(calls)


def test_skipped_keys_are_not_handled(z: zenoh.Session) -> None:
    got: list[str] = []
    sub = PacedSubscriber(z, "t/c/*", lambda k, p: got.append(k) is None,
                          skip=frozenset({"t/c/own"}))
    try:
        z.put("t/c/own", b"1")
        z.put("t/c/other", b"2")
        assert wait_until(lambda: got == ["t/c/other"], 10)
        time.sleep(0.05)
    finally:
        sub.undeclare()
    assert got == ["t/c/other"]


def test_a_handler_that_raises_is_logged_and_delivery_goes_on(
        z: zenoh.Session, caplog: pytest.LogCaptureFixture) -> None:
    got: list[bytes] = []

    def handle(key: str, payload: bytes) -> bool:
        if payload == b"bad":
            raise ValueError("boom")
        got.append(payload)
        return True

    sub = PacedSubscriber(z, "t/d", handle)
    try:
        z.put("t/d", b"bad")
        z.put("t/d", b"good")
        assert wait_until(lambda: got == [b"good"], 10)
    finally:
        sub.undeclare()
    assert "intake failed on t/d" in caplog.text


def test_undeclare_ends_the_thread(z: zenoh.Session) -> None:
    before = {t.name for t in threading.enumerate()}
    sub = PacedSubscriber(z, "t/e", lambda k, p: True)
    assert "intake t/e" in {t.name for t in threading.enumerate()} - before
    sub.undeclare()
    assert "intake t/e" not in {t.name for t in threading.enumerate()}
