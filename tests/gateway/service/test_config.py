"""The gateway configuration: the example, --set overrides, sessions, and clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.service.config import apply_overrides, build_config, load_config
from safety.errors import ConfigError
from tests.gateway.helpers import EXAMPLES, session_config

EXAMPLE = EXAMPLES / "gateway.toml"


def test_example_loads_with_contract_defaults() -> None:
    cfg = load_config(EXAMPLE)
    s = cfg.sessions[0]
    assert (cfg.mode, cfg.listen) == ("router", ("tcp/127.0.0.1:7447",))
    assert (s.session, s.link, s.start_policy) == ("demo", "sciencemode2+emulator://",
                                                   "switch+confirm")
    assert s.profile.frequency_hz == 40 and len(s.profile.channels) == 8
    assert s.action("U", "long") == "confirm" and s.action("R", "short") == "cadence_up"
    assert s.action("R", None) is None


def test_set_overrides_by_key_path(tmp_path: Path) -> None:
    cfg = load_config(EXAMPLE, ["session=other", "menu.UR:long=confirm", "start_policy=switch",
                                "listen=[\"tcp/127.0.0.1:7500\"]", "confirm_window_s=2.5",
                                "required_nodes=[\"bci\", \"eog\"]",
                                f"journal_dir={tmp_path}/j", "link=sciencemode2:///dev/pts/5"])
    s = cfg.sessions[0]
    assert s.session == "other" and s.menu["UR:long"] == "confirm"
    assert s.start_policy == "switch" and s.confirm_window_s == 2.5
    assert s.required_nodes == ("bci", "eog") and s.link == "sciencemode2:///dev/pts/5"
    assert cfg.listen == ("tcp/127.0.0.1:7500",) and cfg.journal_dir == tmp_path / "j"


def test_value_is_toml_when_it_parses_else_a_string() -> None:
    doc: dict[str, object] = {}
    apply_overrides(doc, ["a=3", "b=true", "c=hello world", "d.e=[1, 2]", "f=\"7\"", "g=x=y"])
    assert doc == {"a": 3, "b": True, "c": "hello world", "d": {"e": [1, 2]}, "f": "7",
                   "g": "x=y"}
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        apply_overrides(doc, ["novalue"])


def test_relative_paths(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "p.toml").write_text((EXAMPLES / "profile.toml").read_text())
    monkeypatch.chdir(tmp_path)
    cfg = load_config(EXAMPLE, ["profile=p.toml"])  # --set: relative to the working directory
    assert cfg.sessions[0].profile.channels[1].max_mA == 60


def test_more_sessions_inherit_the_top_level() -> None:
    cfg = load_config(EXAMPLE, ["sessions.room2.start_policy=double_switch"])
    a, b = cfg.sessions
    assert (b.session, b.start_policy, b.link) == ("room2", "double_switch", a.link)
    assert b.menu == a.menu
    with pytest.raises(ConfigError, match="share one stimulator"):
        load_config(EXAMPLE, ["link=sciencemode2:///dev/ttyUSB0",
                              "sessions.b.link=sciencemode2:///dev/ttyUSB0"])
    with pytest.raises(ConfigError, match="repeat"):
        load_config(EXAMPLE, ["sessions.demo.intensity=0.2"])


@pytest.mark.parametrize(("override", "match"), [
    ("colour=blue", "unknown key"),
    ("start_policy=maybe", "start_policy"),
    ("menu.UP=confirm", "menu key"),
    ("menu.U=dance", "menu action"),
    ("menu={}", "needs a confirm"),
    ("session=a/b", "session id"),
    ("link=ttyUSB0", "URL"),
    ("controller=lqr", "controller"),
    ("cadence_target_rpm=90", "outside"),
    ("intensity=1.5", "outside"),
    ("required_nodes=[\"b c\"]", "node name"),
    ("allowed_nodes.stim=[\"gateway\"]", "allowed_nodes key"),
    ("mode=client", "connect"),
    ("security.tls_root_ca=/nonexistent", "not found"),
    ("profile=/nonexistent.toml", "not found"),
])
def test_errors_are_clear(override: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_config(EXAMPLE, [override])


def test_missing_file_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("session = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(tmp_path / "bad.toml")


def test_profile_above_the_limits_is_refused(tmp_path: Path) -> None:
    text = (EXAMPLES / "profile.toml").read_text()
    (tmp_path / "hot.toml").write_text(text.replace("max_mA = 60", "max_mA = 120", 1))
    with pytest.raises(ConfigError, match="channel cap"):
        session_config(profile=str(tmp_path / "hot.toml"))
    (tmp_path / "charge.toml").write_text(text.replace("pulse_width_us = 300",
                                                       "pulse_width_us = 500", 1)
                                          .replace("max_mA = 60", "max_mA = 95", 1))
    with pytest.raises(ConfigError, match="uC"):
        session_config(profile=str(tmp_path / "charge.toml"))
    (tmp_path / "fast.toml").write_text(text.replace("frequency_hz = 40", "frequency_hz = 80"))
    with pytest.raises(ConfigError, match="frequency"):
        session_config(profile=str(tmp_path / "fast.toml"))


def test_build_config_needs_session_link_profile() -> None:
    with pytest.raises(ConfigError, match="missing key 'link'"):
        build_config({"session": "x"})
