"""The one exception tree of fesgate.

Every error the project raises on purpose derives from :class:`FesError`. Children also
inherit the matching builtin, so that callers who know nothing of fesgate can still catch
them the usual way (``except ValueError``, ``except TimeoutError``), as python-can does with
``CanTimeoutError(CanError, TimeoutError)``. Errors of third-party libraries are translated
at the boundary with ``raise ... from err``.

The tree (also in ``docs/errors.md``, generated from :func:`error_tree`)::

    FesError
    ├── ConfigError(ValueError)            invalid configuration, limits or profile file
    ├── RecordingError(ValueError)         unreadable/truncated file, unknown label, NaN
    ├── SignalError(ValueError)            NaN, flat-line or malformed samples at run time
    ├── CalibrationError(ValueError)       too few trials, no usable class
    ├── NotCalibratedError(ValueError, AttributeError)  estimator used before fit
    ├── MessageError(ValueError)           malformed / unknown-version / repeated message
    ├── SafetyError
    │   ├── SafetyViolation(ValueError)    a command that breaks a limit and cannot be clamped
    │   ├── PhaseError(RuntimeError)       a transition the phase table does not allow
    │   └── ControllerFault(ArithmeticError)  a controller's output or state is not finite
    └── LinkError(OSError)
        ├── LinkConfigError(ValueError)    bad link URL or unknown backend
        ├── LinkTimeout(TimeoutError)      no answer within the response bound
        ├── LinkClosed(ConnectionError)    used after close, or the port went away
        ├── ProtocolError(ValueError)      garbled, truncated or oversized frame
        └── DeviceFault                    the device reported a fault (latched)
"""

from __future__ import annotations

__all__ = [
    "CalibrationError",
    "ConfigError",
    "ControllerFault",
    "DeviceFault",
    "FesError",
    "LinkClosed",
    "LinkConfigError",
    "LinkError",
    "LinkTimeout",
    "MessageError",
    "NotCalibratedError",
    "PhaseError",
    "ProtocolError",
    "RecordingError",
    "SafetyError",
    "SafetyViolation",
    "SignalError",
    "error_tree",
]


class FesError(Exception):
    """Root of every error that fesgate raises on purpose."""


class ConfigError(FesError, ValueError):
    """A configuration, limits or profile value is missing or invalid."""


class RecordingError(FesError, ValueError):
    """A recording cannot be read or used (missing, truncated, unknown label, NaN...)."""


class SignalError(FesError, ValueError):
    """Samples at run time are unusable (NaN, flat line, wrong shape or rate)."""


class CalibrationError(FesError, ValueError):
    """Calibration data are insufficient (too few trials, missing classes)."""


class NotCalibratedError(FesError, ValueError, AttributeError):
    """A calibrated estimator was used before ``fit`` (mirrors sklearn's NotFittedError)."""


class MessageError(FesError, ValueError):
    """A zenoh message is malformed, of an unknown version, stale or repeated."""


class SafetyError(FesError):
    """Base of the errors raised by the safety layer."""


class SafetyViolation(SafetyError, ValueError):
    """A stimulation command breaks a limit and cannot be made safe."""


class PhaseError(SafetyError, RuntimeError):
    """A phase transition that the transition table does not allow."""


class ControllerFault(SafetyError, ArithmeticError):
    """A cycling controller produced a non-finite output or state (latches estop)."""


class LinkError(FesError, OSError):
    """Base of the errors at the stimulator link boundary."""


class LinkConfigError(LinkError, ValueError):
    """A link URL is invalid or names an unknown backend."""


class LinkTimeout(LinkError, TimeoutError):
    """The device did not answer within its response bound."""


class LinkClosed(LinkError, ConnectionError):
    """The link is closed, or the port or bus went away."""


class ProtocolError(LinkError, ValueError):
    """A frame is garbled, truncated, oversized or fails its checksum."""


class DeviceFault(LinkError):
    """The device reported a fault; latched until a clinician resets the session."""


def error_tree(root: type[BaseException] = FesError, indent: str = "") -> list[str]:
    """Return the exception tree below ``root`` as indented text lines.

    Parameters
    ----------
    root : type
        The class to start from.
    indent : str
        Prefix of the first line.

    Returns
    -------
    list of str
        One line per class, children indented by four spaces, with the builtin bases.
    """
    builtins = [b.__name__ for b in root.__bases__ if not issubclass(b, FesError)]
    extra = f" ({', '.join(builtins)})" if builtins and root is not FesError else ""
    lines = [f"{indent}{root.__name__}{extra}"]
    for child in sorted(root.__subclasses__(), key=lambda c: c.__name__):
        if child.__module__ == __name__:
            lines.extend(error_tree(child, indent + "    "))
    return lines
