"""The fesgate CANopen stimulator profile's files: its EDS and DBC (``docs/can-profile.md``).

They belong to the link: the master (:class:`gateway.links.canopen_link.CanopenLink`) and any
device or emulator that implements the profile read them from here, through
:mod:`importlib.resources` (so they are found in an installed wheel as in a checkout).
"""

from __future__ import annotations

import io
from importlib import resources
from typing import Any

import canopen
import cantools

__all__ = ["DBC_NAME", "EDS_NAME", "object_dictionary", "profile_text", "signal_database"]

EDS_NAME = "fesgate_stim.eds"
"""The object dictionary of the stimulator node (CiA 306 EDS)."""
DBC_NAME = "fesgate_stim.dbc"
"""The set-point PDOs' signals (amplitudes in mA, pulse widths in us)."""


def profile_text(name: str) -> str:
    """Return the text of one of the profile's files.

    Parameters
    ----------
    name : str
        ``EDS_NAME`` or ``DBC_NAME``.

    Returns
    -------
    str
        The file's text (from the installed package).
    """
    return resources.files(__package__).joinpath(name).read_text(encoding="utf-8")


def object_dictionary(node_id: int) -> canopen.ObjectDictionary:
    """Return the profile's object dictionary for one node.

    Parameters
    ----------
    node_id : int
        The node id (1-127).

    Returns
    -------
    canopen.ObjectDictionary
        The object dictionary of the EDS for that node.
    """
    stream = io.StringIO(profile_text(EDS_NAME))
    stream.name = EDS_NAME  # canopen picks the parser by the name
    return canopen.import_od(stream, node_id)


def signal_database() -> Any:
    """Return the profile's DBC as a :class:`cantools.database.can.Database`."""
    return cantools.database.load_string(profile_text(DBC_NAME), database_format="dbc")
