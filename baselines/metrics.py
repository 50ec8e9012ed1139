"""The paper's metrics (Section V) from one episode's per-step record, and their summaries.

- T_s: time of the first detection the filter used, i.e. the start of tracking (s); an episode
  without one is *censored* at its length. Two means are reported side by side: over the detected
  runs only, and the restricted mean over every run with a censored run counted at its length
  (the mean of min(T_s, episode length); censoring happens only at the end of a run, so this is
  also the area under the Kaplan-Meier curve up to the episode length).
- ρ: percentage of time the target is not observed by any vehicle (out of every footprint or
  occluded), over the whole run and over the time from the first detection on.
- observed % per window: the percentage of samples in each ``window_s`` (20 s) window in which
  the target is observed (Figs. 9, 12).
- returns: the joint and per-vehicle probability of detection under the belief, per step (Fig. 8).
- messages (under a limited ``comms.model``): the sends and bytes per step, the measurements the
  env exchanged and the messages the policy sent (the auction's bids and plans).

Samples are taken after every env step, at t = dt, 2 dt, …, T; sample k (1-based) belongs to the
window ``(k - 1) * dt // window_s``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Window of the observed-% curves (s): the paper's Figs. 9 and 12 evaluate "per 20 seconds".
DEFAULT_WINDOW_S: float = 20.0


@dataclass(frozen=True)
class EpisodeRecord:
    """What one episode produced, per step.

    Attributes:
        dt_s: step length (s).
        observed: (T,) bool, the target observed by some vehicle after each step.
        detected: (T,) bool, some vehicle drew a detection at that step.
        joint_pd: (T,) the team's probability of detection under the belief.
        vehicle_pd: (T, N) each vehicle's own probability of detection under the belief.
        first_detection_s: time of the first detection (reset included), None if none.
        agents: the N agent names.
        messages: under a limited ``comms.model``, (T,) int64 the messages (sends) of each step:
            the env's measurements and the policy's own; else None.
        message_bytes: their (T,) int64 bytes, or None.
    """

    dt_s: float
    observed: np.ndarray
    detected: np.ndarray
    joint_pd: np.ndarray
    vehicle_pd: np.ndarray
    first_detection_s: float | None
    agents: tuple[str, ...]
    messages: np.ndarray | None = None
    message_bytes: np.ndarray | None = None

    @property
    def duration_s(self) -> float:
        return len(self.observed) * self.dt_s

    @property
    def times_s(self) -> np.ndarray:
        """(T,) sample times dt, 2 dt, …, T (s)."""
        return self.dt_s * np.arange(1, len(self.observed) + 1)


def not_observed_percent(record: EpisodeRecord) -> float:
    """ρ over the whole run (%)."""
    return 100.0 * float(np.mean(~record.observed))


def not_observed_after_detection_percent(record: EpisodeRecord) -> float:
    """ρ over the samples at or after the first detection (%); NaN when censored or none left."""
    if record.first_detection_s is None:
        return math.nan
    after = record.times_s >= record.first_detection_s
    return 100.0 * float(np.mean(~record.observed[after])) if after.any() else math.nan


def observed_percent_per_window(record: EpisodeRecord, window_s: float = DEFAULT_WINDOW_S) -> np.ndarray:
    """(W,) percentage of observed samples in each complete window of ``window_s`` seconds.

    W = floor(duration / window_s); sample k (1-based) falls in window floor((k - 1) dt / window_s).
    """
    n_windows = int(record.duration_s // window_s + 1e-9)
    if n_windows == 0:
        return np.zeros(0)
    window = np.floor((record.times_s - record.dt_s) / window_s + 1e-9).astype(np.int64)
    inside = window < n_windows
    counts = np.bincount(window[inside], minlength=n_windows)
    hits = np.bincount(window[inside], weights=record.observed[inside].astype(float), minlength=n_windows)
    return 100.0 * hits / np.maximum(counts, 1)


def episode_metrics(record: EpisodeRecord, window_s: float = DEFAULT_WINDOW_S) -> dict[str, object]:
    """The scalar metrics of one episode and its per-window observed %; with message counts, also
    the mean messages and bytes per step."""
    metrics: dict[str, object] = {
        "first_detection_s": record.first_detection_s,
        "censored": record.first_detection_s is None,
        "detected": int(record.first_detection_s is not None),
        "duration_s": record.duration_s,
        "rho_percent": not_observed_percent(record),
        "rho_after_detection_percent": not_observed_after_detection_percent(record),
        "mean_joint_pd": float(np.mean(record.joint_pd)),
    }
    if record.messages is not None and record.message_bytes is not None:
        metrics["messages_per_step"] = float(np.mean(record.messages))
        metrics["bytes_per_step"] = float(np.mean(record.message_bytes))
    metrics["observed_percent_per_window"] = observed_percent_per_window(record, window_s).tolist()
    return metrics


def confidence_interval(values: Sequence[float], level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (2,000 resamples, seeded); NaN when empty."""
    data = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=float)
    if data.size == 0:
        return (math.nan, math.nan)
    if data.size == 1:
        return (float(data[0]), float(data[0]))
    rng = np.random.default_rng(seed)
    means = data[rng.integers(0, data.size, size=(2000, data.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return (float(lo), float(hi))


def describe(values: Sequence[float | None]) -> dict[str, float | int]:
    """Mean, median, 95 % bootstrap interval and count of the finite values."""
    data = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    lo, hi = confidence_interval(data)
    return {
        "n": len(data),
        "mean": float(np.mean(data)) if data else math.nan,
        "median": float(np.median(data)) if data else math.nan,
        "ci95_low": lo,
        "ci95_high": hi,
    }


def restricted_first_detection_s(first_detection_s: float | None, duration_s: float) -> float:
    """T_s of one run for the restricted mean (s): the detection time, or the run's length when
    censored (``None``)."""
    return (
        float(duration_s) if first_detection_s is None else min(float(first_detection_s), float(duration_s))
    )


def summarize(rows: Sequence[dict[str, object]]) -> dict[str, object]:
    """Summary of a group of episodes' metrics (see :func:`episode_metrics`).

    ``first_detection_s`` is over the detected runs only (``n`` of them); ``censored_runs`` counts
    the others; ``first_detection_restricted_s`` is over every run, a censored one counted at its
    length (``restricted_to_s``: the longest run length, the restriction time).
    """
    detections = [r["first_detection_s"] for r in rows]
    restricted = [restricted_first_detection_s(r["first_detection_s"], r["duration_s"]) for r in rows]
    windows = [np.asarray(r["observed_percent_per_window"], dtype=float) for r in rows]
    width = min((len(w) for w in windows), default=0)
    stacked = np.stack([w[:width] for w in windows]) if windows and width else np.zeros((0, 0))
    per_window = [describe(stacked[:, k].tolist()) for k in range(width)]
    messages = {
        key: describe([r[key] for r in rows])
        for key in ("messages_per_step", "bytes_per_step")
        if rows and all(key in r for r in rows)
    }
    return {
        **messages,
        "episodes": len(rows),
        "detected_fraction": float(np.mean([d is not None for d in detections])) if rows else math.nan,
        "censored_runs": sum(d is None for d in detections),
        "first_detection_s": describe(detections),
        "first_detection_restricted_s": {
            **describe(restricted),
            "restricted_to_s": max((float(r["duration_s"]) for r in rows), default=math.nan),
        },
        "rho_percent": describe([r["rho_percent"] for r in rows]),
        "rho_after_detection_percent": describe([r["rho_after_detection_percent"] for r in rows]),
        "mean_joint_pd": describe([r["mean_joint_pd"] for r in rows]),
        "observed_percent_per_window": {
            "mean": [w["mean"] for w in per_window],
            "ci95_low": [w["ci95_low"] for w in per_window],
            "ci95_high": [w["ci95_high"] for w in per_window],
        },
    }
