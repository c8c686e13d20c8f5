"""Asynchronous brain-switch scoring (``domain.md`` section 1, ``contracts.md`` evaluate).

A *hit* is a detection in ``[onset + 0.5 s, onset + duration + 3 s]``; one hit per event;
further detections inside a window already hit count neither way; every detection outside
all windows is a false positive, counted per minute of the time outside those windows.
Latency = detection time - event onset. Calibration scores its candidates with the same
function, so the false-positive rate it targets is the one the evaluation reports.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["DEFAULT_EVENT_S", "HIT_AFTER_S", "HIT_BEFORE_S", "Event", "Metrics", "chance_tpr",
           "score"]

HIT_AFTER_S = 0.5
"""A detection earlier than onset + 0.5 s is too early to be a response [s]."""
HIT_BEFORE_S = 3.0
"""Detections up to duration + 3 s after onset still count (the beta rebound) [s]."""
DEFAULT_EVENT_S = 3.0
"""Duration of an event whose annotation gives none [s] (``contracts.md``)."""


@dataclass(frozen=True)
class Event:
    """A target event: onset and duration [s]."""

    onset_s: float
    duration_s: float = DEFAULT_EVENT_S

    @property
    def window(self) -> tuple[float, float]:
        """The hit window [s]."""
        return (self.onset_s + HIT_AFTER_S, self.onset_s + self.duration_s + HIT_BEFORE_S)


@dataclass(frozen=True)
class Metrics:
    """Scores of one set of detections."""

    tpr: float
    fp_per_min: float
    median_latency_s: float | None
    hits: int
    n_events: int
    false_positives: int
    minutes_outside: float

    def as_dict(self) -> dict[str, float | int | None]:
        """JSON-ready mapping (``tpr``, ``fp_per_min``, ``median_latency_s`` first)."""
        return {"tpr": self.tpr, "fp_per_min": self.fp_per_min,
                "median_latency_s": self.median_latency_s, "hits": self.hits,
                "n_events": self.n_events, "false_positives": self.false_positives,
                "minutes_outside": self.minutes_outside}


def score(detections_s: Sequence[float], events: Sequence[Event], duration_s: float,
          start_s: float = 0.0) -> Metrics:
    """Score detections against events over the span ``[start_s, start_s + duration_s]``.

    Parameters
    ----------
    detections_s : sequence of float
        Detection times [s].
    events : sequence of Event
        Target events.
    duration_s : float
        Length of the scored span [s].
    start_s : float
        Start of the scored span [s].

    Returns
    -------
    Metrics
    """
    windows = sorted(e.window for e in events)
    onsets = [e.onset_s for e in sorted(events, key=lambda e: e.window)]
    hit = [False] * len(windows)
    latencies: list[float] = []
    fp = 0
    for d in sorted(detections_s):
        inside = [i for i, (a, b) in enumerate(windows) if a <= d <= b]
        if not inside:
            fp += 1
            continue
        free = [i for i in inside if not hit[i]]
        if free:
            hit[free[0]] = True
            latencies.append(d - onsets[free[0]])
    outside_s = duration_s - _covered_s(windows, start_s, start_s + duration_s)
    minutes = max(outside_s, 1e-9) / 60.0
    n = len(windows)
    return Metrics(tpr=(sum(hit) / n) if n else 0.0, fp_per_min=fp / minutes,
                   median_latency_s=float(statistics.median(latencies)) if latencies else None,
                   hits=sum(hit), n_events=n, false_positives=fp, minutes_outside=minutes)


def _covered_s(windows: Sequence[tuple[float, float]], lo: float, hi: float) -> float:
    """Length of the union of the windows clipped to [lo, hi] [s]."""
    total, cur_a, cur_b = 0.0, None, None
    for a, b in sorted((max(a, lo), min(b, hi)) for a, b in windows):
        if b <= a:
            continue
        if cur_b is None or a > cur_b:
            if cur_b is not None and cur_a is not None:
                total += cur_b - cur_a
            cur_a, cur_b = a, b
        else:
            cur_b = max(cur_b, b)
    if cur_a is not None and cur_b is not None:
        total += cur_b - cur_a
    return total


def chance_tpr(detections_s: Sequence[float], events: Sequence[Event], duration_s: float,
               seed: int = 0, n_shuffles: int = 200) -> float:
    """Mean TPR of the same detections against the events placed at random times (chance).

    Parameters
    ----------
    detections_s : sequence of float
        Detection times [s].
    events : sequence of Event
        The true events (onset and duration [s]).
    duration_s : float
        Length of the recording [s].
    seed : int
        Seed of the shuffles.
    n_shuffles : int
        How many random placements to average.

    Returns
    -------
    float
        The TPR expected by chance with these detections, in [0, 1].
    """
    if not events:
        return 0.0
    rng = np.random.default_rng(seed)
    tprs = []
    for _ in range(n_shuffles):
        onsets = rng.uniform(0, max(duration_s - 8.0, 1.0), len(events))
        tprs.append(score(detections_s, [Event(float(o), e.duration_s) for o, e in
                                         zip(onsets, events, strict=True)], duration_s).tpr)
    return float(np.mean(tprs))
