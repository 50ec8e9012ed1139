"""Policies side by side on the same episodes, with the time of every decision.

``python -m training.value compare`` plays each policy on the same episodes of a training
distribution (the draws of seed ``--seed``: validation episodes for choosing settings without
touching a held-out set), of a scenario or of a held-out set's members, and prints per policy
the observed %, the first detection time (censored at the episode's end), the mean joint P_D and
the median time of one ``act`` call (the thread's CPU time, what a quiet machine would show, and
the wall clock), and each policy's observed % minus the first one's, paired by episode, with a
95 % bootstrap interval. A policy spec is anything ``baselines.evaluate --policy`` takes, with an
optional ``@H`` suffix for a planner's horizon (``auction@4``).
"""

from __future__ import annotations

import csv
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from baselines.evaluate import run_episode
from baselines.metrics import confidence_interval, episode_metrics, restricted_first_detection_s
from baselines.policies import Actions, BasePolicy, Observations, PlannerOptions, Policy, make_policy
from tracking_env.env import UrbanTrackingEnv


class TimedPolicy(BasePolicy):
    """A policy whose every ``act`` call is timed: :attr:`cpu_s` and :attr:`wall_s` (s)."""

    def __init__(self, policy: Policy) -> None:
        super().__init__(getattr(policy, "env", None))
        self.policy = policy
        self.cpu_s: list[float] = []
        self.wall_s: list[float] = []

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(seed)

    def act(self, observations: Observations) -> Actions:
        cpu, wall = time.thread_time(), time.perf_counter()
        actions = self.policy.act(observations)
        self.cpu_s.append(time.thread_time() - cpu)
        self.wall_s.append(time.perf_counter() - wall)
        return actions


def parse_spec(spec: str) -> tuple[str, int | None]:
    """A policy spec and its ``@H`` horizon (None without one).

    Raises:
        ValueError: a horizon that is not an integer >= 1.
    """
    head, sep, tail = spec.rpartition("@")
    if not sep or not tail.isdigit():
        return spec, None
    if int(tail) < 1:
        raise ValueError(f"policy {spec!r}: the horizon after '@' must be at least 1")
    return head, int(tail)


def build(spec: str, env: UrbanTrackingEnv) -> Policy:
    """The policy of a spec (see :func:`parse_spec`) on ``env``."""
    name, horizon = parse_spec(spec)
    return make_policy(name, env, **PlannerOptions(horizon).for_policy(name))


def episodes(
    distribution: str | None,
    scenario: str | None,
    count: int,
    seed: int,
    n_uav: int,
    n_ugv: int,
    overrides: dict[str, Any] | None = None,
) -> Iterator[tuple[UrbanTrackingEnv, int]]:
    """``count`` (env, episode seed) pairs: a training distribution's draws from ``seed``, a
    scenario's seeds ``seed, seed + 1, …``, or a held-out set's members in turn with those seeds;
    ``overrides`` (nested config fields) change a scenario's or a held-out member's config."""
    from tracking_env.config import make_config
    from tracking_env.distributions import HELDOUT, check_not_held_out, heldout_configs
    from tracking_env.distributions import distribution as get_distribution

    if distribution is not None:
        rng = np.random.default_rng(seed)
        for _ in range(count):
            config, _ = get_distribution(distribution).draw(rng, n_uav, n_ugv)
            env = UrbanTrackingEnv(config=config)
            check_not_held_out(env.world.city)
            yield env, int(rng.integers(2**31))
        return
    assert scenario is not None
    if scenario in HELDOUT:
        members = heldout_configs(scenario, {"n_uav": n_uav, "n_ugv": n_ugv, **(overrides or {})})
        for k in range(count):
            yield UrbanTrackingEnv(config=members[k % len(members)]), seed + k // len(members)
        return
    env = UrbanTrackingEnv(config=make_config(scenario, n_uav=n_uav, n_ugv=n_ugv, **(overrides or {})))
    for k in range(count):
        yield env, seed + k


@dataclass(frozen=True)
class Row:
    """One episode of one policy."""

    policy: str
    episode: int
    seed: int
    observed_percent: float
    first_detection_s: float
    mean_joint_pd: float
    decision_cpu_ms: float
    decision_wall_ms: float


def compare(
    specs: Sequence[str],
    distribution: str | None = None,
    scenario: str | None = None,
    count: int = 20,
    seed: int = 0,
    n_uav: int = 1,
    n_ugv: int = 1,
    overrides: dict[str, Any] | None = None,
) -> tuple[list[Row], list[float], list[float]]:
    """Play every policy of ``specs`` on the same ``count`` episodes (see :func:`episodes`); the
    per-episode rows and, per policy in order, the median of all its decisions' CPU and wall
    times (ms)."""
    rows: list[Row] = []
    cpu: dict[str, list[float]] = {spec: [] for spec in specs}
    wall: dict[str, list[float]] = {spec: [] for spec in specs}
    for k, (env, episode_seed) in enumerate(
        episodes(distribution, scenario, count, seed, n_uav, n_ugv, overrides)
    ):
        for spec in specs:
            policy = TimedPolicy(build(spec, env))
            record = run_episode(env, policy, episode_seed)
            metrics = episode_metrics(record)
            first = restricted_first_detection_s(record.first_detection_s, record.duration_s)
            cpu[spec] += [1e3 * t for t in policy.cpu_s]
            wall[spec] += [1e3 * t for t in policy.wall_s]
            rows.append(
                Row(
                    spec,
                    k,
                    episode_seed,
                    100.0 - float(metrics["rho_percent"]),
                    first,
                    float(np.mean(record.joint_pd)),
                    float(np.median(policy.cpu_s)) * 1e3,
                    float(np.median(policy.wall_s)) * 1e3,
                )
            )
    return rows, [float(np.median(cpu[s])) for s in specs], [float(np.median(wall[s])) for s in specs]


def table(
    rows: Sequence[Row], specs: Sequence[str], cpu_ms: Sequence[float], wall_ms: Sequence[float]
) -> str:
    """The per-policy summary of :func:`compare` as text."""
    base = np.array([r.observed_percent for r in rows if r.policy == specs[0]])
    lines = [
        f"{'policy':<44} {'observed %':>10} {'vs first (95 % CI)':>22} {'T_s cens':>8} "
        f"{'joint P_D':>9} {'ms cpu':>7} {'ms wall':>7}"
    ]
    for spec, cpu, wall in zip(specs, cpu_ms, wall_ms, strict=True):
        mine = [r for r in rows if r.policy == spec]
        observed = np.array([r.observed_percent for r in mine])
        difference = observed - base
        low, high = confidence_interval(difference.tolist()) if spec != specs[0] else (0.0, 0.0)
        paired = f"{difference.mean():+.1f} ({low:+.1f} to {high:+.1f})"
        lines.append(
            f"{spec:<44} {observed.mean():>10.1f} {paired:>22} "
            f"{np.mean([r.first_detection_s for r in mine]):>8.1f} "
            f"{np.mean([r.mean_joint_pd for r in mine]):>9.3f} {cpu:>7.2f} {wall:>7.2f}"
        )
    return "\n".join(lines)


def write_rows(rows: Sequence[Row], path: Path) -> None:
    """The per-episode rows as CSV."""
    fields = list(Row.__dataclass_fields__)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(fields)
        for row in rows:
            writer.writerow([getattr(row, f) for f in fields])
