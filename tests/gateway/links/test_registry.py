"""The link registry: built-in backends, and backends other packages add by entry point."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from gateway.links.base import BACKENDS, backends, open_link
from safety.errors import LinkConfigError
from safety.limits import StimLimits

LIMITS = StimLimits()


def _distribution(root: Path, scheme: str, target: str) -> None:
    """Install a tiny distribution on ``root`` that registers ``scheme`` -> ``target``."""
    info = root / "fesgate_test_backend-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fesgate-test-backend\n"
                                   "Version: 0.1\n")
    (info / "entry_points.txt").write_text(f"[fesgate.links]\n{scheme} = {target}\n")
    (root / "fesgate_test_backend.py").write_text(textwrap.dedent('''
        from gateway.links.base import StimLink

        class Loopback(StimLink):
            """Records what it was sent (the registry's test backend)."""

            def __init__(self, limits, **kw):
                super().__init__(limits)
                self.sent, self.options = [], kw.get("options", {})

            @classmethod
            def from_url(cls, url, limits, options, **kw):
                return cls(limits, options=options)

            def _send(self, command):
                self.sent.append(command)

            def _close(self):
                pass
    '''))


def test_the_simulator_registers_its_emulated_link_by_entry_point() -> None:
    assert "sciencemode2+emulator" not in BACKENDS  # not a built-in of the product
    assert backends()["sciencemode2+emulator"] == ("plant_sim.emulators.links",
                                                   "EmulatedScienceMode2Link")


def test_a_backend_registered_by_another_package_is_opened_by_its_scheme(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _distribution(tmp_path, "loopback+test", "fesgate_test_backend:Loopback")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "loopback+test" in backends()
    with open_link("loopback+test://x?gain=2", LIMITS) as link:
        assert type(link).__name__ == "Loopback"
        assert link.options == {"gain": "2"}  # type: ignore[attr-defined]


def test_a_broken_registration_is_a_one_line_config_error(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _distribution(tmp_path, "broken+test", "fesgate_no_such_module:Nothing")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(LinkConfigError, match=r"broken\+test.*cannot be loaded"):
        open_link("broken+test://", LIMITS)


def test_an_unknown_scheme_names_every_known_one() -> None:
    with pytest.raises(LinkConfigError, match=r"sciencemode2\+emulator") as info:
        open_link("nonsense://x", LIMITS)
    assert "\n" not in str(info.value)
