"""CSV and plots of a simulation: the seed's Fig. 8 (angle), Fig. 9 (cadence), a stick strip."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from gateway.plots import pyplot, save_figure
from plant_sim.closed_loop import LoopResult
from plant_sim.mechanics import leg_angles
from plant_sim.params import BodyParams
from plant_sim.simulate import SimResult

__all__ = ["write_loop_outputs", "write_outputs"]


def write_outputs(res: SimResult, body: BodyParams, out: str | os.PathLike[str]) -> list[Path]:
    """Write ``timeseries.csv``, ``fig8_angle.png``, ``fig9_cadence.png``, ``legs.png``.

    Parameters
    ----------
    res : SimResult
        The simulation.
    body : BodyParams
        The body it ran on.
    out : str or os.PathLike
        The output folder.

    Returns
    -------
    list of Path
        The files written.
    """
    plt = pyplot()
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / "timeseries.csv"]
    with open(paths[0], "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "q_rad", "dq_rad_s", "qd_rad", "dqd_rad_s", "u", "amplitude_mA"])
        for row in zip(res.t_s, res.q_rad, res.dq_rad_s, res.qd_rad, res.dqd_rad_s, res.u,
                       res.amplitude_mA, strict=True):
            w.writerow([f"{v:.6g}" for v in row])
    for name, ys, label in (("fig8_angle.png", (res.qd_rad, res.q_rad), "crank angle [rad]"),
                            ("fig9_cadence.png", (res.dqd_rad_s, res.dq_rad_s),
                             "crank velocity [rad/s]")):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(res.t_s, ys[0], "--", label="desired")
        ax.plot(res.t_s, ys[1], lw=1, label="q3^R (simulated)")
        ax.set(xlabel="time [s]", ylabel=label)
        ax.legend()
        paths.append(save_figure(fig, folder / name, dpi=100))
    paths.append(_strip(body, folder / "legs.png", plt))
    return paths


def _strip(body: BodyParams, path: Path, plt: object) -> Path:
    """Stick figures of both legs at 8 crank angles (the closed chain over a revolution)."""
    fig, axes = plt.subplots(1, 8, figsize=(16, 2.6), sharey=True)  # type: ignore[attr-defined]
    for ax, q in zip(axes, np.linspace(0, 2 * np.pi, 8, endpoint=False), strict=True):
        cx, cy = body.crank_center_m
        for q3, colour in ((q, "C0"), (q + np.pi, "C1")):
            q1, q2 = leg_angles(np.array([q3]), body)
            knee = body.thigh_length_m * np.array([np.cos(q1[0]), np.sin(q1[0])])
            foot = knee + body.shank_length_m * np.array([np.cos(q1[0] + q2[0]),
                                                          np.sin(q1[0] + q2[0])])
            ax.plot([0, knee[0], foot[0]], [0, knee[1], foot[1]], "-o", color=colour, ms=3)
            ax.plot([cx, foot[0]], [cy, foot[1]], "k-", lw=1)
        ax.set(aspect="equal", title=f"q = {np.degrees(q):.0f} deg", xlim=(-0.1, 0.95))
        ax.axis("off")
    return save_figure(fig, path, dpi=90)


def write_loop_outputs(res: LoopResult, out: str | os.PathLike[str]) -> list[Path]:
    """Write ``timeseries.csv`` and ``cadence.png`` / ``stimulation.png`` of a closed loop.

    Parameters
    ----------
    res : LoopResult
        The closed-loop run.
    out : str or os.PathLike
        The output folder.

    Returns
    -------
    list of Path
        The files written.
    """
    plt = pyplot()
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / "timeseries.csv"]
    n_ch = res.amplitude_mA.shape[1]
    with open(paths[0], "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "q_rad", "dq_rad_s", *[f"mA_{k + 1}" for k in range(n_ch)]])
        for k in range(res.t_s.size):
            w.writerow([f"{v:.6g}" for v in (res.t_s[k], res.q_rad[k], res.dq_rad_s[k],
                                              *res.amplitude_mA[k])])
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(res.t_s, -res.dq_rad_s * 60 / (2 * np.pi), lw=1, label="cadence")
    ax.axhline(res.target_rpm, color="k", ls="--", lw=0.8, label="target")
    ax.set(xlabel="time [s]", ylabel="cadence [rpm]")
    ax.legend()
    paths.append(save_figure(fig, folder / "cadence.png", dpi=100))
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(res.t_s, res.amplitude_mA, lw=0.6)
    ax.set(xlabel="time [s]", ylabel="amplitude after the guard [mA]")
    paths.append(save_figure(fig, folder / "stimulation.png", dpi=100))
    return paths
