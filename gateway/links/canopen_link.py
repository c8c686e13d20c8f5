"""CANopen stimulator link (the fesgate profile, docs/can-profile.md) over python-can.

- NMT: the node is OPERATIONAL only while stimulating, PRE-OPERATIONAL otherwise (zero output).
- Set-points: RPDO1 amplitudes (mA), RPDO2/3 pulse widths (us), encoded with the profile's DBC
  (cantools' range check is a further line of defence; values are rounded down before it).
  SYNC at the stimulation frequency applies them.
- Heartbeats: the link produces the master heartbeat only while its owner shows life (each
  ``send``/``touch``), so a hung gateway lets the node stop; it consumes the node's heartbeat
  and latches :class:`LinkClosed` when it stops. EMCY from the node latches
  :class:`DeviceFault`.
- URLs: ``canopen+virtual://CHANNEL?node=16`` (python-can virtual bus, one process),
  ``canopen+socketcan://can0?node=16``, ``canopen+slcan:///dev/ttyACM0?node=16``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any
from urllib.parse import ParseResult

import can
import canopen

from gateway.links.base import FaultKind, StimLink
from gateway.links.canopen_profile import object_dictionary, signal_database
from safety.command import SafeStimCommand
from safety.errors import DeviceFault, LinkClosed, LinkTimeout
from safety.limits import StimLimits

__all__ = ["CanopenLink"]

log = logging.getLogger(__name__)
MASTER_ID = 1
HEARTBEAT_S = 0.1
NODE_HEARTBEAT_TIMEOUT_S = 0.35


class CanopenLink(StimLink):
    """Master side of the fesgate CANopen stimulator profile."""

    def __init__(self, limits: StimLimits, *, interface: str, channel: str, node_id: int = 16,
                 ready_timeout_s: float = 2.0, **bus_kwargs: Any) -> None:
        super().__init__(limits)
        self.node_id = node_id
        self.channel = channel
        self._db: Any = signal_database()
        self.network = canopen.Network()
        try:
            self.network.connect(interface=interface, channel=channel, **bus_kwargs)
        except (can.CanError, OSError, ValueError) as err:
            raise LinkClosed(f"cannot open CAN {interface}:{channel}: {err}") from err
        self.node = self.network.add_node(node_id, object_dictionary(node_id))
        self._node_hb: float | None = None
        self.node.nmt.add_heartbeat_callback(self._on_node_heartbeat)
        self.node.emcy.add_callback(self._on_emcy)
        self._alive_until = 0.0
        self._operational = False
        self._sync_period: float | None = None
        self._stop = threading.Event()
        self._beat = threading.Thread(target=self._beat_loop, name=f"canopen:{channel}",
                                      daemon=True)
        self._beat.start()
        self.touch()
        deadline = time.monotonic() + ready_timeout_s
        while self._node_hb is None and time.monotonic() < deadline:
            time.sleep(0.01)
        if self._node_hb is None:
            self.close()
            raise LinkTimeout(f"CAN {channel}: no heartbeat from node {node_id}")
        self._configure_limits()

    @classmethod
    def from_url(cls, url: ParseResult, limits: StimLimits, options: dict[str, str],
                 **kw: Any) -> CanopenLink:
        """Build from ``canopen+<interface>://<channel>?node=N`` (slcan: the tty path).

        Parameters
        ----------
        url : ParseResult
            The parsed URL (scheme ``canopen+virtual``, ``+socketcan`` or ``+slcan``).
        limits : StimLimits
            The limits every command is checked against again.
        options : dict
            URL query options: ``node`` (the node id, 1-127).
        **kw
            Passed to the constructor.

        Returns
        -------
        CanopenLink
            The open link.
        """
        interface = url.scheme.split("+", 1)[1]
        channel = url.path if interface == "slcan" else (url.netloc or url.path.lstrip("/"))
        return cls(limits, interface=interface, channel=channel,
                   node_id=int(options.get("node", "16")), **kw)

    @property
    def name(self) -> str:
        """``canopen:<channel>#<node>``."""
        return f"canopen:{self.channel}#{self.node_id}"

    def touch(self) -> None:
        """Show life: keep producing the master heartbeat a little longer."""
        self._alive_until = time.monotonic() + self.limits.loop_watchdog_s

    def _configure_limits(self) -> None:
        """Write the per-channel current limits into the node (SDO 0x2010)."""
        try:
            for ch in range(1, 9):
                self.node.sdo[0x2010][ch].raw = int(self.limits.channel_cap(ch))
            self.node.sdo[0x2011].raw = int(self.limits.pulse_width_max_us)
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as err:
            raise LinkTimeout(f"{self.name}: cannot write the limits: {err}") from err

    def _send(self, command: SafeStimCommand) -> None:
        self.touch()
        if self._fault is not None:
            raise DeviceFault(f"{self.name}: {self._fault}")
        amps = {f"Amplitude_ch{ch}": 0 for ch in range(1, 9)}
        pws = {f"PulseWidth_ch{ch}": 0 for ch in range(1, 9)}
        for o in command.channels:
            amps[f"Amplitude_ch{o.ch}"] = math.floor(o.amplitude_mA)
            pws[f"PulseWidth_ch{o.ch}"] = math.floor(o.pulse_width_us)
        self._pdo("RPDO1_Amplitude", amps)
        self._pdo("RPDO2_PulseWidth_1_4", {k: pws[k] for k in list(pws)[:4]})
        self._pdo("RPDO3_PulseWidth_5_8", {k: pws[k] for k in list(pws)[4:]})
        if command.is_zero:
            self._set_operational(False)
            self.network.sync.transmit()  # apply the zeros at once
            return
        period = 1.0 / command.frequency_hz
        if self._sync_period != period:
            self.network.sync.stop()
            self.network.sync.start(period)
            self._sync_period = period
        self._set_operational(True)

    def _pdo(self, name: str, values: dict[str, int]) -> None:
        msg = self._db.get_message_by_name(name)
        try:
            self.network.send_message(msg.frame_id, msg.encode(values))
        except can.CanError as err:
            raise LinkClosed(f"{self.name}: send failed: {err}") from err

    def _set_operational(self, on: bool) -> None:
        if on != self._operational:
            self.node.nmt.state = "OPERATIONAL" if on else "PRE-OPERATIONAL"
            self._operational = on

    def _on_node_heartbeat(self, state: int) -> None:
        self._node_hb = time.monotonic()

    def _on_emcy(self, entry: Any) -> None:
        self._latch(FaultKind.DEVICE, f"EMCY 0x{entry.code:04X}")
        log.error("%s: %s", self.name, self._fault)

    def _beat_loop(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            now = time.monotonic()
            if now < self._alive_until and self._fault is None:
                try:
                    self.network.send_message(0x700 + MASTER_ID, bytes((0x05,)))
                except can.CanError:
                    self._latch(FaultKind.LINK_LOST, "bus lost", replace=True)
            if self._node_hb is not None and now - self._node_hb > NODE_HEARTBEAT_TIMEOUT_S:
                self._latch(FaultKind.LINK_LOST, "node heartbeat lost")

    def send(self, command: SafeStimCommand) -> None:
        """Deliver a command; a lost node heartbeat is :class:`LinkClosed`.

        Parameters
        ----------
        command : SafeStimCommand
            A command the safety guard built.
        """
        if self.link_lost:
            raise LinkClosed(f"{self.name}: {self._fault}")
        super().send(command)

    def _close(self) -> None:
        try:
            if self._operational:
                self._set_operational(False)
            self.network.sync.stop()
        except can.CanError:
            pass
        self._stop.set()
        self._beat.join(timeout=2.0)
        self.network.disconnect()
