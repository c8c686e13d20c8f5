from __future__ import annotations

from pathlib import Path

import pytest

from safety.errors import ConfigError
from safety.limits import LIMIT_FIELDS, StimLimits, limits_markdown

ROOT = Path(__file__).resolve().parents[2]


def test_defaults_are_the_domain_figures() -> None:
    lim = StimLimits()
    assert lim.device_cap_mA == 130.0
    assert lim.channel_cap_mA == (100.0,) * 8
    assert (lim.pulse_width_min_us, lim.pulse_width_max_us) == (20.0, 500.0)
    assert (lim.frequency_min_hz, lim.frequency_max_hz) == (10.0, 50.0)
    assert lim.charge_per_phase_max_uC == 45.0
    assert lim.slew_up_mA_per_s == 10.0
    assert lim.burst_max_s == 3.0 and lim.forced_rest_s == 5.0
    assert lim.duty_max == 0.7 and lim.duty_window_s == 10.0
    assert lim.crank_stale_s == 0.2 and lim.heartbeat_timeout_s == 1.0


def test_docs_table_equals_the_enforced_limits() -> None:
    doc = (ROOT / "docs" / "limits.md").read_text()
    assert limits_markdown() in doc, "docs/limits.md is stale: run python -m safety limits"
    for spec in LIMIT_FIELDS:
        assert f"`{spec.name}`" in doc


def test_frozen() -> None:
    lim = StimLimits()
    with pytest.raises(AttributeError):
        lim.device_cap_mA = 200.0  # type: ignore[misc]


def test_toml(tmp_path: Path) -> None:
    f = tmp_path / "limits.toml"
    f.write_text("[limits]\nchannel_cap_mA = [60, 60, 40, 40, 100, 100, 100, 100]\n"
                 "slew_up_mA_per_s = 5\n")
    lim = StimLimits.from_toml(f)
    assert lim.channel_cap(3) == 40.0 and lim.slew_up_mA_per_s == 5.0
    g = tmp_path / "flat.toml"
    g.write_text("channel_cap_mA = 80\n")
    assert StimLimits.from_toml(g).channel_cap_mA == (80.0,) * 8


@pytest.mark.parametrize(("text", "match"), [
    ("channel_cap_mA = 140", "above device cap"),
    ("device_cap_mA = 150", "not in"),
    ("amplitude_max = 3", "unknown limit"),
    ("pulse_width_min_us = 600", "pulse_width_min_us"),
    ("duty_max = 1.5", "duty_max"),
    ("slew_up_mA_per_s = -1", "must not be negative"),
    ("slew_up_mA_per_s = nan", "finite"),
    ("burst_max_s = 'long'", "finite number"),
    ("channel_cap_mA = [10, 10]", "needs 8 values"),
    ("channel_cap_mA = '50'", "channel_cap_mA must be a finite number or a list of 8"),
    ("channel_cap_mA = [true, 50, 50, 50, 50, 50, 50, 50]", "a list of 8 of them, got \\[True"),
    ("gating_ramp_pulses = 2.7", "gating_ramp_pulses must be a whole number, got 2.7"),
    ("gating_ramp_pulses = true", "gating_ramp_pulses must be a whole number, got True"),
    ("keepalive_period_s = 1.0", "keepalive"),
    ("this is not toml", "not valid TOML"),
])
def test_invalid_files(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text + "\n")
    with pytest.raises(ConfigError, match=match):
        StimLimits.from_toml(f)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        StimLimits.from_toml(tmp_path / "none.toml")
