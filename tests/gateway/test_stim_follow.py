"""Issue 23 item 2: the pulses a live detector must know, from the gateway's ``stim``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.messages import StimMsg
from gateway.stim_follow import IDLE_GUARD_S, MAX_HOLD_S, ChunkHold, StimFollower, step_pulses
from gateway.stim_template import CHANNEL_LIST_INTER_PULSE_S, Pulses
from gateway.streams import OFFSET_DRIFT, StreamOffset
from safety.errors import MessageError

F_HZ = 40.0
STEP_S = 0.025


def stim(t_s: float, train_t0_s: float | None, channels: list[tuple[int, float]],
         offset_s: float = 100.0) -> StimMsg:
    """A ``stim`` as the gateway puts it, its EEG stream ``offset_s`` ahead of session time."""
    chans = [{"ch": ch, "amplitude_mA": a, "pulse_width_us": 300.0} for ch, a in channels]
    on = train_t0_s is not None
    return StimMsg(t_s=t_s, frequency_hz=F_HZ, channels=chans if on else [],
                   train_t0_s=train_t0_s, inter_pulse_s=CHANNEL_LIST_INTER_PULSE_S if on else None,
                   t_stream_s={"eeg": t_s + offset_s},
                   train_t0_stream_s={"eeg": train_t0_s + offset_s} if on else None,
                   node="gateway", seq=1, epoch=1)


def schedule(n_steps: int, t0_s: float = 1.0) -> list[StimMsg]:
    """A train of ``n_steps`` steps whose channels change every few steps, then its zero."""
    sets = [[(1, 20.0), (3, 30.0)], [(3, 31.0)], [(2, 25.0), (3, 31.0), (8, 10.0)]]
    msgs = [stim(t0_s + k * STEP_S, t0_s, sets[(k // 3) % 3]) for k in range(n_steps)]
    return [*msgs, stim(t0_s + n_steps * STEP_S, None, [])]


def test_step_pulses_lie_on_the_train_grid_in_channel_order() -> None:
    p = step_pulses(1.0, F_HZ, 0.0015, [(3, 30.0, 300.0), (1, 20.0, 250.0)], 1.0, 1.1)
    assert p.t_s.size == 8  # 4 periods x 2 channels
    assert np.allclose(p.t_s[::2], 1.0 + np.arange(4) / F_HZ)
    assert np.allclose(p.t_s[1::2] - p.t_s[::2], 0.0015)
    assert list(p.ch[:2]) == [1, 3] and list(p.pulse_width_us[:2]) == [250.0, 300.0]
    # a span that starts between two periods begins at the next one
    assert step_pulses(1.0, F_HZ, 0.0015, [(1, 20.0, 300.0)], 1.01, 1.1).t_s[0] == \
        pytest.approx(1.025)


def test_the_follower_gives_every_pulse_of_a_train_once_in_stream_time() -> None:
    f = StimFollower("eeg")
    msgs = schedule(12)
    got = []
    for m in msgs:
        f.on_stim(m)
        assert f.known_until_s == pytest.approx((m.t_stream_s or {})["eeg"])
        got.append(f.take((m.t_stream_s or {})["eeg"] - 0.004))  # a chunk ends just before
    got.append(f.take(math.inf))
    allp = Pulses.concat(got)
    expected = sum(len(m.channels) for m in msgs[:-1])  # one period per 25 ms step at 40 Hz
    assert allp.t_s.size == expected
    assert allp.t_s[0] == pytest.approx(101.0) and allp.t_s[-1] < 101.0 + 12 * STEP_S
    assert np.all(np.diff(allp.t_s) > 0)
    assert not f.active and f.counters["late_pulses"] == 0


def test_pulses_that_come_after_their_samples_are_counted_not_given() -> None:
    f = StimFollower("eeg")
    msgs = schedule(4)
    f.on_stim(msgs[0])
    assert f.take(101.2).t_s.size == 0  # the detector went on past the pulses' time
    for m in msgs[1:]:
        f.on_stim(m)
    assert f.take(math.inf).t_s.size == 0 and f.counters["late_pulses"] > 0


def test_a_stream_the_gateway_has_not_seen_places_nothing() -> None:
    f = StimFollower("eog")
    for m in schedule(4):
        f.on_stim(m)
    assert f.known_until_s is None and f.counters["unplaced"] == 5
    assert f.take(math.inf).t_s.size == 0


def test_a_restarted_stream_forgets_the_old_trains() -> None:
    f = StimFollower("eeg")
    for m in schedule(4, t0_s=50.0):
        f.on_stim(m)
    for m in schedule(4, t0_s=1.0)[:2]:  # the stream started again: times far back
        f.on_stim(m)
    p = f.take(math.inf)
    assert p.t_s.size > 0 and p.t_s.max() < 102.0


def test_the_hold_releases_a_chunk_when_its_pulses_are_known() -> None:
    f = StimFollower("eeg")
    hold: ChunkHold[str] = ChunkHold()
    msgs = schedule(4)
    f.on_stim(msgs[0], arrival_s=0.0)  # train on from 101.0 (stream)
    hold.push("a", 101.02, arrival_s=0.0)
    assert hold.ready(0.01, f) == []  # its pulses are not all known: wait
    f.on_stim(msgs[1], arrival_s=0.01)  # known up to 101.025
    assert hold.ready(0.011, f) == [("a", 101.02)]
    hold.push("b", 101.06, arrival_s=0.02)
    assert hold.ready(0.02 + MAX_HOLD_S - 0.001, f) == []
    assert hold.ready(0.02 + MAX_HOLD_S, f) == [("b", 101.06)]  # never longer than this


def test_a_gateway_gone_silent_mid_train_holds_chunks_only_the_guard() -> None:
    f = StimFollower("eeg")
    hold: ChunkHold[str] = ChunkHold()
    f.on_stim(schedule(4)[0], arrival_s=0.0)  # on, then nothing more
    hold.push("a", 102.0, arrival_s=1.0)
    assert f.stimulating(0.4) and not f.stimulating(1.0)
    assert hold.ready(1.0 + IDLE_GUARD_S, f) == [("a", 102.0)]


def test_while_nothing_stimulates_a_chunk_waits_only_the_guard() -> None:
    f = StimFollower("eeg")
    hold: ChunkHold[str] = ChunkHold()
    hold.push("a", 5.0, arrival_s=1.0)
    assert hold.ready(1.0 + IDLE_GUARD_S - 0.001, f) == []
    assert hold.ready(1.0 + IDLE_GUARD_S, f) == [("a", 5.0)]


def test_the_stream_offset_is_the_least_delayed_chunks_bound() -> None:
    o = StreamOffset()
    assert o.stream_s(3.0) is None
    for k, delay in enumerate([0.004, 0.001, 0.009, 0.002]):
        o.observe(10.0 + k * 0.032, 1000.0 + k * 0.032 + delay)
    assert o.offset_s == pytest.approx(10.0 - 1000.0 - 0.001)
    o.observe(10.0 + 100 * 0.032, 1000.0 + 100 * 0.032 + 0.5)  # a stalled chunk changes little
    assert o.offset_s == pytest.approx(10.0 - 1000.0 - 0.001 - OFFSET_DRIFT * 99 * 0.032)
    o.observe(0.032, 1010.0)  # the stream started again at 0
    assert o.stream_s(1010.0) == pytest.approx(0.032)


@pytest.mark.parametrize(("field", "value"), [
    ("t_stream_s", {"ekg": 1.0}), ("t_stream_s", {"eeg": "1"}), ("t_stream_s", [1.0]),
    ("train_t0_stream_s", {"eeg": True}), ("train_t0_stream_s", {"eog": 1e300}),
])
def test_stim_refuses_stream_times_it_cannot_place(field: str, value: object) -> None:
    with pytest.raises(MessageError, match="stim"):
        StimMsg(t_s=1.0, frequency_hz=F_HZ, channels=[], node="gateway", seq=1, epoch=1,
                **{field: value}).validate()  # type: ignore[arg-type]


def test_a_long_silence_between_steps_makes_up_no_pulses() -> None:
    """A lost run of ``stim`` (or a forged far-future one) cannot make a flood of pulses."""
    f = StimFollower("eeg")
    f.on_stim(stim(1.0, 1.0, [(1, 20.0)]))
    f.on_stim(stim(5.0e6, 1.0, [(1, 20.0)]))  # 58 days later
    p = f.take(math.inf)
    assert 0 < p.t_s.size <= 0.5 * F_HZ + 1 and f.counters["gaps"] == 1


@pytest.mark.timeout(60)
def test_a_chunk_being_processed_holds_back_neither_chunks_nor_stim() -> None:
    """The detector runs on the feed's thread, not on zenoh's: zenoh delivers a link's
    messages in turn, and a chunk processed in its callback held back the ``stim`` behind it
    (on a loaded machine chunks then waited past MAX_HOLD_S for pulses already sent, and the
    artefacts of those pulses stayed in the signal)."""
    import threading

    import zenoh

    from gateway.node import zenoh_config
    from gateway.stim_follow import PulsedFeed
    from tests.gateway.helpers import free_port
    from tests.waiting import wait_until

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    release = threading.Event()
    done: list[str] = []

    def process(item: str, pulses: Pulses | None) -> None:
        assert pulses is not None
        if item == "a":
            release.wait(30.0)  # a detector busy with this chunk
        done.append(item)

    msgs = schedule(6)
    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as gw, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as det:
        feed: PulsedFeed[str] = PulsedFeed(det, "t/stim", "eeg", process, use_pulses=True)
        try:
            feed.follower.on_stim(msgs[0])
            feed.follower.on_stim(msgs[1])  # pulses known up to 101.025 (stream)
            pushes = [threading.Thread(target=feed.push, args=(name, end, 0.0))
                      for name, end in (("a", 101.02), ("b", 101.07))]
            for p in pushes:  # as zenoh's callback thread pushes them
                p.start()
                p.join(5.0)
            assert not any(p.is_alive() for p in pushes)  # neither waited for "a"
            pub = gw.declare_publisher("t/stim")
            assert wait_until(lambda: pub.matching_status.matching, timeout=10)
            for m in msgs[2:5]:
                pub.put(m.to_bytes())
            # every stim reaches the follower while "a" is still being processed
            assert wait_until(lambda: feed.follower.counters["stim"] == 5, timeout=10)
            assert done == []
            release.set()
            assert wait_until(lambda: done == ["a", "b"], timeout=10)  # in order
        finally:
            release.set()
            feed.close()
