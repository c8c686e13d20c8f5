"""The guided threshold search: single pulses through the guard and the link, profile update."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gateway.links.base import open_link
from gateway.profile import StimProfile
from gateway.tools.threshold import search_threshold, write_threshold
from safety.command import ChannelRequest, StimRequest
from safety.errors import ConfigError
from safety.guard import GuardState, Verdict, check_pulse
from safety.limits import StimLimits
from tests.gateway.helpers import EXAMPLES, ROOT


def test_check_pulse_rules() -> None:
    lim = StimLimits()
    st = GuardState()
    out = []
    for k in range(1, 8):  # asking 30 mA at once: the set-point climbs 1 mA per pulse
        d = check_pulse(StimRequest(k * 100_000_000, 40.0, (ChannelRequest(1, 30.0, 300.0),)),
                        st, lim, k * 100_000_000)
        st = d.state
        out.append(d.command.amplitude(1))
    assert out == pytest.approx([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    two = StimRequest(0, 40.0, (ChannelRequest(1, 5.0, 300.0), ChannelRequest(2, 5.0, 300.0)))
    assert check_pulse(two, st, lim, 10**9).verdict is Verdict.REJECT


def test_search_steps_up_to_the_first_yes() -> None:
    sent: list[Any] = []
    answers = iter("nnny")
    found = search_threshold(sent.append, lambda a: next(answers), StimLimits(), 2, 300.0,
                             5.0, 1.0, 60.0)
    assert found == 8.0 and [c.amplitude(2) for c in sent] == [5.0, 6.0, 7.0, 8.0]
    assert all(c.channels[0].pulse_width_us == 300.0 for c in sent)
    none = search_threshold(sent.append, lambda a: "n", StimLimits(), 2, 300.0, 5.0, 1.0, 9.0)
    assert none is None and sent[-1].amplitude(2) == 9.0  # stops at the profile's maximum
    with pytest.raises(ConfigError, match="per step"):
        search_threshold(sent.append, lambda a: "n", StimLimits(), 2, 300.0, 5.0, 3.0, 9.0)


def test_write_threshold_keeps_the_file_and_validates(tmp_path: Path) -> None:
    p = tmp_path / "profile.toml"
    shutil.copy(EXAMPLES / "profile.toml", p)
    prof = write_threshold(p, 3, 17.0, StimLimits())
    assert prof.channels[3].threshold_mA == 17.0 and prof.channels[2].threshold_mA == 20.0
    assert "# A patient's stimulation profile" in p.read_text()  # comments kept
    with pytest.raises(ConfigError, match="threshold"):
        write_threshold(p, 3, 70.0, StimLimits())  # above max_mA: refused, file unchanged
    assert StimProfile.from_toml(p, StimLimits()).channels[3].threshold_mA == 17.0


def test_pulses_reach_the_device(tmp_path: Path) -> None:
    events: list[dict[str, Any]] = []
    lim = StimLimits()
    with open_link("sciencemode2+emulator://", lim, on_event=events.append) as link:
        answers = iter("nny")
        found = search_threshold(link.single_pulse, lambda a: next(answers), lim, 4, 250.0,
                                 3.0, 1.0, 60.0)
    pulses = [e["pulse"] for e in events if "pulse" in e]
    assert found == 5.0
    assert pulses == [{"ch": 4, "pulse_width_us": 250, "amplitude_mA": a} for a in (3, 4, 5)]


def test_threshold_cli(tmp_path: Path) -> None:
    p = tmp_path / "profile.toml"
    shutil.copy(EXAMPLES / "profile.toml", p)
    out = subprocess.run([sys.executable, "-m", "gateway", "threshold", "--profile", str(p),
                          "--channel", "1", "--link", "sciencemode2+emulator://",
                          "--start-mA", "10"], cwd=ROOT, input="n\nn\ny\n", text=True,
                         capture_output=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "threshold 12 mA" in out.stdout
    assert StimProfile.from_toml(p, StimLimits()).channels[1].threshold_mA == 12.0
    journal = p.with_suffix(".threshold.jsonl").read_text()
    assert journal.count("threshold_pulse") == 3 and "threshold_set" in journal
