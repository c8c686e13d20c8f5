"""``python -m gateway threshold``: the guided motor-threshold search of a profile channel.

Single pulses on one channel, stepping up (``--step-mA``, default 1 mA) from ``--start-mA``;
after each the therapist answers whether a contraction was visible (``y``), not (``n``, Enter)
or stops (``q``). Every pulse is built by the safety guard (:func:`safety.guard.check_pulse`:
caps, charge, pulse width, and a set-point slew of at most ``slew_up_mA_per_s x
ramp_credit_max_s`` = 1 mA per pulse; a larger step is refused before the search starts) and
sent with ScienceMode2's SinglePulse through the link; the search stops at the channel's
``max_mA`` of the profile. On ``y`` the found threshold is written into the
profile (only that line of that channel's table, comments kept) and the profile is validated
again against the limits. Every pulse and answer is journaled.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from gateway.links.base import open_link
from gateway.profile import StimProfile
from safety.cli import CHANNEL, NON_NEGATIVE, POSITIVE
from safety.command import ChannelRequest, StimRequest
from safety.errors import ConfigError, ProtocolError
from safety.guard import GuardState, check_pulse
from safety.journal import Journal
from safety.limits import StimLimits

__all__ = ["add_parser", "search_threshold", "write_threshold"]


def search_threshold(send: Callable[[Any], None], ask: Callable[[float], str],
                     limits: StimLimits, ch: int, pulse_width_us: float, start_mA: float,
                     step_mA: float, max_mA: float, *, journal: Journal | None = None,
                     frequency_hz: float = 40.0) -> float | None:
    """Step single pulses up; return the amplitude [mA] of the first visible contraction.

    ``send(command)`` delivers a guard-built command as one pulse; ``ask(amplitude)`` returns
    ``"y"``, ``"n"`` or ``"q"``. Returns None when stopped or ``max_mA`` is reached.

    Parameters
    ----------
    send : callable
        Delivers one guard-built command as a single pulse.
    ask : callable
        ``ask(amplitude_mA)`` -> ``"y"`` (contraction seen), ``"n"`` or ``"q"`` (stop).
    limits : StimLimits
        The limits the guard checks every pulse against.
    ch : int
        The channel (1-8).
    pulse_width_us : float
        Pulse width [us].
    start_mA : float
        First amplitude [mA].
    step_mA : float
        Step between pulses [mA] (within the guard's slew).
    max_mA : float
        Highest amplitude tried [mA].
    journal : Journal or None
        Where every pulse is journaled.
    frequency_hz : float
        Stimulation rate of the commands the guard builds [Hz].

    Returns
    -------
    float or None
        The amplitude of the first visible contraction [mA], or None.
    """
    per_step = limits.slew_up_mA_per_s * limits.ramp_credit_max_s
    if step_mA > per_step + 1e-9:
        raise ConfigError(f"step {step_mA} mA exceeds the guard's {per_step:g} mA per step")
    state = GuardState()
    t_ns = 0
    a = 0.0
    step_ns = round(limits.ramp_credit_max_s * 1e9)
    for _ in range(1000):  # bring the set-points to the start (decided by the guard, not sent)
        a = min(a + per_step, start_mA)
        t_ns += step_ns
        d = check_pulse(StimRequest(t_ns, frequency_hz, (ChannelRequest(ch, a, pulse_width_us),)),
                        state, limits, t_ns)
        state = d.state
        outs = [o for o in d.command.channels if o.ch == ch]
        if a >= start_mA and outs and abs(outs[0].pulse_width_us - pulse_width_us) < 1e-6:
            break
    amplitude = start_mA
    while amplitude <= max_mA + 1e-9:
        t_ns += step_ns
        decision = check_pulse(StimRequest(t_ns, frequency_hz,
                                           (ChannelRequest(ch, amplitude, pulse_width_us),)),
                               state, limits, t_ns)
        state = decision.state
        outs = [o for o in decision.command.channels if o.ch == ch]
        if not outs or abs(outs[0].amplitude_mA - amplitude) > 1e-6 or \
                abs(outs[0].pulse_width_us - pulse_width_us) > 1e-6:
            raise ProtocolError(f"the guard refused {amplitude} mA on channel {ch} "
                                f"({[f.reason for f in decision.findings]})")
        send(decision.command)
        answer = ask(amplitude).strip().lower()[:1] or "n"
        if journal is not None:
            journal.record("threshold_pulse", ch=ch, amplitude_mA=amplitude,
                           pulse_width_us=pulse_width_us, answer=answer)
        if answer == "y":
            return amplitude
        if answer == "q":
            return None
        amplitude = round(amplitude + step_mA, 6)
    return None


def write_threshold(profile_path: Path, ch: int, threshold_mA: float,
                    limits: StimLimits) -> StimProfile:
    """Set ``threshold_mA`` of ``[channels.<ch>]`` in the file and validate the result.

    Parameters
    ----------
    profile_path : Path
        The patient's profile TOML.
    ch : int
        The channel.
    threshold_mA : float
        The threshold found [mA].
    limits : StimLimits
        The limits the profile is checked against.

    Returns
    -------
    StimProfile
        The profile as written.
    """
    text = profile_path.read_text(encoding="utf-8")
    block = re.compile(rf"(^\[channels\.{ch}\]\s*$)(.*?)(?=^\[|\Z)", re.M | re.S)
    m = block.search(text)
    if m is None:
        raise ConfigError(f"{profile_path}: no [channels.{ch}] table")
    body, n = re.subn(r"^(threshold_mA\s*=\s*)[^\n#]*", rf"\g<1>{threshold_mA:g} ", m.group(2),
                      count=1, flags=re.M)
    if n != 1:
        raise ConfigError(f"{profile_path}: [channels.{ch}] has no threshold_mA line")
    new = text[:m.start(2)] + body + text[m.end(2):]
    tmp = profile_path.with_suffix(".toml.new")
    tmp.write_text(new, encoding="utf-8")
    try:
        profile = StimProfile.from_toml(tmp, limits)  # a threshold at or above max is refused
    except ConfigError:
        tmp.unlink()
        raise
    tmp.replace(profile_path)
    return profile


def add_parser(sub: Any) -> None:
    """Register ``threshold``."""
    p = sub.add_parser("threshold", help="guided motor-threshold search of one channel")
    p.add_argument("--profile", required=True, help="the patient's profile TOML (updated)")
    p.add_argument("--channel", type=CHANNEL, required=True,
                   help="stimulation channel to search (1-8)")
    p.add_argument("--link", required=True, help="stimulator URL (ScienceMode2)")
    p.add_argument("--limits", help="limits TOML (default: the built-in table)")
    p.add_argument("--start-mA", type=NON_NEGATIVE, default=5.0, help="first amplitude tried [mA]")
    p.add_argument("--step-mA", type=POSITIVE, default=1.0, help="amplitude step [mA]")
    p.add_argument("--journal", help="journal file (default: beside the profile)")
    p.set_defaults(func=_main)


def _ask(stream_in: TextIO, stream_out: TextIO) -> Callable[[float], str]:
    def ask(amplitude: float) -> str:
        stream_out.write(f"{amplitude:g} mA: contraction visible? [y/N/q] ")
        stream_out.flush()
        line = stream_in.readline()
        return line if line else "q"
    return ask


def _main(args: argparse.Namespace) -> int:
    limits = StimLimits.from_toml(args.limits) if args.limits else StimLimits()
    path = Path(args.profile)
    profile = StimProfile.from_toml(path, limits)
    if args.channel not in profile.channels:
        raise ConfigError(f"{path}: no channel {args.channel} (has {sorted(profile.channels)})")
    c = profile.channels[args.channel]
    jpath = Path(args.journal) if args.journal else path.with_suffix(".threshold.jsonl")
    with Journal(jpath) as journal, open_link(args.link, limits) as link:
        single = getattr(link, "single_pulse", None)
        if single is None:
            raise ConfigError(f"{link.name} cannot send single pulses (use ScienceMode2)")
        found = search_threshold(single, _ask(sys.stdin, sys.stderr), limits, args.channel,
                                 c.pulse_width_us, args.start_mA, args.step_mA, c.max_mA,
                                 journal=journal, frequency_hz=profile.frequency_hz)
        if found is None:
            print(f"channel {args.channel} ({c.muscle}): no threshold found up to "
                  f"{c.max_mA:g} mA; profile unchanged")
            return 1
        write_threshold(path, args.channel, found, limits)
        journal.record("threshold_set", ch=args.channel, threshold_mA=found, profile=str(path))
    print(f"channel {args.channel} ({c.muscle}): threshold {found:g} mA written to {path}")
    return 0
