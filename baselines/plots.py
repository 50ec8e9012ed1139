"""The evaluation's figures (matplotlib, no display needed) and the episode GIF."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from baselines.metrics import EpisodeRecord
from tracking_env.config import SCENARIOS, Config

if TYPE_CHECKING:
    from baselines.policies import PlannerOptions, Policy
    from tracking_env.env import UrbanTrackingEnv


def returns_plot(record: EpisodeRecord, path: Path, title: str = "") -> None:
    """Fig. 8 style: each vehicle's and the team's probability of detection over one episode,
    with the means before and after the first detection as horizontal lines."""
    times = record.times_s
    fig, ax = plt.subplots(figsize=(8, 4))
    series = [(agent, record.vehicle_pd[:, i]) for i, agent in enumerate(record.agents)]
    series.append(("joint", record.joint_pd))
    first = record.first_detection_s
    for label, values in series:
        (line,) = ax.plot(times, values, label=label, lw=1.2)
        if first is not None:
            before, after = times < first, times >= first
            for mask in (before, after):
                if mask.any():
                    ax.hlines(
                        values[mask].mean(),
                        times[mask][0],
                        times[mask][-1],
                        colors=line.get_color(),
                        ls="--",
                        lw=1,
                    )
    if first is not None:
        ax.axvspan(0, first, color="tab:green", alpha=0.12, label=f"search (first detection {first:.0f} s)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("probability of detection under the belief")
    ax.set_ylim(0, 1.02)
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def observed_plot(groups: Sequence[dict], path: Path, window_s: float = 20.0) -> None:
    """Figs. 9/12 style: observed % per window against time, mean and 95 % band per group."""
    fig, ax = plt.subplots(figsize=(8, 4))
    for group in groups:
        stats = group["observed_percent_per_window"]
        mean = np.asarray(stats["mean"], dtype=float)
        if mean.size == 0:
            continue
        centres = window_s * (np.arange(mean.size) + 0.5)
        label = f"{group['scenario']} {group['policy']}"
        if group["sweep_value"] is not None:
            label += f" ({group['sweep_value']:g})"
        (line,) = ax.plot(centres, mean, label=label)
        ax.fill_between(centres, stats["ci95_low"], stats["ci95_high"], color=line.get_color(), alpha=0.2)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"target observed (% of each {window_s:g} s)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def sweep_plot(groups: Sequence[dict], path: Path) -> None:
    """Figs. 13/14 style against the swept parameter, with 95 % intervals: T_s both ways (left:
    the mean over the detected runs, solid, and the restricted mean with censored runs counted at
    the episode length, dashed) and ρ (right)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    keys = sorted({(g["scenario"], g["policy"]) for g in groups if g["sweep_value"] is not None})
    series = (
        (0, "first_detection_s", "-", "o", "mean over detected runs"),
        (0, "first_detection_restricted_s", "--", "s", "restricted mean, censored at run length"),
        (1, "rho_percent", "-", "o", ""),
    )
    for scenario, policy in keys:
        members = sorted(
            (g for g in groups if (g["scenario"], g["policy"]) == (scenario, policy)),
            key=lambda g: g["sweep_value"],
        )
        x = np.array([g["sweep_value"] for g in members], dtype=float)
        color = None
        for axis, metric, style, marker, what in series:
            mean = np.array([g[metric]["mean"] for g in members], dtype=float)
            low = np.array([g[metric]["ci95_low"] for g in members], dtype=float)
            high = np.array([g[metric]["ci95_high"] for g in members], dtype=float)
            bars = axes[axis].errorbar(
                x,
                mean,
                yerr=[mean - low, high - mean],
                marker=marker,
                ls=style,
                capsize=3,
                color=color,
                label=f"{scenario} {policy}" + (f": {what}" if what else ""),
            )
            color = bars.lines[0].get_color()
    path_name = SCENARIOS[keys[0][0]].sweep_path if keys else ""
    axes[0].set_ylabel("first detection T_s (s)")
    axes[0].set_title("T_s: detected runs (solid), restricted mean (dashed)", fontsize=9)
    axes[1].set_ylabel("ρ: target not observed (%)")
    for ax in axes:
        ax.set_xlabel(path_name or "sweep value")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


class EpisodeGif(NamedTuple):
    """What :func:`episode_gif` wrote: the episode's seed, the GIF's frame count and the episode's
    first detection time (s; None when the target was never detected)."""

    seed: int
    frames: int
    first_detection_s: float | None


def episode_gif(
    config: Config,
    policy_spec: str,
    seed: int,
    path: Path,
    size_px: int = 480,
    planner: PlannerOptions | None = None,
    max_frames: int = 300,
    showcase_s: tuple[float, float] | None = (20.0, 80.0),
    showcase_tries: int = 20,
) -> EpisodeGif:
    """Render one episode of a policy (planners with the options ``planner``) to a GIF at ``path``.

    The episode: with ``showcase_s = (low, high)`` (s), the first of the seeds ``seed``,
    ``seed + 1``, ... (at most ``showcase_tries`` of them) whose first detection comes at a time
    in [low, high], so that the GIF shows a search and then the tracking; each candidate is
    played without drawing, only until its first detection or ``high``. When none qualifies, or
    with ``showcase_s=None``, the episode of ``seed`` itself. The frames are ``size_px`` square,
    one every k steps with k the smallest step that keeps at most ``max_frames`` frames (the
    reset's and the last step's frames always included; every step of a 300 s episode, every
    other step of a 1000 s one), on one shared palette (see :func:`tracking_env.render.save_video`).

    Returns the seed shown, the frame count and the episode's first detection time.
    """
    from baselines.evaluate import build_policy
    from tracking_env.env import UrbanTrackingEnv
    from tracking_env.render import record_episode

    if isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 2:
        raise ValueError(f"max_frames={max_frames!r} must be an integer >= 2")
    if showcase_s is not None and not 0.0 <= showcase_s[0] <= showcase_s[1]:
        raise ValueError(f"showcase_s={showcase_s!r} must be (low, high) seconds with 0 <= low <= high")
    env = UrbanTrackingEnv(config=config.replace(render={"size_px": size_px}), render_mode="rgb_array")
    try:
        policy = build_policy(policy_spec, env, planner)
        shown = seed
        if showcase_s is not None:
            low, high = showcase_s
            for candidate in range(seed, seed + max(1, showcase_tries)):
                first = _first_detection_s(env, policy, candidate, high)
                if first is not None and low <= first <= high:
                    shown = candidate
                    break
        frame_step = max(1, math.ceil(env.config.max_steps / (max_frames - 1)))
        policy.reset(shown)
        frames = record_episode(env, policy.act, path, seed=shown, frame_step=frame_step)
        return EpisodeGif(shown, frames, _first_detection_of(env))
    finally:
        env.close()


def _first_detection_of(env: UrbanTrackingEnv) -> float | None:
    """The first detection time (s) of the env's current episode so far, None before it."""
    step = env.world_state.first_detection_step
    return None if step < 0 else step * env.config.dt_s


def _first_detection_s(env: UrbanTrackingEnv, policy: Policy, seed: int, until_s: float) -> float | None:
    """Play the episode of ``seed`` (env and policy reset with it) without drawing until its first
    detection or ``until_s`` seconds; the first detection time (s), None if none by then."""
    observations, _ = env.reset(seed=seed)
    policy.reset(seed)
    while (
        _first_detection_of(env) is None and env.agents and env.world_state.step * env.config.dt_s < until_s
    ):
        observations, *_ = env.step(policy.act(observations))
    return _first_detection_of(env)
