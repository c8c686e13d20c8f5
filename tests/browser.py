"""Headless Chromium driven over the DevTools protocol on a pipe (no websocket, no driver).

Debian's ``chromium`` with ``--remote-debugging-pipe``: commands are JSON objects separated by
NUL on file descriptor 3, answers and events come back on 4. Enough to open a page and evaluate
JavaScript in it, which is what the page tests need.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from typing import Any

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu",
                  "--disable-background-networking"]


def chromium_path() -> str | None:
    """Return the chromium executable, if installed."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


class Browser:
    """One headless Chromium with one page at ``url``."""

    def __init__(self, url: str, timeout_s: float = 30.0) -> None:
        exe = chromium_path()
        if exe is None:
            raise FileNotFoundError("chromium is not installed (apt-get install chromium)")
        cmd_r, cmd_w = os.pipe()
        out_r, out_w = os.pipe()
        os.set_inheritable(cmd_r, True)
        os.set_inheritable(out_w, True)
        self._profile = tempfile.TemporaryDirectory()
        # chromium reads fd 3 and writes fd 4: map our pipe ends there in the child
        self.proc = subprocess.Popen(
            [exe, *CHROMIUM_FLAGS, "--remote-debugging-pipe",
             f"--user-data-dir={self._profile.name}", url],
            pass_fds=(3, 4), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            preexec_fn=lambda: (os.dup2(cmd_r, 3), os.dup2(out_w, 4)))
        os.close(cmd_r)
        os.close(out_w)
        self._w = os.fdopen(cmd_w, "wb", buffering=0)
        self._r = os.fdopen(out_r, "rb", buffering=0)
        self._buf = b""
        self._id = 0
        self.timeout_s = timeout_s
        self.session = self._attach()
        self._wait_loaded(url)

    def _wait_loaded(self, url: str) -> None:
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            if (self.evaluate("location.href") == url
                    and self.evaluate("document.readyState") == "complete"):
                return
            time.sleep(0.05)
        raise TimeoutError(f"{url} did not load")

    def _send(self, method: str, params: dict[str, Any] | None = None,
              session: str | None = None) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        self._w.write(json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            while b"\0" not in self._buf:
                chunk = os.read(self._r.fileno(), 65536)
                if not chunk:
                    raise ConnectionError("chromium closed the pipe")
                self._buf += chunk
            raw, self._buf = self._buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                result: dict[str, Any] = reply.get("result", {})
                return result
        raise TimeoutError(method)

    def _attach(self) -> str:
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            pages = [t for t in self._send("Target.getTargets")["targetInfos"]
                     if t["type"] == "page"]
            if pages:
                sid = self._send("Target.attachToTarget",
                                 {"targetId": pages[0]["targetId"], "flatten": True})
                return str(sid["sessionId"])
            time.sleep(0.1)
        raise TimeoutError("no page target")

    def evaluate(self, expression: str) -> Any:
        """Evaluate JavaScript in the page and return its value."""
        r = self._send("Runtime.evaluate", {"expression": expression, "returnByValue": True},
                       self.session)
        return r.get("result", {}).get("value")

    def screenshot(self, path: str) -> None:
        """Save a PNG screenshot of the page."""
        import base64

        data = self._send("Page.captureScreenshot", {"format": "png"}, self.session)["data"]
        with open(path, "wb") as fh:
            fh.write(base64.b64decode(data))

    def close(self) -> None:
        """End the browser."""
        with contextlib.suppress(OSError, RuntimeError, TimeoutError, ConnectionError):
            self._send("Browser.close")
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self._w.close()
        self._r.close()
        self._profile.cleanup()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
