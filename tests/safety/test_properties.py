"""Property tests: no sequence of requests, clock steps and faults breaks a limit.

The invariants are checked on what leaves through the supervisor's output sink, against an
independent model of the limits written here (not the guard's own state):

- every on-channel is within its cap, the pulse-width range and the charge per phase;
- its amplitude never exceeds a slew bound ``B`` that rises at most ``slew_up_mA_per_s`` per
  second of slew credit, drops to any lower valid request, and drops to 0 when not running;
- no continuous on-run reaches ``burst_max_s``; on-time over any duty window stays within
  ``duty_max``;
- outside ``running`` the output is zero; a stop, an estop or a fault gives zero output in
  the same call; after estop the output stays zero until reset (and reset leads to idle).
"""

from __future__ import annotations

import math

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from safety.clock import ManualClock
from safety.command import ChannelRequest, SafeStimCommand, StimRequest
from safety.limits import N_CHANNELS, StimLimits
from safety.phases import Event, Phase
from safety.supervisor import Supervisor

LIM = StimLimits()
EPS = 1e-9
STATS = {"steps": 0, "on_steps": 0}

amplitudes = st.one_of(st.floats(0, 200), st.sampled_from([0.0, 20.0, 60.0, 100.0, 130.0, 1e9]),
                       st.sampled_from([math.nan, math.inf, -1.0]))
pulse_widths = st.one_of(st.floats(0, 1000), st.sampled_from([300.0, 500.0, math.nan, -5.0]))
channel_requests = st.lists(st.builds(ChannelRequest, st.integers(0, 9), amplitudes,
                                      pulse_widths), max_size=4)
frequencies = st.one_of(st.just(40.0), st.floats(5, 60), st.just(math.nan))
dts_ns = st.one_of(st.just(25_000_000), st.integers(0, 60_000_000),
                   st.integers(0, 3_000_000_000))


class SupervisorMachine(RuleBasedStateMachine):
    """Drives a Supervisor through random timelines and checks every emitted command."""

    @initialize()
    def setup(self) -> None:
        self.clock = ManualClock(10**9)
        self.sent: list[tuple[int, SafeStimCommand]] = []
        self.sup = Supervisor(LIM, output=lambda c: self.sent.append(
            (self.clock.monotonic_ns(), c)), clock=self.clock, required_nodes=("bci",))
        self.bound = [0.0] * (N_CHANNELS + 1)
        self.last_step_ns: int | None = None
        self.run_start: dict[int, int] = {}
        self.on_log: list[tuple[int, frozenset[int]]] = []
        self.latched = False

    # --- inputs -----------------------------------------------------------------
    @rule(dt=dts_ns)
    def advance(self, dt: int) -> None:
        self.clock.advance_ns(dt)

    @rule(cadence=st.floats(-10, 10))
    def crank(self, cadence: float) -> None:
        self.sup.crank(self.clock.monotonic_ns(), cadence)

    @rule()
    def heartbeat(self) -> None:
        self.sup.heartbeat("bci", self.clock.monotonic_ns())

    @rule(event=st.sampled_from(list(Event)))
    def transition(self, event: Event) -> None:
        before = len(self.sent)
        tr = self.sup.request(event)
        if tr.changed or event in (Event.ESTOP, Event.LINK_ERROR, Event.DEVICE_ERROR,
                                   Event.NODE_GONE, Event.LOOP_OVERRUN):
            if tr.after is Phase.RUNNING:  # a start: the output is already zero, not re-sent
                assert not self.sent or self.sent[-1][1].is_zero, "a start from a live output"
            else:
                assert len(self.sent) > before and self.sent[-1][1].is_zero, \
                    "stop must win at once"
            self._stopped()
            self.on_log.append((self.clock.monotonic_ns(), frozenset()))
        if tr.after is Phase.ESTOP:
            self.latched = True
        if event is Event.RESET and tr.accepted:
            assert tr.after is Phase.IDLE
            self.latched = False

    @rule(chans=channel_requests, freq=frequencies, age_ns=st.integers(-10**8, 3 * 10**8))
    def step(self, chans: list[ChannelRequest], freq: float, age_ns: int) -> None:
        t = self.clock.monotonic_ns()
        phase_before = self.sup.phase
        self._credit(t)
        cmd = self.sup.step(StimRequest(t - age_ns, freq, tuple(chans)))
        if self.sup.phase is not Phase.RUNNING or phase_before is not Phase.RUNNING:
            self._stopped()
        self._lower_bounds(chans, freq, age_ns)
        self._check(t, cmd)

    @rule()
    def go_running(self) -> None:
        """Feed crank state and heartbeat, then arm and start (reach running often)."""
        t = self.clock.monotonic_ns()
        self.sup.crank(t, -5.0)
        self.sup.heartbeat("bci", t)
        for event in (Event.ARM, Event.START):
            self.transition(event)

    @precondition(lambda self: self.sup.phase is Phase.RUNNING)
    @rule(n=st.integers(1, 120), amp=st.floats(1, 150), cadence=st.floats(-6, 6))
    def run_for(self, n: int, amp: float, cadence: float) -> None:
        for _ in range(n):
            self.clock.advance_ns(25_000_000)
            t = self.clock.monotonic_ns()
            self.sup.crank(t, cadence)
            self.sup.heartbeat("bci", t)
            self.step([ChannelRequest(1, amp, 300.0), ChannelRequest(4, amp / 2, 250.0)],
                      40.0, 0)

    # --- the model ---------------------------------------------------------------
    def _credit(self, t: int) -> None:
        if self.last_step_ns is not None:
            credit = min(max(0.0, (t - self.last_step_ns) / 1e9), LIM.ramp_credit_max_s)
            self.bound = [b + LIM.slew_up_mA_per_s * credit for b in self.bound]
        self.last_step_ns = t

    def _stopped(self) -> None:
        self.bound = [0.0] * (N_CHANNELS + 1)
        self.last_step_ns = self.clock.monotonic_ns()

    def _lower_bounds(self, chans: list[ChannelRequest], freq: float, age_ns: int) -> None:
        valid = (math.isfinite(freq) and LIM.frequency_min_hz <= freq <= LIM.frequency_max_hz
                 and abs(age_ns) <= LIM.command_stale_s * 1e9
                 and len({c.ch for c in chans}) == len(chans)
                 and all(1 <= c.ch <= N_CHANNELS and math.isfinite(c.amplitude_mA)
                         and math.isfinite(c.pulse_width_us) and c.amplitude_mA >= 0
                         and c.pulse_width_us >= 0 for c in chans))
        if valid:
            for c in chans:
                if 0 < c.amplitude_mA < self.bound[c.ch]:
                    self.bound[c.ch] = c.amplitude_mA

    def _check(self, t: int, cmd: SafeStimCommand) -> None:
        STATS["steps"] += 1
        STATS["on_steps"] += bool(cmd.channels)
        on = frozenset(o.ch for o in cmd.channels)
        if self.sup.phase is not Phase.RUNNING or self.latched:
            assert cmd.is_zero, f"output in phase {self.sup.phase}"
        for o in cmd.channels:
            assert 0 < o.amplitude_mA <= LIM.channel_cap(o.ch) + EPS
            assert LIM.pulse_width_min_us <= o.pulse_width_us <= LIM.pulse_width_max_us
            assert o.amplitude_mA * o.pulse_width_us / 1000 <= LIM.charge_per_phase_max_uC + EPS
            assert LIM.frequency_min_hz <= cmd.frequency_hz <= LIM.frequency_max_hz
            assert o.amplitude_mA <= self.bound[o.ch] + EPS, "slew bound broken"
        prev_on = self.on_log[-1][1] if self.on_log else frozenset()
        for ch in on:
            start = self.run_start.get(ch) if ch in prev_on else t
            assert start is not None
            self.run_start[ch] = start
            assert (t - start) / 1e9 < LIM.burst_max_s, "burst too long"
        self.on_log.append((t, on))
        self._check_duty(t)

    def _check_duty(self, t: int) -> None:
        """On-time of each channel over the last window (each on-step lasts <= 25 ms)."""
        window = LIM.duty_window_s * 1e9
        while self.on_log and self.on_log[0][0] <= t - window - 10**8:
            self.on_log.pop(0)
        log = self.on_log
        for ch in log[-1][1]:
            on_time = 0
            for (t0, on0), (t1, _) in zip(log, [*log[1:], (t + 25_000_000, frozenset())],
                                          strict=True):
                if ch in on0:
                    on_time += max(0, min(t1, t0 + 25_000_000) - max(t0, t - window))
            assert on_time <= LIM.duty_max * window + 2 * 25_000_000, "duty cycle broken"

    @invariant()
    def zero_when_not_running(self) -> None:
        if self.sent and self.sup.phase is not Phase.RUNNING:
            assert self.sent[-1][1].is_zero


SupervisorMachine.TestCase.settings = settings(
    max_examples=100, stateful_step_count=30, deadline=None,
    suppress_health_check=[HealthCheck.too_slow])
TestSupervisorProperties = SupervisorMachine.TestCase


def test_the_machine_reaches_stimulation() -> None:
    """Guards the property test itself: it must exercise non-zero output, not only zeros.

    Derandomized: a random run with few steps can by chance never start stimulating (seen
    once in about 30 runs), which says nothing about the machine; the fixed run does.
    """
    from hypothesis.stateful import run_state_machine_as_test

    STATS.update(steps=0, on_steps=0)
    run_state_machine_as_test(SupervisorMachine, settings=settings(
        max_examples=100, stateful_step_count=30, deadline=None, derandomize=True,
        database=None, suppress_health_check=[HealthCheck.too_slow]))
    assert STATS["on_steps"] > 0.2 * STATS["steps"], STATS
