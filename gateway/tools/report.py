"""The session report: one HTML page with PNG plots, openable offline.

Built from what a session left behind: the log of what was published (``state``, ``stim``,
``plant/state``, ``cmd/*``, ``feedback/bci``; received times in seconds since the session's
streams started), the safety journal, the patient's EOG recording, and the profile and limits.
Sections: timeline of commands and phases; band power against the threshold with the
detections; gaze trajectories with the commands; cadence against the target; per-channel
stimulation against the profile's maximum and the limits' cap; every safety decision.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

import numpy as np

from gateway.plots import pyplot, save_figure
from gateway.profile import StimProfile
from gateway.recordings import Recording
from safety.limits import StimLimits

TIME_LABEL = "session time [s] (0 = replay start; the recordings' stream time)"
"""The one time axis of every figure."""

__all__ = ["write_report"]

RPM = 60.0 / (2 * np.pi)
PHASE_COLOURS = {"idle": "#bbbbbb", "armed": "#7aa6d8", "running": "#5cb85c",
                 "paused": "#f0ad4e", "estop": "#d9534f"}


def _phase_spans(states: list[dict[str, Any]], end: float) -> list[tuple[float, float, str]]:
    spans = []
    for k, s in enumerate(states):
        t1 = states[k + 1]["t"] if k + 1 < len(states) else end
        spans.append((s["t"], t1, s["phase"]))
    return spans


def _shade(ax: Any, spans: list[tuple[float, float, str]]) -> None:
    for t0, t1, phase in spans:
        ax.axvspan(t0, t1, color=PHASE_COLOURS.get(phase, "#eeeeee"), alpha=0.25, lw=0)


def _timeline(log: dict[str, list[dict[str, Any]]], spans: list[Any], end: float,
              folder: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(11, 2.8))
    for t0, t1, phase in spans:
        ax.barh(1, t1 - t0, left=t0, color=PHASE_COLOURS.get(phase, "#eee"), edgecolor="k")
        if t1 - t0 > 2:
            ax.text((t0 + t1) / 2, 1, phase, ha="center", va="center", fontsize=8)
    rows = {"cmd/clinician": 2, "cmd/bci": 3, "cmd/eog": 4}
    for key, y in rows.items():
        for m in log.get(key, []):
            label = m.get("action") or (f"{m.get('direction')}:{m.get('size')}"
                                        if key == "cmd/eog" else "switch")
            ax.plot(m["t"], y, "kv")
            ax.text(m["t"], y + 0.25, label, fontsize=7, rotation=30)
    ax.set(yticks=[1, 2, 3, 4], yticklabels=["phase", "clinician", "brain switch", "gaze"],
           xlabel=TIME_LABEL, xlim=(0, end), ylim=(0.4, 5))
    return save_figure(fig, folder / "timeline.png", dpi=90)


def _band_power(log: dict[str, list[dict[str, Any]]], spans: list[Any], end: float,
                folder: Path) -> Path:
    plt = pyplot()
    fb = log.get("feedback/bci", [])
    fig, ax = plt.subplots(figsize=(11, 3))
    _shade(ax, spans)
    if fb:
        t = [m["t_s"] for m in fb]
        ax.plot(t, [m["power"] if m["power"] is not None else np.nan for m in fb], lw=1,
                label="band power")
        ax.plot(t, [m["threshold"] for m in fb], "--", color="#c80", label="threshold")
    for m in log.get("cmd/bci", []):
        ax.axvline(m["t_s"], color="k", lw=1)
    ax.set(xlabel=TIME_LABEL, ylabel="power [uV^2]", xlim=(0, end))
    ax.legend(loc="upper right", fontsize=8)
    return save_figure(fig, folder / "band_power.png", dpi=90)


def _gaze(eog: Recording | None, log: dict[str, list[dict[str, Any]]], end: float,
          folder: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(11, 3))
    if eog is not None:
        t = np.arange(eog.n_samples) / eog.fs_hz
        for i, label in enumerate(eog.labels[:2]):
            ax.plot(t, eog.data[i], lw=0.6, label=label)
    for m in log.get("cmd/eog", []):
        ax.axvline(m["t_s"], color="k", lw=1)
        ax.text(m["t_s"], ax.get_ylim()[1], f"{m['direction']}:{m['size']}", fontsize=7,
                va="top")
    ax.set(xlabel=TIME_LABEL, ylabel="EOG [uV]", xlim=(0, end))
    ax.legend(loc="lower right", fontsize=8)
    return save_figure(fig, folder / "gaze.png", dpi=90)


def _cadence(log: dict[str, list[dict[str, Any]]], spans: list[Any], end: float,
             folder: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(11, 3))
    _shade(ax, spans)
    ps = log.get("plant/state", [])
    ax.plot([m["t"] for m in ps], [-m["cadence_rad_s"] * RPM for m in ps], lw=1,
            label="cadence")
    st = log.get("state", [])
    if st:
        ts = [s["t"] for s in st] + [end]
        target = [s["mode"].get("cadence_target_rpm", np.nan) for s in st]
        ax.step(ts, [*target, target[-1]], where="post", ls="--", color="k", label="target")
    ax.set(xlabel=TIME_LABEL, ylabel="cadence [rpm]", xlim=(0, end))
    ax.legend(loc="upper right", fontsize=8)
    return save_figure(fig, folder / "cadence.png", dpi=90)


def _stimulation(log: dict[str, list[dict[str, Any]]], profile: StimProfile,
                 limits: StimLimits, end: float, folder: Path) -> Path:
    plt = pyplot()
    chans = sorted(profile.channels)
    fig, axes = plt.subplots(len(chans), 1, figsize=(11, 1.1 * len(chans)), sharex=True)
    stim = log.get("stim", [])
    for ax, ch in zip(np.atleast_1d(axes), chans, strict=True):
        t = [m["t"] for m in stim]
        a = [next((c["amplitude_mA"] for c in m["channels"] if c["ch"] == ch), 0.0)
             for m in stim]
        ax.step(t, a, where="post", lw=1, label="amplitude")
        ax.axhline(profile.channels[ch].max_mA, color="#c80", ls="--", lw=0.8,
                   label="profile maximum")
        ax.axhline(limits.channel_cap(ch), color="r", ls=":", lw=0.8, label="limits cap")
        ax.set_ylabel(f"ch{ch} [mA]\n{profile.channels[ch].muscle}", fontsize=7)
        ax.set_ylim(0, limits.channel_cap(ch) * 1.05)
    first = np.atleast_1d(axes)[0]
    first.legend(loc="upper right", fontsize=7, ncol=3)
    first.set_title("stimulation amplitude [mA] per channel", fontsize=9)
    np.atleast_1d(axes)[-1].set(xlabel=TIME_LABEL, xlim=(0, end))
    return save_figure(fig, folder / "stimulation.png", dpi=90)


def _decision_summary(journal: list[dict[str, Any]], kinds: tuple[str, ...]) -> str:
    """Rows ``kind | channel | reason | count``: what the safety layer did, at a glance."""
    counts: dict[tuple[str, str, str], int] = {}
    for r in journal:
        if r.get("kind") in kinds:
            ch = "-" if r.get("ch") is None else str(r["ch"])
            reason = str(r.get("reason") or r.get("what") or r.get("event") or "")[:80]
            key = (str(r["kind"]), ch, reason)
            counts[key] = counts.get(key, 0) + 1
    rows = [f"<tr><td>{html.escape(k)}</td><td>{html.escape(c)}</td><td>"
            f"{html.escape(why)}</td><td>{n}</td></tr>"
            for (k, c, why), n in sorted(counts.items(), key=lambda kv: -kv[1])]
    head = "<tr><th>kind</th><th>channel</th><th>reason</th><th>count</th></tr>"
    return head + ("\n".join(rows) or "<tr><td colspan=4>none</td></tr>")


def _rows(journal: list[dict[str, Any]], kinds: tuple[str, ...]) -> str:
    out = []
    for r in journal:
        if r.get("kind") in kinds:
            fields = {k: v for k, v in r.items() if k not in ("seq", "mono_ns", "kind", "wall")}
            out.append(f"<tr><td>{html.escape(str(r.get('wall', ''))[11:23])}</td><td>"
                       f"{html.escape(str(r['kind']))}</td><td>"
                       f"{html.escape(json.dumps(fields)[:300])}</td></tr>")
    return "\n".join(out) or "<tr><td colspan=3>none</td></tr>"


def write_report(folder: Path, log: dict[str, list[dict[str, Any]]],
                 journal: list[dict[str, Any]], summary: dict[str, Any], profile: StimProfile,
                 limits: StimLimits, eog: Recording | None = None,
                 header: dict[str, Any] | None = None) -> Path:
    """Write ``index.html`` and its PNGs into ``folder``; return the page's path.

    ``header``: who and when (patient, session, date) and the calibrations' quality, shown
    first.

    Parameters
    ----------
    folder : Path
        The report's folder.
    log : dict
        Messages per key (``state``, ``stim``, ``plant/state``, ...), each with ``t`` [s].
    journal : list of dict
        The session's journal records.
    summary : dict
        The figures of the summary table.
    profile : StimProfile
        The patient's profile (channels, caps).
    limits : StimLimits
        The limits in force.
    eog : Recording or None
        The session's EOG, plotted with the gaze decisions.
    header : dict or None
        Patient, session, date and the calibrations' quality.

    Returns
    -------
    Path
        ``index.html``.
    """
    folder.mkdir(parents=True, exist_ok=True)
    times = [m.get("t", 0.0) for v in log.values() for m in v]
    end = max(times, default=1.0) + 1.0
    spans = _phase_spans(log.get("state", []), end)
    pngs = [("Timeline of commands and phases", _timeline(log, spans, end, folder)),
            ("Band power against the threshold (detections as lines)",
             _band_power(log, spans, end, folder)),
            ("Gaze trajectories and commands", _gaze(eog, log, end, folder)),
            ("Cadence against the target", _cadence(log, spans, end, folder)),
            ("Stimulation per channel (dashed: profile maximum, dotted: limits cap)",
             _stimulation(log, profile, limits, end, folder))]
    items = "".join(f"<li><b>{html.escape(k)}</b>: {html.escape(str(v))}</li>"
                    for k, v in summary.items())
    figs = "".join(f'<section><h2>{html.escape(title)}</h2><img src="{p.name}" '
                   f'alt="{html.escape(title)}"></section>' for title, p in pngs)
    kinds = ("decision_start", "decision_end", "fault", "refused", "rejected")
    decisions = _rows(journal, kinds)
    n_decisions = sum(r.get("kind") in kinds for r in journal)
    head = "".join(f"<li><b>{html.escape(k)}</b>: {html.escape(str(v))}</li>"
                   for k, v in (header or {}).items())
    phases = _rows(journal, ("phase", "mode", "session_start", "session_end"))
    page = f"""<!doctype html><html lang="en"><head><meta charset="utf-8">
<title>fesgate session report</title><style>
body {{ font-family: sans-serif; margin: 24px; color: #222; }} img {{ max-width: 100%; }}
table {{ border-collapse: collapse; font-size: 12px; }} td {{ border: 1px solid #ccc;
padding: 2px 6px; vertical-align: top; }} h2 {{ font-size: 18px; margin-top: 28px; }}
th {{ text-align: left; }}
</style></head><body><h1>fesgate session report</h1><ul id="header">{head}</ul>
<h2>Summary</h2><ul id="summary">{items}</ul>
{figs}<section><h2>Phases and modes (journal)</h2><table id="phases">{phases}</table></section>
<section><h2>Safety decisions by kind and channel</h2>
<table id="decision-summary">{_decision_summary(journal, kinds)}</table>
<details><summary>every safety decision ({n_decisions} journal records)</summary>
<table id="decisions">{decisions}</table></details></section></body></html>"""
    path = folder / "index.html"
    path.write_text(page, encoding="utf-8")
    return path
