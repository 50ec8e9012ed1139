"""Episodes of observation-only policies played on the batched worlds of one vector env.

A policy that acts on its observations alone (it says so with ``observation_only = True``:
``random``, ``learned:PATH``; not the planners, which read the env's own state through
``env.team_knowledge()``) can play B episodes at once:
world b of :class:`tracking_env.VectorTrackingEnv` reset with seed ``s_b`` is, bit for bit, the
parallel env reset with ``s_b`` under the same actions, and each world's policy is its own copy
(reset with the world's seed, so its random stream is the per-episode path's) acting on that
world's observations. So :func:`run_episodes` gives exactly the records of
:func:`baselines.evaluate.run_episode` over the same seeds, in one kernel call per step for all
worlds instead of one env step per episode.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from baselines.metrics import EpisodeRecord
from tracking_env.policies import Policy, observation_only
from tracking_env.vector import VectorTrackingEnv


def can_batch(policy: Policy) -> bool:
    """Whether ``policy`` acts on observations alone (:func:`tracking_env.policies.observation_only`)."""
    return observation_only(policy)


def run_episodes(venv: VectorTrackingEnv, policy: Policy, seeds: Sequence[int]) -> list[EpisodeRecord]:
    """Play one episode per seed, world b with ``seeds[b]``, to its end; the records in seed order.

    Args:
        venv: a vector env of ``len(seeds)`` worlds of the config to evaluate.
        policy: an observation-only policy (:func:`can_batch`) built for that config; each world
            acts with a shallow copy of it, reset with the world's seed.
        seeds: one episode seed per world.

    Raises:
        ValueError: as many seeds as worlds are needed, and a policy that can be batched.
    """
    if len(seeds) != venv.num_envs:
        raise ValueError(f"{len(seeds)} seeds for {venv.num_envs} worlds: give one seed per world")
    if not can_batch(policy):
        raise ValueError(f"{type(policy).__name__} reads the env's state, so it plays one episode at a time")
    agents = list(venv.possible_agents)
    n_actions = [venv.single_action_spaces[agent].n for agent in agents]
    worlds = [copy.copy(policy) for _ in seeds]
    observations, _ = venv.reset(seed=[int(s) for s in seeds])
    for world, seed in zip(worlds, seeds, strict=True):
        world.reset(int(seed))
    steps: list[list[tuple[bool, bool, float, list[float], int, int]]] = [[] for _ in seeds]
    first: list[float | None] = [None] * len(seeds)
    live = np.ones(len(seeds), dtype=bool)
    actions = np.zeros((len(seeds), len(agents)), dtype=np.int64)
    while live.any():
        actions[:] = 0
        for b in np.flatnonzero(live).tolist():
            chosen = worlds[b].act(_world_observations(observations, b, agents, n_actions))
            actions[b] = [chosen[agent] for agent in agents]
        observations, _, terminations, truncations, infos = venv.step(actions)
        counted = "messages" in infos
        for b in np.flatnonzero(live).tolist():
            steps[b].append(
                (
                    bool(infos["observed"][b]),
                    bool(infos["detected"][b].any()),
                    float(infos["joint_pd"][b]),
                    infos["expected_pd"][b].tolist(),
                    int(infos["messages"][b]) if counted else 0,
                    int(infos["message_bytes"][b]) if counted else 0,
                )
            )
            time = float(infos["first_detection_s"][b])
            first[b] = time if math.isfinite(time) else None
            if terminations[b].any() or truncations[b].any():
                live[b] = False
    counted = venv.config.comms.limited
    return [
        _record(venv.config.dt_s, rows, time, tuple(agents), counted)
        for rows, time in zip(steps, first, strict=True)
    ]


def _world_observations(observations: Any, b: int, agents: list[str], n_actions: list[int]) -> dict[str, Any]:
    """World ``b``'s observation of every agent, as the parallel env gives it (masks unpadded)."""
    if not isinstance(observations, dict):  # "flat": (B, N, L), each row the agent's own
        return {agent: observations[b, i] for i, agent in enumerate(agents)}
    return {
        agent: {
            key: value[b, i, : n_actions[i]] if key == "action_mask" else value[b, i]
            for key, value in observations.items()
        }
        for i, agent in enumerate(agents)
    }


def _record(
    dt_s: float,
    rows: list[tuple[bool, bool, float, list[float], int, int]],
    first: float | None,
    agents: tuple[str, ...],
    counted: bool,
) -> EpisodeRecord:
    """The :class:`EpisodeRecord` of one world's per-step rows (observed, detected, joint P_D,
    per-vehicle P_D, messages, bytes; the message counts kept when ``counted``)."""
    return EpisodeRecord(
        dt_s=dt_s,
        observed=np.array([r[0] for r in rows], dtype=bool),
        detected=np.array([r[1] for r in rows], dtype=bool),
        joint_pd=np.array([r[2] for r in rows]),
        vehicle_pd=np.array([r[3] for r in rows]).reshape(len(rows), len(agents)),
        first_detection_s=first,
        agents=agents,
        messages=np.array([r[4] for r in rows], dtype=np.int64) if counted else None,
        message_bytes=np.array([r[5] for r in rows], dtype=np.int64) if counted else None,
    )
