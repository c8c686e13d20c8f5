"""The gateway configuration: TOML, ``--set KEY=VALUE`` overrides, validation (``contracts.md``).

Top-level keys configure the zenoh node and the first session; ``[sessions.<id>]`` tables add
sessions with the same keys (a key a table leaves out is taken from the top level, except the
link of a real device, which two sessions cannot share). Relative paths in the file are relative
to the file; relative paths given with ``--set`` are relative to the working directory.
Everything is checked at start: an unknown key, a bad value, a profile above the limits or a
start policy the menu cannot complete is a :class:`~safety.errors.ConfigError`.
"""

from __future__ import annotations

import enum
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gateway import keys
from gateway.cycling.controllers import Mode
from gateway.cycling.identify import SubjectGains
from gateway.cycling.registry import CONTROLLERS
from gateway.gaze import DIRECTIONS, SIZES
from gateway.profile import StimProfile, finite_number
from safety.cli import read_json_file, read_toml_file
from safety.errors import ConfigError
from safety.limits import StimLimits

__all__ = ["ACTIONS", "START_POLICIES", "GatewayConfig", "MenuAction", "SecurityConfig",
           "SessionConfig", "StartPolicy", "apply_overrides", "journal_path", "load_config"]

class StartPolicy(enum.StrEnum):
    """How a brain switch starts an armed session (``start_policy``)."""

    SWITCH = "switch"
    """At once."""
    SWITCH_CONFIRM = "switch+confirm"
    """When the menu's ``confirm`` gaze follows within ``confirm_window_s``."""
    DOUBLE_SWITCH = "double_switch"
    """When a second switch follows within ``confirm_window_s``."""


class MenuAction(enum.StrEnum):
    """What a gaze command of the ``[menu]`` does."""

    CONFIRM = "confirm"
    CANCEL = "cancel"
    CADENCE_UP = "cadence_up"
    CADENCE_DOWN = "cadence_down"
    INTENSITY_UP = "intensity_up"
    INTENSITY_DOWN = "intensity_down"
    PAUSE = "pause"
    """A stop: acted on before any ordering rule, as a brain switch's stop is."""
    RESUME = "resume"
    CONTROLLER_NEXT = "controller_next"


START_POLICIES = tuple(p.value for p in StartPolicy)
ACTIONS = tuple(a.value for a in MenuAction)
ALLOWED_KEYS = ("cmd/bci", "cmd/eog", "cmd/clinician", "plant/state", "hb")
"""Key tails that ``allowed_nodes`` may restrict."""
NODE_KEYS = {"mode", "listen", "connect", "journal_dir", "record_dir", "security", "sessions"}
SESSION_KEYS = {"session", "link", "limits", "profile", "required_nodes", "allowed_nodes",
                "start_policy", "confirm_window_s", "menu", "cadence_step_rpm", "intensity_step",
                "controllers", "controller", "cadence_target_rpm", "intensity",
                "cadence_min_rpm", "cadence_max_rpm", "record", "gains"}
SECURITY_KEYS = {"tls_root_ca", "tls_cert", "tls_key", "mtls", "usrpwd_dictionary", "user",
                 "password", "access_control"}
PATH_KEYS = {"limits", "profile", "journal_dir", "record_dir", "tls_root_ca", "tls_cert", "tls_key",
             "usrpwd_dictionary", "access_control", "gains"}
STATE_DIR = Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state")) / "fesgate"
DEFAULT_JOURNAL_DIR = STATE_DIR / "journal"
DEFAULT_RECORD_DIR = STATE_DIR / "recordings"


def journal_path(session: str, folder: Path) -> Path:
    """Return the journal file of a session in ``folder`` (``<session>.jsonl``).

    Parameters
    ----------
    session : str
        The session's id.
    folder : Path
        The journal folder.

    Returns
    -------
    Path
        ``<folder>/<session>.jsonl``.
    """
    return folder / f"{session}.jsonl"


@dataclass(frozen=True)
class SessionConfig:
    """One session: its link, limits, profile, nodes, start policy, menu and initial mode."""

    session: str
    link: str
    limits: StimLimits
    profile: StimProfile
    required_nodes: tuple[str, ...] = ()
    allowed_nodes: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    start_policy: StartPolicy = StartPolicy.SWITCH_CONFIRM
    confirm_window_s: float = 3.0
    menu: Mapping[str, MenuAction] = field(default_factory=dict)
    cadence_step_rpm: float = 5.0
    intensity_step: float = 0.05
    controllers: tuple[str, ...] = ("rise", "open_loop")
    mode: Mode = Mode()
    cadence_min_rpm: float = 10.0
    cadence_max_rpm: float = 60.0
    record: bool = True
    gains: SubjectGains | None = None
    """The patient's identified gains (``gains = "FILE.json"``: what ``plant_sim identify
    --out`` wrote, or an ``identified`` record of the journal); None: the defaults."""

    def action(self, direction: str, size: str | None) -> MenuAction | None:
        """Return the menu action of a gaze command (``DIR:SIZE`` first, then ``DIR``).

        Parameters
        ----------
        direction : str
            The gaze direction (``U``, ``DR``...).
        size : str or None
            ``short`` or ``long`` (None: any).

        Returns
        -------
        MenuAction or None
            The action, or None when the menu has none for it.
        """
        if size is not None and f"{direction}:{size}" in self.menu:
            return self.menu[f"{direction}:{size}"]
        return self.menu.get(direction)


@dataclass(frozen=True)
class SecurityConfig:
    """TLS / mTLS files, user/password authentication and the access-control file."""

    tls_root_ca: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None
    mtls: bool = False
    usrpwd_dictionary: Path | None = None
    user: str | None = None
    password: str | None = None
    access_control: Path | None = None


@dataclass(frozen=True)
class GatewayConfig:
    """The zenoh node (mode, endpoints, security), the journal folder and the sessions."""

    sessions: tuple[SessionConfig, ...]
    mode: str = "router"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    journal_dir: Path = DEFAULT_JOURNAL_DIR
    security: SecurityConfig = SecurityConfig()
    record_dir: Path = DEFAULT_RECORD_DIR


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(doc: dict[str, Any], overrides: Sequence[str],
                    base: Path | None = None) -> dict[str, Any]:
    """Apply ``KEY=VALUE`` overrides in place and return ``doc``.

    KEY is a path of table keys split on ``.`` only (``menu.UR:long``); VALUE is read as a TOML
    value when it parses as one, else as a string. Relative paths of path keys are resolved
    against ``base`` (default: the working directory).

    Parameters
    ----------
    doc : dict
        The configuration document (changed in place).
    overrides : sequence of str
        ``KEY=VALUE`` items (``--set``); a value is TOML.
    base : Path or None
        Folder that relative paths in values are relative to.

    Returns
    -------
    dict
        ``doc``.
    """
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set needs KEY=VALUE, got {item!r}")
        parts = key.split(".")
        table = doc
        for p in parts[:-1]:
            nxt = table.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set {key}: {p!r} is not a table")
            table = nxt
        value = _parse_value(text)
        if parts[-1] in PATH_KEYS and isinstance(value, str):
            value = str(_resolve(value, base or Path.cwd()))
        table[parts[-1]] = value
    return doc


def _resolve(value: str, base: Path) -> Path:
    p = Path(value).expanduser()
    return p if p.is_absolute() else (base / p).resolve()


def _resolve_paths(doc: dict[str, Any], base: Path) -> None:
    for table in [doc, doc.get("security", {}), *doc.get("sessions", {}).values()]:
        if isinstance(table, dict):
            for k in PATH_KEYS & set(table):
                if isinstance(table[k], str):
                    table[k] = str(_resolve(table[k], base))


def load_config(path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> GatewayConfig:
    """Read a gateway TOML file, apply ``--set`` overrides and check everything.

    Parameters
    ----------
    path : str or os.PathLike
        The gateway TOML file.
    overrides : sequence of str
        ``KEY=VALUE`` items (``--set``).

    Returns
    -------
    GatewayConfig
        The checked configuration (a one-line :class:`ConfigError` otherwise).
    """
    p = Path(path)
    doc = read_toml_file(p, "configuration file")
    _resolve_paths(doc, p.parent.resolve())
    apply_overrides(doc, overrides)
    try:
        return build_config(doc)
    except ConfigError as err:
        raise ConfigError(f"{p}: {err}") from err


def build_config(doc: Mapping[str, Any]) -> GatewayConfig:
    """Check a configuration mapping (paths already absolute) and build the configuration.

    Parameters
    ----------
    doc : mapping
        The configuration document, paths already absolute.

    Returns
    -------
    GatewayConfig
        The checked configuration.
    """
    unknown = sorted(set(doc) - NODE_KEYS - SESSION_KEYS)
    if unknown:
        raise ConfigError(f"unknown key(s) {unknown}; known: {sorted(NODE_KEYS | SESSION_KEYS)}")
    top = {k: v for k, v in doc.items() if k in SESSION_KEYS}
    sessions = [_session(top, "top level")]
    extra = doc.get("sessions", {})
    if not isinstance(extra, Mapping):
        raise ConfigError("sessions must be a table of [sessions.<id>] tables")
    for sid, table in extra.items():
        if not isinstance(table, Mapping):
            raise ConfigError(f"sessions.{sid} must be a table")
        bad = sorted(set(table) - SESSION_KEYS)
        if bad:
            raise ConfigError(f"sessions.{sid}: unknown key(s) {bad}")
        merged = {**{k: v for k, v in top.items() if k != "link"}, "session": sid, **table}
        if "link" not in table and "+emulator" in str(top.get("link", "")):
            merged["link"] = top["link"]
        sessions.append(_session(merged, f"sessions.{sid}"))
    _check_unique(sessions)
    mode = _choice(doc.get("mode", "router"), ("router", "peer", "client"), "mode")
    listen = _names(doc.get("listen", ["tcp/127.0.0.1:7447"]), "listen", check=False)
    connect = _names(doc.get("connect", []), "connect", check=False)
    if mode == "client" and not connect:
        raise ConfigError("mode client needs connect endpoints")
    journal = Path(doc["journal_dir"]) if "journal_dir" in doc else DEFAULT_JOURNAL_DIR
    # default: beside the journal folder (a test's tmp journal keeps its recordings too)
    record = Path(doc["record_dir"]) if "record_dir" in doc else journal.parent / "recordings"
    return GatewayConfig(tuple(sessions), mode, listen, connect, journal,
                         _security(doc.get("security", {})), record)


def _check_unique(sessions: list[SessionConfig]) -> None:
    ids = [s.session for s in sessions]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"session ids repeat: {ids}")
    real = [s.link for s in sessions if "+emulator" not in s.link]
    if len(set(real)) != len(real):
        raise ConfigError(f"two sessions share one stimulator link: {real}")


def _session(d: Mapping[str, Any], where: str) -> SessionConfig:
    try:
        return _session_unchecked(d)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from err


def _session_unchecked(d: Mapping[str, Any]) -> SessionConfig:
    for need in ("session", "link", "profile"):
        if need not in d:
            raise ConfigError(f"missing key {need!r}")
    sid = str(d["session"])
    keys.session_prefix(sid)
    link = d["link"]
    if not isinstance(link, str) or "://" not in link:
        raise ConfigError(f"link must be a URL such as sciencemode2:///dev/ttyUSB0, got {link!r}")
    limits = _limits(d.get("limits"))
    profile = StimProfile.from_toml(d["profile"], limits)
    policy = StartPolicy(_choice(d.get("start_policy", StartPolicy.SWITCH_CONFIRM.value),
                                 START_POLICIES, "start_policy"))
    menu = _menu(d.get("menu", {}))
    if policy is StartPolicy.SWITCH_CONFIRM and MenuAction.CONFIRM not in menu.values():
        raise ConfigError("start_policy switch+confirm needs a confirm action in [menu]")
    controllers = _names(d.get("controllers", ["rise", "open_loop"]), "controllers", check=False)
    if not controllers:
        raise ConfigError("controllers must name at least one controller: known "
                          f"{sorted(CONTROLLERS)}")
    for c in controllers:
        if c not in CONTROLLERS:
            raise ConfigError(f"unknown controller {c!r}: known {sorted(CONTROLLERS)}")
    lo = _positive(d.get("cadence_min_rpm", 10.0), "cadence_min_rpm")
    hi = _positive(d.get("cadence_max_rpm", 60.0), "cadence_max_rpm")
    target = _positive(d.get("cadence_target_rpm", 48.0), "cadence_target_rpm")
    if not lo <= target <= hi:
        raise ConfigError(f"cadence_target_rpm {target} outside [{lo}, {hi}]")
    intensity = finite_number(d.get("intensity", 0.5), "intensity")
    if not 0.0 <= intensity <= 1.0:
        raise ConfigError(f"intensity {intensity} outside [0, 1]")
    step = _positive(d.get("intensity_step", 0.05), "intensity_step")
    controller = _choice(d.get("controller", controllers[0]), controllers, "controller")
    return SessionConfig(
        session=sid, link=link, limits=limits, profile=profile,
        required_nodes=_names(d.get("required_nodes", []), "required_nodes"),
        allowed_nodes=_allowed(d.get("allowed_nodes", {})), start_policy=policy,
        confirm_window_s=_bounded(d.get("confirm_window_s", 3.0), "confirm_window_s",
                                  CONFIRM_WINDOW_MAX_S),
        menu=menu, cadence_step_rpm=_positive(d.get("cadence_step_rpm", 5.0), "cadence_step_rpm"),
        intensity_step=min(step, 1.0), controllers=controllers,
        mode=Mode(controller, target, intensity), cadence_min_rpm=lo, cadence_max_rpm=hi,
        record=_flag(d.get("record", True), "record"),
        gains=SubjectGains.from_dict(read_json_file(d["gains"], "gains")) if "gains" in d else None)


CONFIRM_WINDOW_MAX_S = 10.0
"""Longest ``confirm_window_s`` [s]: a confirmation later than that is not of that switch."""


def _limits(value: Any) -> StimLimits:
    """Load the limits: a TOML file's path, an inline table (``--set limits.X=...``), defaults."""
    if value is None:
        return StimLimits()
    if isinstance(value, Mapping):
        return StimLimits.from_mapping(dict(value))
    if isinstance(value, str):
        return StimLimits.from_toml(value).check_ranges()
    raise ConfigError(f"limits must be a path or a table of limits, got {value!r}")


def _bounded(value: Any, what: str, high: float) -> float:
    x = _positive(value, what)
    if x > high:
        raise ConfigError(f"{what} must be at most {high:g}, got {x:g}")
    return x


def _flag(value: Any, what: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{what} must be true or false, got {value!r}")
    return value


def _positive(value: Any, what: str) -> float:
    x = finite_number(value, what)
    if x <= 0:
        raise ConfigError(f"{what} must be > 0, got {x}")
    return x


def _choice(value: Any, allowed: Sequence[str], what: str) -> str:
    if value not in allowed:
        raise ConfigError(f"{what} must be one of {list(allowed)}, got {value!r}")
    return str(value)


def _names(value: Any, what: str, *, check: bool = True) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{what} must be a list of strings, got {value!r}")
    if check:
        for v in value:
            keys.alive("x", v)
    return tuple(value)


def _menu(value: Any) -> dict[str, MenuAction]:
    if not isinstance(value, Mapping):
        raise ConfigError("menu must be a table of \"<DIR>[:<SIZE>]\" = action")
    out = {}
    for key, action in value.items():
        direction, _, size = str(key).partition(":")
        if direction not in DIRECTIONS or size not in ("", *SIZES):
            raise ConfigError(f"menu key {key!r}: need <DIR> or <DIR>:<SIZE>, DIR in "
                              f"{list(DIRECTIONS)}, SIZE short or long")
        out[str(key)] = MenuAction(_choice(action, ACTIONS, f"menu action of {key!r}"))
    return out


def _allowed(value: Any) -> dict[str, tuple[str, ...]]:
    if not isinstance(value, Mapping):
        raise ConfigError("allowed_nodes must be a table of key -> [node names]")
    out = {}
    for key, names in value.items():
        if key not in ALLOWED_KEYS:
            raise ConfigError(f"allowed_nodes key {key!r} not in {list(ALLOWED_KEYS)}")
        out[key] = _names(names, f"allowed_nodes.{key}")
        if not out[key]:
            raise ConfigError(f"allowed_nodes.{key} is empty: nobody could put {key} "
                              + ("(no stop or estop could ever be accepted)"
                                 if key in ("cmd/clinician", "cmd/bci") else "")
                              + "; leave the key out to admit any node")
    return out


def _security(value: Any) -> SecurityConfig:
    if not isinstance(value, Mapping):
        raise ConfigError("security must be a table")
    bad = sorted(set(value) - SECURITY_KEYS)
    if bad:
        raise ConfigError(f"security: unknown key(s) {bad}; known {sorted(SECURITY_KEYS)}")
    paths = {}
    for k in PATH_KEYS & SECURITY_KEYS:
        if k in value:
            p = Path(value[k])
            if not p.is_file():
                raise ConfigError(f"security.{k}: file not found: {p}")
            paths[k] = p
    tls = [k for k in ("tls_root_ca", "tls_cert", "tls_key") if k in paths]
    if tls and len(tls) != 3:
        raise ConfigError("security: TLS needs tls_root_ca, tls_cert and tls_key")
    if ("user" in value) != ("password" in value):
        raise ConfigError("security: user and password go together")
    return SecurityConfig(mtls=bool(value.get("mtls", False)), user=value.get("user"),
                          password=value.get("password"), **paths)
