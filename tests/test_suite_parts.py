"""The two parts of ``./run test``: the serial list names modules that exist and are marked."""

from __future__ import annotations

import pytest

from tests.conftest import PROJECT_ROOT, SERIAL_MODULES


def test_every_serial_module_exists() -> None:
    missing = sorted(m for m in SERIAL_MODULES if not (PROJECT_ROOT / m).is_file())
    assert not missing, f"SERIAL_MODULES names missing files (renamed?): {missing}"


def test_the_collected_tests_are_marked_by_their_module(request: pytest.FixtureRequest) -> None:
    items = request.session.items
    assert items
    for item in items:
        listed = item.path.relative_to(PROJECT_ROOT).as_posix() in SERIAL_MODULES
        assert (item.get_closest_marker("serial") is not None) == listed, item.nodeid
