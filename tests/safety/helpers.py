from __future__ import annotations

from safety.command import ChannelRequest, StimRequest
from safety.guard import Decision, GuardState, check
from safety.limits import StimLimits

PERIOD_NS = 25_000_000  # 40 Hz


def req(t_ns: int, *chans: tuple[int, float, float], freq: float = 40.0) -> StimRequest:
    return StimRequest(t_ns, freq, tuple(ChannelRequest(c, a, p) for c, a, p in chans))


def run_steps(n: int, chans: tuple[tuple[int, float, float], ...], *, limits: StimLimits,
              state: GuardState | None = None, t0_ns: int = 0, cadence: float | None = 5.0,
              running: bool = True) -> tuple[list[Decision], GuardState, int]:
    st = state or GuardState()
    out = []
    t = t0_ns
    for k in range(n):
        t = t0_ns + k * PERIOD_NS
        d = check(req(t, *chans), st, limits, t, running=running, cadence_rad_s=cadence)
        st = d.state
        out.append(d)
    return out, st, t
