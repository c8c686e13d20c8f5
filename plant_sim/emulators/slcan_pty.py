r"""An emulated slcan (Lawicel ASCII) CAN adapter on a pty, bridged to a python-can virtual bus.

It lets a CANopen device emulated in one process be reached from another process through
python-can's ``slcan`` interface (SocketCAN/vcan is not available on these machines). Adapter
commands (``S``/``s`` bitrate, ``O``/``L`` open, ``C`` close, ``V`` version, ``N`` serial,
``F`` status) are acknowledged with ``\\r``; ``t``/``T`` lines become frames on the bus, and
frames on the bus become ``t``/``T`` lines.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import tty

import can

__all__ = ["SlcanPtyAdapter"]

_REPLIES = {b"V": b"V1013\r", b"N": b"NFG01\r", b"F": b"F00\r"}


class SlcanPtyAdapter:
    """The adapter's device side; ``port`` is the tty the host's slcan bus opens."""

    def __init__(self, channel: str) -> None:
        self._bus = can.Bus(interface="virtual", channel=channel)
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._threads = [threading.Thread(target=self._from_host, name="slcan-rx", daemon=True),
                         threading.Thread(target=self._to_host, name="slcan-tx", daemon=True)]
        for t in self._threads:
            t.start()

    def _write(self, data: bytes) -> None:
        with self._lock, contextlib.suppress(OSError):
            os.write(self._master, data)

    def _from_host(self) -> None:
        buf = b""
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
                chunk = os.read(self._master, 4096) if ready else b""
            except OSError:
                self._stop.wait(0.05)
                continue
            buf += chunk
            while b"\r" in buf:
                line, buf = buf.split(b"\r", 1)
                self._line(line)

    def _line(self, line: bytes) -> None:
        if not line:
            return
        kind = line[:1]
        if kind in (b"t", b"T"):
            n = 3 if kind == b"t" else 8
            try:
                arb = int(line[1:1 + n], 16)
                dlc = int(line[1 + n:2 + n])
                data = bytes.fromhex(line[2 + n:2 + n + 2 * dlc].decode())
            except ValueError:
                self._write(b"\a")
                return
            self._bus.send(can.Message(arbitration_id=arb, data=data,
                                       is_extended_id=kind == b"T"))
            return
        self._write(_REPLIES.get(kind, b"\r"))

    def _to_host(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=0.05)
            if msg is None:
                continue
            ident = (f"T{msg.arbitration_id:08X}" if msg.is_extended_id
                     else f"t{msg.arbitration_id:03X}")
            self._write(f"{ident}{msg.dlc}{bytes(msg.data).hex().upper()}\r".encode())

    def close(self) -> None:
        """Stop the bridge, shut the bus down and close the pty (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._bus.shutdown()
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> SlcanPtyAdapter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
