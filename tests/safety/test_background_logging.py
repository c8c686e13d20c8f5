"""Long-running commands write their log lines from a background thread (issue 16, item 11)."""

from __future__ import annotations

import io
import logging
import threading

from safety.cli import _write_in_background


def test_lines_are_written_by_another_thread_and_all_of_them_before_stop() -> None:
    root = logging.Logger("background-test")
    out = io.StringIO()
    plain = logging.StreamHandler(out)
    root.addHandler(plain)
    writers: list[str] = []

    class Where(logging.Filter):
        def filter(self, record: logging.LogRecord) -> bool:
            writers.append(threading.current_thread().name)
            return True

    plain.addFilter(Where())
    stop = _write_in_background(root)
    assert plain not in root.handlers
    for k in range(200):
        root.warning("line %d", k)
    stop()
    assert out.getvalue().splitlines() == [f"line {k}" for k in range(200)]
    assert threading.current_thread().name not in writers
    assert root.handlers == [plain]  # put back
    stop()  # idempotent


def test_a_host_that_configured_logging_itself_is_left_alone() -> None:
    root = logging.Logger("hosted-test")

    class Host(logging.StreamHandler):
        pass

    host = Host(io.StringIO())
    root.addHandler(host)
    _write_in_background(root)()
    assert root.handlers == [host]
