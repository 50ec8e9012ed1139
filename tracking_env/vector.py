"""The vector face: B worlds stepped at once by the batch-first core, as arrays ``(B, N, ...)``.

:func:`tracking_env.vector_env` builds a :class:`VectorTrackingEnv`; its docstring is this
face's documentation page.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from tracking_env.buffers import Recycler
from tracking_env.env import UrbanTrackingEnv, _parse_starts, comms_infos
from tracking_env.observations import MAP_CHANNELS, VECTOR_FIELDS, ObservationBuilder
from tracking_env.world import Batch, BatchEvents, Streams, merge, overwrite

#: The largest share of the machine's physical memory a vector env may plan to use.
MEMORY_SHARE = 0.8


class VectorTrackingEnv:
    """B independent tracking worlds, stepped together; world b is ``parallel_env()`` seeded s + b.

    ## Arguments

    ``vector_env(num_envs=B, scenario="fig6", config=None, max_cycles=None, copy=True,
    observation="dict", **overrides)``: the keyword arguments of
    :func:`tracking_env.parallel_env` (scenarios, ``config``, ``max_cycles``, ``observation``, any
    config override) and ``num_envs`` >= 1. The observation format defaults to "dict" here (the
    parts as separate batched arrays, what array code reads), where the parallel env's default is
    "flat" (one Box, what the MARL libraries' PettingZoo wrappers read); either face gives any format. ``render_mode`` must be None. With ``copy=False`` the
    ``map`` and ``vector`` observations of the "dict" format are written into the same arrays
    every step (Gymnasium's ``copy`` flag): faster, but a kept observation changes at the next
    step.

    ## Agents, spaces

    ``possible_agents`` as the parallel env; arrays carry agents in that order on axis 1.
    ``single_observation_space`` is the parallel env's shared space of one agent (in the chosen
    format); ``observation_space`` the batched one. "dict": a ``Dict`` of ``map`` (B, N, 8, rows,
    cols) float32, ``vector`` (B, N, 11) float32, ``action_mask`` (B, N, A) int8 (A the largest
    action count; shorter action sets are padded with 0). "image": the same with ``map`` uint8,
    round(255 v). "flat": one float32 ``Box`` (B, N, A + 8 rows cols + 11), each agent's row the
    parallel env's flat observation (mask, map, vector; it needs every agent to have the same
    action count). World b's agent i is, bit for bit, what the parallel env gives in that format
    (``parallel_env(observation=...)`` of the same name).
    ``action_space`` is ``MultiDiscrete`` of shape (B, N).

    ## reset(seed=None, options=None) -> (observations, infos)

    ``seed`` an integer >= 0 seeds world b with ``seed + b`` (Gymnasium's vector convention), a
    list of B integers (or None) seeds each world; None continues each world's own seed stream. ``options={"starts": {...}}`` places the
    vehicles of every world as in the parallel env.

    ## step(actions) -> (observations, rewards, terminations, truncations, infos)

    ``actions`` an integer array (B, N). Rewards (B, N) float32 (the team's reward repeated per
    agent), terminations and truncations (B, N) bool, infos a dict of arrays over worlds:

    | key | shape | meaning |
    | --- | --- | --- |
    | time_s | (B,) float64 | time since the world's reset |
    | target_position | (B, 2) float64 | the true target (north, east m) |
    | observed | (B,) bool | some camera has the target in view |
    | observed_by, detected, blocked | (B, N) bool | per agent, as the parallel env's infos |
    | p_detect, expected_pd | (B, N) float64 | per agent |
    | joint_pd | (B,) float64 | the team's probability of detection |
    | first_detection_s | (B,) float64 | time of the first detection, +inf before it |
    | belief_recovered | (B,) bool | the update fell back |
    | action_mask | (B, N, A) int8 | the legal actions (as in the observations) |

    Under a limited ``comms.model`` also ``links``, ``heard`` (B, N, N) bool, ``heard_age_s``
    (B, N, N) float64, ``groups`` (B, N) int64, ``messages`` and ``message_bytes`` (B,) int64, as
    the parallel env's (see its Infos).

    Every world always has every key, so Gymnasium's ``_key`` masks are not needed.

    ## Autoreset

    Gymnasium's ``AutoresetMode.NEXT_STEP``: a world whose episode ended (terminated or
    truncated) in one step is reset by the next ``step``, which ignores that world's actions
    and returns the new episode's first observation and infos, rewards 0 and terminations and
    truncations False. The new episode draws from the world's own seed stream: after
    ``reset(seed=s)``, world b's second episode is that of ``parallel_env()`` after
    ``reset(seed=s + b)`` and a second ``reset()`` without a seed. A long run never stops.
    ``reset_worlds(worlds)`` resets worlds at once instead (for callers that reset in the same
    step, as stable-baselines3 does): ``worlds`` integer indices in [0, B), or a boolean mask
    of length B (Gymnasium's convention), nothing else.

    ## Errors

    Actions of the wrong shape or type, or outside an agent's range, raise a ``ValueError``
    naming the world and the agent, and change nothing; a masked UGV move keeps the vehicle in
    place (``blocked``), as in the parallel env. ``num_envs`` below 1, or worlds whose buffers
    would not fit in the machine's memory, fail at construction with the figure.
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "urban_tracking_vector_v0", "autoreset_mode": "NextStep"}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | None = "fig6",
        config: Any = None,
        render_mode: str | None = None,
        max_cycles: int | None = None,
        copy: bool = True,
        observation: str = "dict",
        **overrides: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} is not allowed: expected an integer >= 1")
        if render_mode is not None:
            raise ValueError(
                f"render_mode={render_mode!r} is not allowed: the vector env renders nothing (None)"
            )
        single = UrbanTrackingEnv(
            scenario=scenario, config=config, max_cycles=max_cycles, observation=observation, **overrides
        )
        self.observation_format = single.observation_format
        self.config = single.config
        self.world = single.world
        self.num_envs = num_envs
        self.copy = bool(copy)
        self.possible_agents = list(single.possible_agents)
        self.agents = list(self.possible_agents)
        grid = self.world.city.grid
        n = len(self.possible_agents)
        beliefs = n if self.config.comms.limited else 1
        self._check_memory(num_envs, n, grid.n_cells, self.world.belief.dtype.itemsize * beliefs)
        n_actions = [single.action_space(agent).n for agent in self.possible_agents]
        self._n_actions = np.array(n_actions, dtype=np.int64)
        width = max(n_actions)
        self.single_observation_space = single.observation_space(
            self.possible_agents[int(np.argmax(n_actions))]
        )
        self.single_action_spaces = {agent: single.action_space(agent) for agent in self.possible_agents}
        if self.observation_format == "flat" and len(set(n_actions)) > 1:
            raise ValueError(
                f"observation='flat' needs every agent to have the same action count, got "
                f"{dict(zip(self.possible_agents, n_actions, strict=True))}: use 'dict' or 'image'"
            )
        self.observation_space = _batched_space(self.single_observation_space, num_envs, n)
        if isinstance(self.observation_space, spaces.Dict):
            self.observation_space["action_mask"] = spaces.Box(0, 1, (num_envs, n, width), np.int8)
        self.action_space = spaces.MultiDiscrete(np.tile(self._n_actions, (num_envs, 1)))
        self._observe = ObservationBuilder(
            self.config, self.world.city, self.world.kinds, self.world.window_sizes
        )
        self._max_steps = self.config.max_steps
        self._roots = [np.random.SeedSequence() for _ in range(num_envs)]
        self._streams: list[Streams] = []
        self._batch: Batch | None = None
        self._events: BatchEvents | None = None
        self._ended = np.zeros(num_envs, dtype=bool)
        self._maps = np.empty((num_envs, n, len(MAP_CHANNELS), *grid.shape), dtype=np.float32)
        # The arrays a step returns, handed out again once nobody holds them (see
        # tracking_env.buffers): the beliefs, marginals and, with copy=True, observation maps.
        self._recycler = Recycler()
        self._vectors = np.empty((num_envs, n, len(VECTOR_FIELDS)), dtype=np.float32)
        single.close()

    @staticmethod
    def _check_memory(num_envs: int, n_agents: int, n_cells: int, belief_bytes: int) -> None:
        """Refuse a batch whose per-step buffers would not fit in the machine's memory
        (``belief_bytes``: bytes per belief entry of a world, 8 or 4, times N under a limited
        ``comms.model``)."""
        # Per world: 4 belief-sized buffers (state, posterior, the caller's last one, and a
        # margin for the filter's scratch), float64 P_D maps, float32 observation maps twice
        # (returned and written).
        per_world = (
            8 * n_cells * belief_bytes * 4 + n_agents * n_cells * (8 * 2 + 4 * 8 * 2) + 8 * n_cells * 4
        )
        need = num_envs * per_world
        try:
            total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):
            return
        if need > MEMORY_SHARE * total:
            raise ValueError(
                f"num_envs={num_envs} would need about {need / 2**30:.1f} GiB for its buffers "
                f"({per_world / 2**20:.2f} MiB per world), more than {MEMORY_SHARE:.0%} of this "
                f"machine's {total / 2**30:.1f} GiB: use fewer worlds"
            )

    # ------------------------------------------------------------------ episode
    def reset(
        self, seed: int | Sequence[int | None] | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Reset every world; observations and infos of arrays.

        ``seed``: an integer >= 0 seeds world b with ``seed + b``; a list of B integers or None
        seeds each world (as Gymnasium's vector envs); None continues every world's own seed
        stream. ``options`` apply to every world.
        """
        starts = _parse_starts(options, self.possible_agents, self.world.city.grid.half_extent_m)
        return self.reset_each(seed, [starts] * self.num_envs)

    def reset_each(
        self,
        seed: int | Sequence[int | None] | None,
        starts: Sequence[Mapping[str, Sequence[float]] | None],
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """:meth:`reset` with one parsed ``starts`` dict (agent -> pose) or None per world."""
        seeds = self._seeds(seed)
        for b, s in enumerate(seeds):
            if s is not None:
                self._roots[b] = np.random.SeedSequence(s)
        self._streams = [Streams.from_seed(root.spawn(1)[0]) for root in self._roots]
        self._batch, self._events = self.world.reset_batch(self._streams, list(starts))
        self._ended = np.zeros(self.num_envs, dtype=bool)
        return self._observations(), self._infos()

    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        """One seed or None per world, checked."""
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds: list[Any] = [int(seed) + b for b in range(self.num_envs)]
        elif isinstance(seed, Sequence) and len(seed) == self.num_envs:
            seeds = list(seed)
        else:
            raise ValueError(
                f"seed={seed!r} is not allowed: expected None, an integer >= 0 or a list of "
                f"{self.num_envs} integers >= 0 or None"
            )
        for b, s in enumerate(seeds):
            if s is not None and (isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0):
                raise ValueError(f"seed of world {b} is {s!r}: expected None or an integer >= 0")
        return [None if s is None else int(s) for s in seeds]

    def reset_worlds(
        self, worlds: Sequence[int] | Sequence[bool] | np.ndarray
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Reset the named worlds now, from their own seed streams (what the autoreset does at the
        next step), and return the observations and infos of every world.

        For callers that reset at once, as stable-baselines3's vector envs do.

        Args:
            worlds: integer indices in [0, B) (repeats allowed), or a boolean mask of length B
                (Gymnasium's convention), as a sequence or a one-dimensional array.

        Raises:
            ValueError: anything else (floats, strings, a mask of another length, a mix of
                booleans and integers, a scalar), naming the value; nothing is reset.
            IndexError: an index outside [0, B), naming it.
        """
        if self._batch is None:
            raise RuntimeError("call reset() before reset_worlds()")
        done = _world_indices(worlds, self.num_envs)
        for b in done.tolist():
            self._streams[b] = Streams.from_seed(self._roots[b].spawn(1)[0])
        fresh = self.world.reset_batch([self._streams[b] for b in done.tolist()])
        live = np.setdiff1d(np.arange(self.num_envs), done)
        parts = [(done, *fresh)]
        if live.size:
            assert self._events is not None
            parts.append((live, self._batch.take(live), self._events.take(live)))
        self._batch, self._events = merge(self.num_envs, parts)
        self._ended[done] = False
        return self._observations(), self._infos()

    def agent_infos(self, infos: Mapping[str, np.ndarray], b: int) -> dict[str, dict[str, Any]]:
        """World ``b`` of vector ``infos`` as the parallel env's infos: one dict per agent, the
        same keys, types and values (see :class:`~tracking_env.env.UrbanTrackingEnv`)."""
        scalars = {
            "time_s": float(infos["time_s"][b]),
            "observed": bool(infos["observed"][b]),
            "joint_pd": float(infos["joint_pd"][b]),
            "first_detection_s": float(infos["first_detection_s"][b]),
            "belief_recovered": bool(infos["belief_recovered"][b]),
        }
        arrays = {
            key: np.array(infos[key][b], dtype=dtype)
            for key, dtype in (
                ("target_position", np.float64),
                ("observed_by", bool),
                ("detected", bool),
                ("p_detect", np.float64),
                ("expected_pd", np.float64),
            )
        }
        if "links" in infos:
            scalars["messages"] = int(infos["messages"][b])
            scalars["message_bytes"] = int(infos["message_bytes"][b])
            arrays.update(
                {
                    key: np.array(infos[key][b], dtype=dtype)
                    for key, dtype in (
                        ("links", bool),
                        ("heard", bool),
                        ("heard_age_s", np.float64),
                        ("groups", np.int64),
                    )
                }
            )
        return {
            agent: {
                **scalars,
                **{key: value.copy() for key, value in arrays.items()},
                "blocked": bool(infos["blocked"][b, i]),
                "action_mask": np.array(infos["action_mask"][b, i, : self._n_actions[i]], dtype=np.int8),
            }
            for i, agent in enumerate(self.possible_agents)
        }

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Step every world with ``actions`` (B, N); ended worlds reset instead (see the class)."""
        if self._batch is None:
            raise RuntimeError("call reset() before step()")
        if isinstance(actions, list | tuple):
            actions = np.asarray(actions)
        checked = self.world.check_actions(actions, self.num_envs)
        ended = self._ended
        assert self._events is not None
        batch, events = self.world.step_batch(
            self._batch,
            checked,
            self._streams,
            self._events.action_masks,
            checked=True,
            empty=self._recycler.empty,
        )
        if ended.any():
            batch, events = self._reset_ended(batch, events, ended)
        self._batch, self._events = batch, events
        if self.config.reward == "joint_pd":
            reward = events.joint_pd
        else:
            reward = events.detected.any(axis=1).astype(np.float64)
        captured = self.world.captured(batch)
        truncated = (batch.step >= self._max_steps) & ~captured
        reward = np.where(ended, 0.0, reward)
        captured &= ~ended
        truncated &= ~ended
        self._ended = captured | truncated
        n = len(self.possible_agents)
        rewards = np.repeat(reward.astype(np.float32)[:, None], n, axis=1)
        terminations = np.repeat(captured[:, None], n, axis=1)
        truncations = np.repeat(truncated[:, None], n, axis=1)
        return self._observations(), rewards, terminations, truncations, self._infos()

    def _reset_ended(self, batch: Batch, events: BatchEvents, ended: np.ndarray) -> tuple[Batch, BatchEvents]:
        """The step's ``batch`` and ``events`` with the worlds whose episode had ended replaced by
        new episodes, from the worlds' own seed streams. (Those worlds were stepped on with the
        others, their step thrown away: cheaper than splitting the batch, and their streams are
        replaced.)"""
        assert self._batch is not None and self._events is not None
        done = np.flatnonzero(ended)
        for b in done.tolist():
            self._streams[b] = Streams.from_seed(self._roots[b].spawn(1)[0])
        fresh = self.world.reset_batch([self._streams[b] for b in done.tolist()])
        return overwrite(batch, events, done, fresh, (self._batch, self._events))

    # ------------------------------------------------------------------ views
    def _observations(self) -> dict[str, np.ndarray]:
        batch, events = self._batch, self._events
        assert batch is not None and events is not None
        positions = np.ascontiguousarray(batch.vehicles[:, :, :2])
        heard = self._observe.heard(batch, events)
        shape = (self.num_envs, len(self.possible_agents), len(MAP_CHANNELS), *self.world.city.grid.shape)
        maps = self._observe.maps(
            events.marginal,
            events.pd_corners,
            events.pd_windows,
            positions,
            self._recycler.empty(shape, np.float32) if self.copy else self._maps,
            in_place=not self.copy,
            heard=heard,
        )
        vectors = self._observe.vectors(
            batch.vehicles,
            batch.step,
            events.detected,
            None if self.copy else self._vectors,
            None if heard is None else heard.now,
        )
        masks = events.action_masks.astype(np.int8)
        if self.observation_format == "flat":
            # gymnasium.spaces.flatten's order (the Dict's sorted keys) and dtype, row by row.
            b, n = masks.shape[:2]
            parts = [masks, maps.reshape(b, n, -1), vectors]
            flat = self._recycler.empty((b, n, sum(part.shape[2] for part in parts)), np.float32)
            return np.concatenate(parts, axis=2, out=flat)
        if self.observation_format == "image":
            scaled = self._recycler.empty(maps.shape, np.float32)
            np.multiply(maps, np.float32(255.0), out=scaled)
            np.rint(scaled, out=scaled)
            maps = self._recycler.empty(maps.shape, np.uint8)
            np.copyto(maps, scaled, casting="unsafe")  # as astype(np.uint8)
        return {"map": maps, "vector": vectors, "action_mask": masks}

    def _infos(self) -> dict[str, np.ndarray]:
        batch, events = self._batch, self._events
        assert batch is not None and events is not None
        dt = self.config.dt_s
        first = batch.first_detection_step
        comms = comms_infos(batch, events, dt) or {}
        return {
            **comms,
            "time_s": batch.step * dt,
            "target_position": batch.target_position.copy(),
            "observed": events.observed.any(axis=1),
            "observed_by": events.observed.copy(),
            "detected": events.detected.copy(),
            "p_detect": events.p_detect.copy(),
            "expected_pd": events.expected_pd.copy(),
            "joint_pd": events.joint_pd.copy(),
            "first_detection_s": np.where(first < 0, np.inf, first * dt),
            "belief_recovered": events.recovered.copy(),
            "blocked": events.blocked.copy(),
            "action_mask": events.action_masks.astype(np.int8),
        }

    @property
    def started(self) -> bool:
        """Whether :meth:`reset` was called."""
        return self._batch is not None

    def copy_world_into(self, b: int, env: UrbanTrackingEnv) -> None:
        """Make the parallel ``env`` (of this config) hold world ``b``'s current episode: its
        state, events, streams and seed stream (shared, not copied), as if it had run it."""
        batch, events = self.batch, self._events
        assert events is not None
        index = np.array([b])
        env._seed_root = self._roots[b]
        env._streams = self._streams[b]
        env._hold(batch.take(index), events.take(index))
        env.agents = [] if self._ended[b] else list(self.possible_agents)

    @property
    def batch(self) -> Batch:
        """The current :class:`~tracking_env.world.Batch` of every world (read-only)."""
        if self._batch is None:
            raise RuntimeError("call reset() first")
        return self._batch

    def close(self) -> None:
        """Nothing to release (kept for the vector env API)."""


def _world_indices(worlds: Any, num_envs: int) -> np.ndarray:
    """The sorted distinct world indices (K,) int64 named by ``worlds``: integer indices in
    [0, ``num_envs``) or a boolean mask of length ``num_envs`` (see
    :meth:`VectorTrackingEnv.reset_worlds`, which documents the errors)."""
    expected = f"expected integer indices in [0, {num_envs - 1}] or a boolean mask of length {num_envs}"
    if isinstance(worlds, np.ndarray) and worlds.ndim != 1:
        raise ValueError(f"worlds={worlds!r:.200} is not one-dimensional: {expected}")
    if not isinstance(worlds, np.ndarray | Sequence) or isinstance(worlds, str | bytes):
        raise ValueError(f"worlds={worlds!r:.200} is not allowed: {expected}")
    items = worlds.tolist() if isinstance(worlds, np.ndarray) else list(worlds)
    if items and all(isinstance(x, bool | np.bool_) for x in items):
        if len(items) != num_envs:
            raise ValueError(f"worlds={worlds!r:.200} is a boolean mask of length {len(items)}: {expected}")
        return np.flatnonzero(np.array(items, dtype=bool)).astype(np.int64)
    if not all(isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_) for x in items):
        raise ValueError(f"worlds={worlds!r:.200} is not allowed: {expected}")
    for x in items:
        if not 0 <= x < num_envs:
            raise IndexError(
                f"world index {x} is out of range: there are {num_envs} worlds [0, {num_envs - 1}]"
            )
    return np.unique(np.array(items, dtype=np.int64))


def _batched_space(single: spaces.Space, num_envs: int, n_agents: int) -> spaces.Space:
    """The (B, N, ...) space of ``single``, one agent's space: a ``Box`` or a ``Dict`` of them."""

    def batched(box: spaces.Space) -> spaces.Box:
        assert isinstance(box, spaces.Box)
        low = np.broadcast_to(box.low, (num_envs, n_agents, *box.shape))
        high = np.broadcast_to(box.high, (num_envs, n_agents, *box.shape))
        return spaces.Box(low, high, dtype=box.dtype)

    if isinstance(single, spaces.Dict):
        return spaces.Dict({key: batched(box) for key, box in single.spaces.items()})
    return batched(single)
