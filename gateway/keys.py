"""zenoh key expressions of ``contracts.md``, all in one place; prefix ``fes/<session>/``."""

from __future__ import annotations

import re

from safety.errors import ConfigError

__all__ = [
    "PREFIX",
    "ack",
    "alive",
    "alive_all",
    "barrier",
    "cmd_bci",
    "cmd_clinician",
    "cmd_eog",
    "commands",
    "controller",
    "cue",
    "every_session",
    "feedback_bci",
    "hb",
    "heartbeats",
    "instance",
    "instances",
    "is_command",
    "is_urgent",
    "plant_state",
    "session_of",
    "session_prefix",
    "signal_eeg",
    "signal_eog",
    "state",
    "status",
    "stim",
]

PREFIX = "fes"
_ID = re.compile(r"^[A-Za-z0-9_.\-]+$")


def _check(name: str, what: str) -> str:
    if not _ID.fullmatch(name):
        raise ConfigError(f"{what} {name!r} may hold only letters, digits, '_', '.', '-' "
                          "(no '/', '*', '$', '?', '#' or spaces: they are key syntax)")
    return name


def session_prefix(session: str) -> str:
    """Return ``fes/<session>``.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        ``fes/<session>``; a session id that is not one key chunk is a :class:`ConfigError`.
    """
    return f"{PREFIX}/{_check(session, 'session id')}"


def _key(session: str, tail: str) -> str:
    return f"{session_prefix(session)}/{tail}"


def signal_eeg(session: str) -> str:
    """Return the key of EEG chunks from an acquisition node or replay.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "signal/eeg")


def signal_eog(session: str) -> str:
    """Return the key of EOG chunks from an acquisition node or replay.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "signal/eog")


def cmd_bci(session: str) -> str:
    """Return the key of brain-switch events.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "cmd/bci")


def cmd_eog(session: str) -> str:
    """Return the key of gaze commands.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "cmd/eog")


def cmd_clinician(session: str) -> str:
    """Return the key of clinician actions (arm, disarm, estop, reset).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "cmd/clinician")


def commands(session: str) -> str:
    """Return the expression of every command key of a session (``cmd/**``).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "cmd/**")


def every_session(tail: str) -> str:
    """Return the expression of one key in every session (``fes/*/<tail>``): the clinic view.

    Parameters
    ----------
    tail : str
        A key under a session (``state``, ``stim``, ``plant/state``, ``alive/gateway``).

    Returns
    -------
    str
        ``fes/*/<tail>``.
    """
    if tail not in ("state", "stim", "plant/state", "alive/gateway", "status", "signal/**"):
        raise ConfigError(f"no clinic-wide expression for {tail!r}")
    return f"{PREFIX}/*/{tail}"


def session_of(key: str) -> str:
    """Return the session id of a key under ``fes/<session>/``.

    Parameters
    ----------
    key : str
        A key expression of some session.

    Returns
    -------
    str
        ``<session>``; a key outside ``fes/`` is a :class:`ConfigError`.
    """
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX:
        raise ConfigError(f"{key[:80]!r} is not a session key")
    return parts[1]


def is_command(key: str) -> bool:
    """Tell whether a key is a command key (``fes/<session>/cmd/...``).

    Commands carry the stops: their publishers put at a higher priority, without batching.

    Parameters
    ----------
    key : str
        A key expression.

    Returns
    -------
    bool
        True for a key under some session's ``cmd/``.
    """
    parts = key.split("/")
    return len(parts) >= 4 and parts[0] == PREFIX and parts[2] == "cmd"


def is_urgent(key: str) -> bool:
    """Tell whether a key carries a command or the gateway's answer to one.

    The commands (``cmd/...``) and the answers that end a reaction (``state``, ``controller``,
    ``ack/<node>``: once per change, a handful a minute) are put at a higher priority and
    unbatched, ahead of the signal chunks and the 100 Hz crank state; so a stop's ``state``
    does not wait in a batch.

    Parameters
    ----------
    key : str
        A key expression.

    Returns
    -------
    bool
        True for a command key or a ``state``, ``controller`` or ``ack`` key of a session.
    """
    if is_command(key):
        return True
    parts = key.split("/")
    return len(parts) >= 3 and parts[0] == PREFIX and (
        (len(parts) == 3 and parts[2] in ("state", "controller"))
        or (len(parts) == 4 and parts[2] == "ack"))


def feedback_bci(session: str) -> str:
    """Return the key of the brain switch's live state (band power, threshold, dwell).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "feedback/bci")


def cue(session: str) -> str:
    """Return the key of calibration cues (what the patient is asked to do now).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "cue")


def controller(session: str) -> str:
    """Return the key of the controller's on/off and mode (put by the gateway).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "controller")


def stim(session: str) -> str:
    """Return the key of what reached the stimulator after the safety layer (gateway).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "stim")


def state(session: str) -> str:
    """Return the key of the session phase and mode, once per change (put by the gateway).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "state")


def status(session: str) -> str:
    """Return the key of the gateway's queryable status.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "status")


def plant_state(session: str) -> str:
    """Return the key of crank state from the plant simulation or an ergometer.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "plant/state")


def barrier(session: str, node: str) -> str:
    """Return the key a node queries before it closes (nobody serves it, see ``Node.flush``).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).
    node : str
        The node's name (one key chunk).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, f"barrier/{_check(node, 'node name')}")


def hb(session: str, node: str) -> str:
    """Return the key of a node's heartbeat (4 Hz).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).
    node : str
        The node's name (one key chunk).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, f"hb/{_check(node, 'node name')}")


def heartbeats(session: str) -> str:
    """Return the expression of every heartbeat of a session.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "hb/*")


def alive(session: str, node: str) -> str:
    """Return the key of a node's liveliness token.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).
    node : str
        The node's name (one key chunk).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, f"alive/{_check(node, 'node name')}")


def alive_all(session: str) -> str:
    """Return the expression of every liveliness token of a session.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, "alive/*")


def instance(session: str, node: str, epoch: int) -> str:
    """Return the liveliness key of one instance (epoch) of a node (extension).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).
    node : str
        The node's name (one key chunk).
    epoch : int
        The instance's epoch (its start time in ms, from its own clock).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, f"instance/{_check(node, 'node name')}/{int(epoch)}")


def instances(session: str, node: str = "*") -> str:
    """Return the expression of every node instance's liveliness token of a session.

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).
    node : str
        Only this node's instances (default ``*``: every node's).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, f"instance/{node if node == '*' else _check(node, 'node name')}/*")


def ack(session: str, node: str) -> str:
    """Return the key on which the gateway tells ``node`` the fate of its commands (extension).

    Parameters
    ----------
    session : str
        The session id (one key chunk: letters, digits, ``_``, ``-``, ``.``).
    node : str
        The node's name (one key chunk).

    Returns
    -------
    str
        The key expression, under ``fes/<session>/``.
    """
    return _key(session, f"ack/{_check(node, 'node name')}")
