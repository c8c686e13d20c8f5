"""CANopen stimulator emulator: a canopen LocalNode with the fesgate profile (docs/can-profile.md).

Set-points arrive in RPDO1 (amplitudes, mA) and RPDO2/3 (pulse widths, us), decoded with the
profile's DBC; they take effect at the next SYNC, and only in NMT OPERATIONAL. The node keeps
its own limits (0x2010 current limit per channel, 0x2011 pulse width): a set-point above a
limit turns that channel off and sends EMCY 0x2310. It produces a heartbeat (0x1017) and
consumes the master's (0x1016): a master heartbeat older than the consumer time, or any NMT
state but OPERATIONAL, means zero output (EMCY 0x8130 on heartbeat loss). Faults injected with
:meth:`inject`: ``emergency_switch`` (EMCY 0x5000, latched), ``heartbeat_stop`` (the node
stops its own heartbeat, as a hung device would).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, cast

import canopen
import cantools

from gateway.links.canopen_profile import object_dictionary, signal_database
from plant_sim.emulators.rehastim2 import ChannelOutput

__all__ = ["CanopenStimEmulator"]

EMCY_HEARTBEAT, EMCY_CURRENT, EMCY_DEVICE = 0x8130, 0x2310, 0x5000


class CanopenStimEmulator:
    """The emulated CANopen stimulator on a python-can bus (``interface``, ``channel``)."""

    def __init__(self, *, interface: str = "virtual", channel: str = "fesgate", node_id: int = 16,
                 on_event: Callable[[dict[str, Any]], None] | None = None,
                 **bus_kwargs: Any) -> None:
        self.node_id = node_id
        self._on_event = on_event
        self._t0 = time.monotonic()
        self._lock = threading.RLock()
        self._db: Any = signal_database()
        self.network = canopen.Network()
        self.network.connect(interface=interface, channel=channel, **bus_kwargs)
        self.node = canopen.LocalNode(node_id, object_dictionary(node_id))
        self.network.add_node(self.node)
        self._sdo: Any = cast(Any, self.node.sdo)  # canopen's SDO union: indexed by profile
        self._pending: dict[int, dict[str, float]] = {}
        self._output: tuple[ChannelOutput, ...] = ()
        self._latched: str | None = None
        self._master_hb: float | None = None
        consumer = int(self._sdo[0x1016][1].raw)
        self._master_id = (consumer >> 16) & 0x7F
        self._hb_timeout_s = (consumer & 0xFFFF) / 1000.0
        for base in (0x200, 0x300, 0x400):
            self.network.subscribe(base + node_id, self._on_rpdo)
        self.network.subscribe(0x080, self._on_sync)
        self.network.subscribe(0x700 + self._master_id, self._on_master_heartbeat)
        self.node.nmt.state = "PRE-OPERATIONAL"
        self.node.nmt.start_heartbeat(int(self._sdo[0x1017].raw))
        self._stop = threading.Event()
        self._watch = threading.Thread(target=self._watch_loop, name="canopen-emulator",
                                       daemon=True)
        self._watch.start()

    def _event(self, **fields: Any) -> None:
        if self._on_event is not None:
            self._on_event({"t_s": round(time.monotonic() - self._t0, 6), **fields})

    def output(self) -> tuple[ChannelOutput, ...]:
        """Return the channels that stimulate now."""
        with self._lock:
            return self._output

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        msg = self._db.get_message_by_frame_id(can_id)
        try:
            decoded: Any = msg.decode(bytes(data))
        except (cantools.database.DecodeError, ValueError, KeyError) as err:
            with self._lock:  # fail safe: a corrupt set-point frame stops the output
                self._pending.pop(can_id - self.node_id, None)
                self._set(())
            self.node.emcy.send(0x8210, 0x10)  # PDO not processed: length error
            self._event(fault="malformed_pdo", detail=str(err))
            return
        with self._lock:
            self._pending[can_id - self.node_id] = dict(decoded)

    def _on_master_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self._master_hb = time.monotonic()

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            if not self._may_stimulate():
                self._stop_output()
                return
            amps = self._pending.get(0x200, {})
            pws = {**self._pending.get(0x300, {}), **self._pending.get(0x400, {})}
            outs = []
            for ch in range(1, 9):
                a = int(amps.get(f"Amplitude_ch{ch}", 0))
                pw = int(pws.get(f"PulseWidth_ch{ch}", 0))
                if a <= 0 or pw <= 0:
                    continue
                if a > int(self._sdo[0x2010][ch].raw) or pw > int(self._sdo[0x2011].raw):
                    self.node.emcy.send(EMCY_CURRENT, 0x01, bytes((ch,)))
                    self._event(fault="limit", ch=ch)
                    continue
                outs.append(ChannelOutput(ch, a, pw, 0))
            self._set(tuple(outs))

    def _may_stimulate(self) -> bool:
        fresh = self._master_hb is not None and \
            time.monotonic() - self._master_hb <= self._hb_timeout_s
        return self.node.nmt.state == "OPERATIONAL" and self._latched is None and fresh

    def _set(self, outs: tuple[ChannelOutput, ...]) -> None:
        if outs != self._output:
            self._output = outs
            self._event(output=[o.as_dict() for o in outs])

    def _stop_output(self) -> None:
        """Zero the output; report a lost master heartbeat (EMCY 0x8130) when that is why."""
        if not self._output:
            return
        if self._master_hb is None or time.monotonic() - self._master_hb > self._hb_timeout_s:
            self.node.emcy.send(EMCY_HEARTBEAT, 0x10)
            self._event(fault="heartbeat")
        self._set(())

    def _watch_loop(self) -> None:
        while not self._stop.wait(0.02):
            with self._lock:
                if not self._may_stimulate():
                    self._stop_output()

    def inject(self, fault: str) -> None:
        """Inject ``emergency_switch`` or ``heartbeat_stop``.

        Parameters
        ----------
        fault : str
            ``emergency_switch`` or ``heartbeat_stop``.
        """
        with self._lock:
            if fault == "emergency_switch":
                self._latched = fault
                self._set(())
                self.node.emcy.send(EMCY_DEVICE, 0x01)
                self._event(fault="emergency_switch")
            elif fault == "heartbeat_stop":
                self.node.nmt.stop_heartbeat()
                self._event(fault="heartbeat_stop")
            else:
                raise ValueError(f"unknown fault {fault!r}: emergency_switch, heartbeat_stop")

    def close(self) -> None:
        """Stop and disconnect (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._watch.join(timeout=2.0)
        self.node.nmt.stop_heartbeat()
        self.network.disconnect()

    def __enter__(self) -> CanopenStimEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
