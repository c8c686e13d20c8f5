"""Admission rules of the gateway's intake: rates per node and one instance per required node.

:class:`RateLimiter`
    A token bucket per (node, key): a patient cannot make 50 meaningful gaze commands a
    second, so a flood of *valid* messages is cut to a rate the session can afford before it
    touches a lock, the journal or the bus. The excess is counted and reported once per
    interval (the intake journals that report). Stops bypass the limiter (they are idempotent
    and never cost more than a no-op once the session is stopped).
:class:`InstanceRegistry`
    A required node is bound to one instance (its epoch). The binding follows the node's
    ``instance/<node>/<epoch>`` liveliness token where the node declares one (every fesgate
    node does), else its heartbeats. While the bound instance lives, a second instance's
    heartbeats and commands are refused: it cannot mask the first one's death. When the bound
    instance's token goes, the node is gone (estop), whoever else still holds ``alive/<node>``.

Both are bounded: at most ``max_entries`` buckets and ``max_nodes`` instances per node; they
take the time as an argument (monotonic ns) and hold no clock of their own.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["DEFAULT_RATES", "KEY_RATES", "InstanceRegistry", "KeyGate", "RateLimiter"]

DEFAULT_RATES: Mapping[str, tuple[float, float]] = {
    "cmd/clinician": (5.0, 10.0),
    "cmd/bci": (5.0, 10.0),
    "cmd/eog": (5.0, 10.0),
    "plant/state": (500.0, 100.0),
    "hb": (20.0, 10.0),
    "ack": (5.0, 10.0),
}
"""Key tail -> (sustained rate [1/s], burst [messages]) of accepted messages per node.

Commands: a person makes at most a few a second (a gaze command takes >= 0.3 s, a brain
switch has a refractory period of seconds). Crank state: the contract's >= 50 Hz, plant_sim's
100 Hz, with five times that as room. Heartbeats: 4 Hz with room for a restart."""


KEY_RATES: Mapping[str, tuple[float, float]] = {
    "cmd/clinician": (100.0, 100.0),
    "cmd/bci": (100.0, 100.0),
    "cmd/eog": (100.0, 100.0),
    "plant/state": (1000.0, 200.0),
    "hb": (50.0, 20.0),
}
"""Key tail -> (rate [1/s], burst) of messages *parsed* per key (each ``hb/<node>`` apart):
twenty times the per-node command rate, ten times the crank rate. Beyond it a message is
dropped before it is even decoded, so a flood on one key costs the gateway about a
microsecond a message and cannot starve a stop on another key."""


@dataclass
class _Bucket:
    tokens: float
    t_ns: int
    dropped: int = 0
    reported_ns: int = -(2**62)


class RateLimiter:
    """Token buckets per (node, key tail); see the module docstring.

    Parameters
    ----------
    rates : mapping
        Key tail -> (rate [1/s], burst [messages]); tails not listed are not limited.
    max_entries : int
        Most (node, tail) buckets; a new pair beyond that is refused (counted as dropped).
    report_s : float
        Shortest interval between two reports of one bucket's excess [s].
    """

    def __init__(self, rates: Mapping[str, tuple[float, float]] = DEFAULT_RATES, *,
                 max_entries: int = 512, report_s: float = 1.0) -> None:
        self.rates = dict(rates)
        self.max_entries = max_entries
        self.report_ns = round(report_s * 1e9)
        self._buckets: dict[tuple[str, str], _Bucket] = {}
        self.refused_new = 0

    def allow(self, node: str, tail: str, t_ns: int) -> tuple[bool, int]:
        """Take one token; return (allowed, excess to report now or 0).

        The second value is the number of messages dropped since the last report, returned
        at most once per ``report_s`` per bucket (on the first drop after the interval).

        Parameters
        ----------
        node : str
            The node's name.
        tail : str
            The key tail (``cmd/bci``, ``hb``...).
        t_ns : int
            Now [ns, monotonic].

        Returns
        -------
        tuple of (bool, int)
            Whether the message may pass, and the excess to report now (0: nothing to report).
        """
        rate = self.rates.get(tail)
        if rate is None:
            return True, 0
        per_s, burst = rate
        key = (node, tail)
        b = self._buckets.get(key)
        if b is None:
            if len(self._buckets) >= self.max_entries:
                self.refused_new += 1
                return False, 0
            b = self._buckets[key] = _Bucket(burst, t_ns)
        b.tokens = min(burst, b.tokens + max(t_ns - b.t_ns, 0) / 1e9 * per_s)
        b.t_ns = t_ns
        if b.tokens >= 1.0:
            b.tokens -= 1.0
            return True, 0
        b.dropped += 1
        if t_ns - b.reported_ns >= self.report_ns:
            n, b.dropped, b.reported_ns = b.dropped, 0, t_ns
            return False, n
        return False, 0

    def __len__(self) -> int:
        return len(self._buckets)

    def __contains__(self, key: tuple[str, str]) -> bool:
        return key in self._buckets


class KeyGate:
    """A token bucket per key expression, checked before a payload is decoded.

    Parameters
    ----------
    rates : mapping
        Key tail -> (rate [1/s], burst); ``hb/<node>`` keys use the ``hb`` entry.
    max_keys : int
        Most keys with a bucket; a new key beyond that is dropped (``protected`` keys always
        get one).
    protected : iterable of str
        Full keys that always get a bucket (the heartbeats of required nodes).
    """

    def __init__(self, rates: Mapping[str, tuple[float, float]] = KEY_RATES, *,
                 max_keys: int = 512, protected: tuple[str, ...] = ()) -> None:
        self._limiter = RateLimiter(rates, max_entries=max_keys + len(protected))
        self._room = max_keys
        self._protected = frozenset(protected)

    def allow(self, key: str, tail: str, t_ns: int) -> tuple[bool, int]:
        """Take one token of ``key`` (tail ``tail``); return (allowed, excess to report).

        Parameters
        ----------
        key : str
            The full key expression.
        tail : str
            Its tail (``hb/<node>`` as ``hb``).
        t_ns : int
            Now [ns, monotonic].

        Returns
        -------
        tuple of (bool, int)
            Whether the payload may be parsed, and the excess to report now.
        """
        if len(self._limiter) >= self._room and key not in self._protected and \
                (key, tail) not in self._limiter:
            return False, 0
        return self._limiter.allow(key, tail, t_ns)


class InstanceRegistry:
    """Which instance (epoch) of each required node is the one (see the module docstring).

    Parameters
    ----------
    required : iterable of str
        The nodes bound to one instance; other nodes are not tracked.
    heartbeat_timeout_ns : int
        Without instance tokens: a bound instance counts as alive this long after it was last
        heard [ns].
    max_instances : int
        Most live instances remembered per node.
    """

    def __init__(self, required: tuple[str, ...], heartbeat_timeout_ns: int, *,
                 max_instances: int = 16) -> None:
        self.required = frozenset(required)
        self.timeout_ns = heartbeat_timeout_ns
        self.max_instances = max_instances
        self.bound: dict[str, int] = {}
        self._tokens: dict[str, list[int]] = {n: [] for n in self.required}
        self._heard_ns: dict[str, int] = {}

    def token(self, node: str, epoch: int) -> bool:
        """Note a new instance token; return whether it is a second instance (refused).

        Parameters
        ----------
        node : str
            The node's name.
        epoch : int
            The instance's epoch.

        Returns
        -------
        bool
            True when another instance of a required node is bound (this one is refused).
        """
        if node not in self.required:
            return False
        live = self._tokens[node]
        if epoch not in live and len(live) < self.max_instances:
            live.append(epoch)
        if node not in self.bound or self.bound[node] not in live:
            self.bound[node] = epoch
            return False
        return self.bound[node] != epoch

    def token_gone(self, node: str, epoch: int) -> bool:
        """Note a token gone; return whether it was the bound one (the node is gone).

        Another live instance, if any, is bound next (the session is latched in estop by then).

        Parameters
        ----------
        node : str
            The node's name.
        epoch : int
            The instance's epoch.

        Returns
        -------
        bool
            True when the bound instance of a required node went.
        """
        if node not in self.required:
            return False
        live = self._tokens[node]
        if epoch in live:
            live.remove(epoch)
        if self.bound.get(node) != epoch:
            return False
        del self.bound[node]
        self._heard_ns.pop(node, None)
        if live:
            self.bound[node] = live[0]
        return True

    def admit(self, node: str, epoch: int, t_ns: int) -> str | None:
        """Return why a message of ``node``'s instance ``epoch`` is refused (``None``: admit).

        Parameters
        ----------
        node : str
            The node's name.
        epoch : int
            The message's epoch.
        t_ns : int
            Now [ns, monotonic].

        Returns
        -------
        str or None
            Why the message is refused, or None to admit it.
        """
        if node not in self.required:
            return None
        bound = self.bound.get(node)
        if bound is None or bound == epoch:
            self.bound[node] = epoch
            self._heard_ns[node] = t_ns
            return None
        if bound in self._tokens[node]:
            return f"second instance of {node!r} (epoch {epoch}); instance {bound} is alive"
        heard = self._heard_ns.get(node)
        if heard is not None and t_ns - heard <= self.timeout_ns and \
                epoch not in self._tokens[node]:
            return (f"second instance of {node!r} (epoch {epoch}); instance {bound} was heard "
                    f"{(t_ns - heard) / 1e9:.2f} s ago")
        self.bound[node] = epoch  # the bound instance is silent and has no token: a restart
        self._heard_ns[node] = t_ns
        return None
