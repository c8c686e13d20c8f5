"""Figures for reports and CLIs: the off-screen backend and one way to save a figure."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["pyplot", "save_figure"]


def pyplot() -> Any:
    """Return ``matplotlib.pyplot`` on the off-screen Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | os.PathLike[str], dpi: int = 110) -> Path:
    """Lay out, save as PNG (creating the folder) and close ``fig``; return the path.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (closed here).
    path : str or os.PathLike
        The PNG to write.
    dpi : int
        Resolution [dots per inch].

    Returns
    -------
    Path
        The file written.
    """
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=dpi)
    pyplot().close(fig)
    return p
