"""Urban tracking: UAVs and UGVs search for and follow a ground target among buildings.

This module's :class:`UrbanTrackingEnv` docstring is the environment's documentation page.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium
import numpy as np
import shapely
from gymnasium import spaces
from pettingzoo import ParallelEnv

from tracking_env.comms import Network, groups
from tracking_env.config import Config, make_config, short_repr
from tracking_env.observations import MAP_CHANNELS, POSITION_CLIP, VECTOR_FIELDS, ObservationBuilder
from tracking_env.spaces import DEFAULT_OBSERVATION, ObservationFormat
from tracking_env.world import (
    Batch,
    BatchEvents,
    ScenarioError,
    StepEvents,
    Streams,
    TeamKnowledge,
    VehicleKnowledge,
    World,
    WorldState,
)

__all__ = ["MAP_CHANNELS", "POSITION_CLIP", "VECTOR_FIELDS", "UrbanTrackingEnv"]


class UrbanTrackingEnv(ParallelEnv):
    """Cooperative search and tracking of a moving ground target by UAVs and UGVs in a city.

    ## Description

    A team of fixed-wing UAVs (constant speed and altitude, roll-angle commands) and ground
    vehicles (UGVs, on the streets) searches a 245 m x 245 m city block grid for a moving ground
    target, then keeps it in view. Buildings are prisms that occlude the cameras' line of sight.
    The team shares a Bayesian belief of the target's cell: a second-order occupancy grid that
    is predicted with a motion model and updated with every camera's detection or miss. This is
    the setting of "Probabilistic Path Planning for Cooperative Target Tracking Using Aerial and
    Ground Vehicles"; with no arguments the environment is the paper's Figs. 6-8 scenario.

    ## Agents

    ``uav_0 … uav_{n-1}, ugv_0 … ugv_{m-1}``: ``n_uav`` and ``n_ugv`` from 0 to 8 each, at least
    one vehicle. All agents act at once (parallel API) every ``dt_s`` = 2 s.

    ## Action space

    | agent | space | meaning |
    | --- | --- | --- |
    | UAV | Discrete(len(roll_angles_deg)) = Discrete(5) | roll angle index into (-30, -15, 0, 15, 30) deg, held for the step |
    | UGV | Discrete(5) (Discrete(9) with ``ugv.connectivity=8``) | 0 stay, 1 N, 2 E, 3 S, 4 W (5 NE, 6 SE, 7 SW, 8 NW) |

    A UGV move that would enter a building (or leave the area) is masked in ``action_mask``; if
    sent anyway the UGV stays in place and ``info["blocked"]`` is True. Actions outside the
    space, of a wrong type, for unknown or finished agents, or missing for a live agent raise a
    ``ValueError`` naming the agent; a rejected step changes nothing.

    ## Observation space

    Every agent has the same space (parameter sharing works out of the box; the space object is
    shared). By default (``observation="flat"``) it is one float32 ``Box`` of A + 8·49·49 + 11 =
    19224 entries, the layout every MARL library's own PettingZoo recipe takes (RLlib, TorchRL,
    BenchMARL, AgileRL, SB3 + SuperSuit; see docs/libraries.md): the three parts below, in this
    order, each raveled (``gymnasium.spaces.flatten`` of the ``Dict`` space
    ``env.dict_observation_spaces[agent]``, whose ``gymnasium.spaces.unflatten`` gives them back
    exactly, as :meth:`dict_observation` does). The mask is also in every agent's info, where the
    libraries that mask actions read it. ``observation="dict"`` gives the parts as a ``Dict``:

    ``action_mask``: Box(0, 1, (A,), int8), 1 for the agent's legal actions, A its action count
    (entries ``[:A]`` of the flat Box).
    With the default action sets every agent has A = 5 and so one shared observation space; if
    the roll-angle set or the UGV connectivity makes the counts differ, the spaces differ only
    in the mask's length.

    ``map``: Box(0, 1, (8, 49, 49), float32), rows north, columns east (channel-major in the flat Box):

    | channel | meaning |
    | --- | --- |
    | 0 belief | posterior probability of the target's cell (sums to 1) |
    | 1 belief_peak | belief divided by its maximum |
    | 2 heights | building height / UAV altitude, clipped to 1 |
    | 3 own_position | 1 at the agent's own cell |
    | 4 uav_teammates | 1 at cells holding another UAV |
    | 5 ugv_teammates | 1 at cells holding another UGV |
    | 6 own_pd | the agent's probability of detection of a target in each cell (occlusion included) |
    | 7 team_pd | the other vehicles' joint probability of detection, 1 - Π(1 - P_D) |

    ``vector``: Box(-4, 4, (11,), float32): north and east / grid half-extent (clipped to ±4),
    cos and sin of the heading, speed / top speed, roll / largest roll (0 for UGVs), is_uav,
    is_ugv, elapsed fraction of the episode, team detected the target last step, own detection
    (the last 11 entries of the flat Box).

    ``observation="image"`` gives the ``Dict`` with ``map`` as a uint8 image Box(0, 255, (8, 49,
    49)), round(255 · map), which stable-baselines3 reads with its CNN (see
    :mod:`tracking_env.spaces`). The format's name is in ``env.observation_format``.

    ``state()``: Box(-4, 4, (2 + 6 N + 49·49,), float32): the true target's normalized position,
    every vehicle's (north, east, cos, sin, speed, roll) normalized, and the belief (under a
    limited ``comms.model``, the mean of the vehicles' own beliefs).

    ## Communication

    ``comms.model="full"`` (default) is the paper's assumption: every vehicle hears every other
    and the team shares one belief. Under ``"range"`` or ``"los"`` (see
    :class:`~tracking_env.config.CommsConfig` and :mod:`tracking_env.comms`) the vehicles hear
    each other over the links of each step, each keeps its own belief (predicted, then updated
    with its own measurement and those it received), and an agent observes what it knows: its
    ``belief`` and ``belief_peak`` channels are its own belief; ``uav_teammates`` and
    ``ugv_teammates`` hold each teammate at the position of its last message, with the value 1 /
    (1 + age in steps) (1: heard this step; absent: never heard); ``team_pd`` is the joint P_D of
    the teammates heard this step; ``team_detected`` a detection among the measurements it has.
    The spaces do not change, so any trained policy runs under any model. The reward's
    ``joint_pd`` is then the mean over the vehicles of the team's P_D under each one's own
    predicted belief. Planners read :meth:`vehicle_knowledge` and :meth:`network` instead of
    :meth:`team_knowledge`, which is refused.

    ## Rewards

    Shared by the team. ``reward="joint_pd"`` (default): the joint probability of detection of the
    team at its new poses under the predicted belief, Σ_x (1 - Π_i (1 - P_D,i(x))) b(x) (paper
    Eqs. 10-11), in [0, 1]. ``reward="detection"``: 1 when at least one camera drew a detection.

    ## Starting state

    Vehicles start where the scenario fixes them (fig6, fig10: the UAV at (-75, 0) m heading
    north, the UGV at (-37.5, 0) m) or at random uniform legal poses (a UGV on free space, 1 m
    from every wall and outside walled-in courtyards).
    ``reset(options={"starts": {"ugv_0": (north, east), "uav_0": (north, east, heading_deg)}})``
    places them (other option keys are ignored, as PettingZoo's API expects); a start must lie in
    the half-open area the grid covers, north and east in [-122.5, 122.5) m by default. The target
    starts per its motion model; the belief starts from the scenario's prior and takes a first
    measurement at t = 0. ``reset(seed=...)`` takes None (the next episode of the current seed,
    fresh entropy if never seeded), an integer >= 0 or a ``numpy.random.SeedSequence`` (the same
    episode as its entropy given as an integer).

    ## Episode end

    Truncation after ``duration_s / dt_s`` steps (1000 s = 500 steps by default; 300 s for fig6),
    or after ``max_cycles`` steps when given. Termination when a UGV comes within
    ``capture_radius_m`` of the target (off by default, 0).

    ## Infos

    Per live agent, each reset and step, plain numbers and numpy arrays only (no ``None``, no
    nested dicts), so RL libraries can stack them. Per-vehicle arrays are (N,) in
    ``possible_agents`` order, the same values in every agent's info (each agent gets its own
    arrays):

    | key | type, shape | meaning |
    | --- | --- | --- |
    | ``time_s`` | float | elapsed time (s) |
    | ``target_position`` | float64 (2,) | the true target's (north, east) m; for metrics only |
    | ``observed`` | bool | some camera has the target in its footprint with a clear line of sight |
    | ``observed_by`` | bool (N,) | each vehicle's camera observes the target |
    | ``detected`` | bool (N,) | each vehicle drew a detection this step |
    | ``p_detect`` | float64 (N,) | each vehicle's P_D at the true target |
    | ``expected_pd`` | float64 (N,) | each vehicle's P_D under the belief (Eq. 5) |
    | ``joint_pd`` | float | the team's joint P_D under the belief (the default reward) |
    | ``first_detection_s`` | float | time of the first detection the filter used (s), ``math.inf`` before it |
    | ``belief_recovered`` | bool | the belief fell back to its prediction (a contradictory likelihood) |
    | ``blocked`` | bool | this agent's own move was masked and it stayed in place |
    | ``action_mask`` | int8 (A,) | this agent's legal actions, as in its observation |

    Under a limited ``comms.model`` every info also has (matrices ``[receiver, sender]``):

    | key | type, shape | meaning |
    | --- | --- | --- |
    | ``links`` | bool (N, N) | the directions that carried this step's messages (in range, in sight for "los", not lost) |
    | ``heard`` | bool (N, N) | the sender's measurement reached the receiver (relayed or direct; the diagonal True) |
    | ``heard_age_s`` | float64 (N, N) | age of the receiver's last message from the sender (s), +inf before the first |
    | ``groups`` | int64 (N,) | each vehicle's connected group, labelled by its smallest agent index |
    | ``messages`` | int | the measurement messages sent this step (broadcasts, relays included) |
    | ``message_bytes`` | int | their bytes (21 each, :data:`tracking_env.comms.MEASUREMENT_BYTES`) |

    ``first_detection_s`` is +inf, not NaN, until the first detection (a time-to-event that has
    not happened yet), because PettingZoo's ``seed_test`` and ``parallel_seed_test`` compare
    infos with Gymnasium's ``data_equivalence``, where NaN != NaN; test it with
    ``math.isfinite``.

    ## Arguments

    ``parallel_env(scenario="fig6", config=None, render_mode=None, max_cycles=None,
    observation="flat", **overrides)``:
    ``scenario`` names a preset of :data:`tracking_env.config.SCENARIOS` (fig6, fig9, fig10, fig12,
    fig13, fig14) or None for the plain defaults; ``config`` a :class:`~tracking_env.config.Config`
    (or its dict) used instead; ``overrides`` any config field, root (``n_uav=2``) or section
    (``target={"motion": "evasive"}``, ``comms={"model": "los", "range_m": 100}``); ``render_mode``
    None, "rgb_array" or "human" (``render()`` also takes it positionally, as
    ``render(env.render_mode)``); ``observation`` "flat" (default), "dict" or "image" (see
    Observation space).

    ## Usage

    >>> import tracking_env
    >>> env = tracking_env.parallel_env(scenario="fig12", n_uav=2, n_ugv=2)
    >>> observations, infos = env.reset(seed=0)
    >>> actions = {a: env.action_space(a).sample(infos[a]["action_mask"]) for a in env.agents}
    >>> observations, rewards, terminations, truncations, infos = env.step(actions)

    ## Version history

    * v0: first release. Infos hold numbers and arrays (per-vehicle arrays instead of dicts over
      agents, inf instead of None before the first detection, the action mask added); the
      ``observation`` argument, ``"flat"`` by default (the layout the MARL libraries take); the
      ``comms`` section (limited radio links, a belief per vehicle; the default, ``"full"``,
      changes nothing).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "urban_tracking_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | None = "fig6",
        config: Config | Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        max_cycles: int | None = None,
        observation: str = DEFAULT_OBSERVATION,
        **overrides: Any,
    ) -> None:
        if config is None:
            config = make_config(scenario, **overrides)
        else:
            config = config if isinstance(config, Config) else Config.from_dict(config)
            config = config.replace(**overrides) if overrides else config
        if max_cycles is not None:
            is_integer = isinstance(max_cycles, numbers.Integral) and not isinstance(
                max_cycles, (bool, np.bool_)
            )
            if not is_integer or max_cycles < 1:
                raise ValueError(
                    f"max_cycles={short_repr(max_cycles)} is not allowed: expected an integer >= 1"
                )
            config = config.replace(duration_s=int(max_cycles) * config.dt_s)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"render_mode={render_mode!r} is not allowed: expected one of {[None, 'human', 'rgb_array']}"
            )
        self.config = config
        self.render_mode = render_mode
        self.world = World.from_config(config)
        _check_starts_possible(self.world)
        self.metadata = {**type(self).metadata, "render_fps": config.render.fps}
        self.possible_agents = list(config.agent_names)
        self.agents: list[str] = []
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self._n_actions = {
            agent: self.world.dynamics[kind].n_actions
            for agent, kind in zip(self.possible_agents, self.world.kinds, strict=True)
        }
        self._action_spaces = {agent: spaces.Discrete(n) for agent, n in self._n_actions.items()}
        grid = self.world.city.grid
        self._half_extent = grid.half_extent_m
        map_space = spaces.Box(0.0, 1.0, (len(MAP_CHANNELS), *grid.shape), np.float32)
        vector_space = spaces.Box(-POSITION_CLIP, POSITION_CLIP, (len(VECTOR_FIELDS),), np.float32)
        by_size = {
            n: spaces.Dict(
                {"map": map_space, "vector": vector_space, "action_mask": spaces.Box(0, 1, (n,), np.int8)}
            )
            for n in sorted(set(self._n_actions.values()))
        }
        formats = {n: ObservationFormat(observation, space) for n, space in by_size.items()}
        #: The ``observation`` argument: one of :data:`tracking_env.spaces.OBSERVATION_FORMATS`.
        self.observation_format = observation
        self._format = {agent: formats[n] for agent, n in self._n_actions.items()}
        self._observation_spaces = {agent: self._format[agent].space for agent in self.possible_agents}
        #: The ``Dict`` observation space of each agent, whatever the ``observation`` format.
        self.dict_observation_spaces = {
            agent: self._format[agent].dict_space for agent in self.possible_agents
        }
        n_state = 2 + 6 * len(self.possible_agents) + grid.n_cells
        self.state_space = spaces.Box(-POSITION_CLIP, POSITION_CLIP, (n_state,), np.float32)
        self._observe = ObservationBuilder(config, self.world.city, self.world.kinds, self.world.window_sizes)
        self._max_steps = config.max_steps
        self._seed_root = np.random.SeedSequence()
        self._streams: Streams | None = None
        # The B = 1 batch of the core and its events; their views (:meth:`_views`) are built
        # when first asked for, not every step.
        self._batch: Batch | None = None
        self._batch_events: BatchEvents | None = None
        self._view: tuple[WorldState, StepEvents] | None = None
        # Per agent, in order: its action count, its observation format (None for "dict",
        # whose observation is the dict itself).
        self._agent_n_actions = [self._n_actions[agent] for agent in self.possible_agents]
        self._agent_encode = [
            None if observation == "dict" else self._format[agent].encode for agent in self.possible_agents
        ]
        self._can_capture = config.capture_radius_m > 0 and config.n_ugv > 0
        self._renderer: Any = None

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> gymnasium.Space:
        self._check_agent_name(agent)
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.Space:
        self._check_agent_name(agent)
        return self._action_spaces[agent]

    def dict_observation(self, agent: str, observation: Any) -> dict[str, np.ndarray]:
        """``agent``'s observation in this env's format as the ``"dict"`` format's ``map``,
        ``vector`` and ``action_mask`` (exact for "flat"; for "image" the map is its uint8 / 255).

        Raises:
            ValueError: an unknown agent, or an observation not of this env's format.
        """
        self._check_agent_name(agent)
        return self._format[agent].decode(observation)

    def _check_agent_name(self, agent: str) -> None:
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r}: the agents are {self.possible_agents}")

    # ------------------------------------------------------------------ episode
    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._seed_root = _seed_sequence(seed)
        starts = _parse_starts(options, self.possible_agents, self._half_extent)
        streams = Streams.from_seed(self._seed_root.spawn(1)[0])
        self._streams = streams
        self._hold(*self.world.reset_batch([streams], [starts]))
        self.agents = list(self.possible_agents)
        if self.render_mode is not None:
            # Built at reset, not at the first render(), so the trails cover the whole episode.
            self._make_renderer().reset(*self._views())
        if self.render_mode == "human":
            self.render()
        return self._observations(), self._infos()

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self._batch is None or self._batch_events is None or self._streams is None:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise RuntimeError("the episode has ended: call reset() before step()")
        action_list = self._checked_actions(actions)
        batch, batch_events = self.world.step_batch(
            self._batch,
            np.array([action_list], dtype=np.int64),
            [self._streams],
            self._batch_events.action_masks,
            checked=True,
        )
        self._hold(batch, batch_events)
        if self.config.reward == "joint_pd":
            reward = float(batch_events.joint_pd[0])
        else:
            reward = float(np.count_nonzero(batch_events.detected[0]) > 0)
        captured = self._can_capture and bool(self.world.captured(batch)[0])
        truncated = int(batch.step[0]) >= self._max_steps and not captured
        observations = self._observations()
        infos = self._infos()
        agents = self.agents
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, captured)
        truncations = dict.fromkeys(agents, truncated)
        if captured or truncated:
            self.agents = []
        if self._renderer is not None:
            self._renderer.record(*self._views())
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _checked_actions(self, actions: Mapping[str, Any]) -> list[int]:
        if not isinstance(actions, Mapping):
            raise ValueError(
                f"actions must be a dict from agent name to action, got {type(actions).__name__}"
            )
        live = self.agents
        # The common case, every live agent acting with a plain int in range, is checked in
        # one pass; anything else goes through the checks that name the fault.
        if len(actions) == len(live):
            action_list = []
            for agent, n in zip(self.possible_agents, self._agent_n_actions, strict=True):
                action = actions.get(agent)
                if type(action) not in _PLAIN_INTEGERS or not 0 <= action < n:
                    break
                action_list.append(int(action))
            else:
                return action_list
        for agent in actions:
            if agent not in self._index:
                raise ValueError(f"action for unknown agent {agent!r}: the agents are {self.possible_agents}")
            if agent not in live:
                raise ValueError(f"action for agent {agent!r}, which is no longer active")
        missing = [agent for agent in live if agent not in actions]
        if missing:
            raise ValueError(f"no action for active agent(s) {missing}: every active agent must act")
        return [self.check_action(agent, actions[agent]) for agent in self.possible_agents]

    def check_action(self, agent: str, action: Any) -> int:
        """``action`` of ``agent`` as a plain int, or a ValueError naming the agent and the
        allowed range (an integer in [0, n) of its ``Discrete(n)`` space; numpy integers and
        0-d integer arrays are taken). A masked move is allowed: it keeps the vehicle in place."""
        self._check_agent_name(agent)
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action.item()
        n = self._n_actions[agent]
        # A plain int is the common case; the abstract Integral test is slower.
        is_integer = type(action) is int or (
            not isinstance(action, bool) and isinstance(action, numbers.Integral)
        )
        if not is_integer:
            raise ValueError(
                f"action for {agent!r} must be an integer in [0, {n - 1}], got {action!r} of type {type(action).__name__}"
            )
        if not 0 <= action < n:
            raise ValueError(f"action for {agent!r} must be an integer in [0, {n - 1}], got {action}")
        return int(action)

    def _hold(self, batch: Batch, events: BatchEvents) -> None:
        """Keep the core's B = 1 batch and its events (their views follow on demand)."""
        self._batch, self._batch_events = batch, events
        self._view = None

    def _views(self) -> tuple[WorldState, StepEvents]:
        """The :class:`WorldState` and :class:`StepEvents` views of the held batch, built once
        per step."""
        if self._view is None:
            if self._batch is None or self._batch_events is None:
                raise RuntimeError("call reset() first")
            self._view = self.world.view(self._batch, self._batch_events, 0)
        return self._view

    # ------------------------------------------------------------------ views
    def _observations(self) -> dict[str, Any]:
        batch, events = self._batch, self._batch_events
        assert batch is not None and events is not None
        positions = np.ascontiguousarray(batch.vehicles[:, :, :2])
        heard = self._observe.heard(batch, events)
        maps = self._observe.maps(
            events.marginal, events.pd_corners, events.pd_windows, positions, heard=heard
        )[0]
        vectors = self._observe.vectors(
            batch.vehicles, batch.step, events.detected, heard=None if heard is None else heard.now
        )[0]
        masks = events.action_masks[0].astype(np.int8)
        live = self.agents
        everyone = len(live) == len(self.possible_agents)
        observations = {}
        for i, (agent, n, encode) in enumerate(
            zip(self.possible_agents, self._agent_n_actions, self._agent_encode, strict=True)
        ):
            if everyone or agent in live:
                observation = {"map": maps[i], "vector": vectors[i], "action_mask": masks[i, :n]}
                observations[agent] = observation if encode is None else encode(observation)
        return observations

    def _infos(self) -> dict[str, dict[str, Any]]:
        batch, events = self._batch, self._batch_events
        assert batch is not None and events is not None
        dt = self.config.dt_s
        first = int(batch.first_detection_step[0])
        observed_by = events.observed[0]
        scalars = {
            "time_s": float(int(batch.step[0]) * dt),
            "observed": bool(np.count_nonzero(observed_by)),
            "joint_pd": float(events.joint_pd[0]),
            "first_detection_s": math.inf if first < 0 else float(first * dt),
            "belief_recovered": bool(events.recovered[0]),
        }
        target_position = batch.target_position[0]
        detected = events.detected[0]
        p_detect = events.p_detect[0]
        expected_pd = events.expected_pd[0]
        blocked = events.blocked[0].tolist()
        masks = events.action_masks[0].astype(np.int8)
        comms = comms_infos(batch, events, dt)
        if comms is not None:
            scalars["messages"] = int(comms.pop("messages")[0])
            scalars["message_bytes"] = int(comms.pop("message_bytes")[0])
        live = self.agents
        everyone = len(live) == len(self.possible_agents)
        infos = {}
        for i, (agent, n) in enumerate(zip(self.possible_agents, self._agent_n_actions, strict=True)):
            if everyone or agent in live:
                infos[agent] = {
                    **scalars,
                    "target_position": target_position.copy(),
                    "observed_by": observed_by.copy(),
                    "detected": detected.copy(),
                    "p_detect": p_detect.copy(),
                    "expected_pd": expected_pd.copy(),
                    "blocked": blocked[i],
                    "action_mask": masks[i, :n].copy(),
                }
                if comms is not None:
                    infos[agent].update({key: value[0].copy() for key, value in comms.items()})
        return infos

    def state(self) -> np.ndarray:
        if self._batch is None:
            raise RuntimeError("call reset() before state()")
        state = self._views()[0]
        hn, he = self.world.city.grid.half_extent_m
        parts = [np.clip(np.asarray(state.target.position) / (hn, he), -POSITION_CLIP, POSITION_CLIP)]
        parts.extend(self._observe.kinematics(self.world.pack(state).vehicles)[0])
        marginal = self.world.belief.marginal(state.belief)
        if marginal.ndim == 3:  # one belief per vehicle: their mean
            marginal = marginal.mean(axis=0)
        parts.append(marginal.ravel())
        return np.concatenate(parts).astype(np.float32)

    @property
    def world_state(self) -> WorldState:
        """The current :class:`~tracking_env.world.WorldState` (read-only view for planners and tools)."""
        return self._views()[0]

    def team_knowledge(self) -> TeamKnowledge:
        """What the vehicles know now (their states and the shared belief, not the target): the
        view of the world that planners read under ``comms.model="full"``.

        Raises:
            ValueError: under a limited ``comms.model`` (there is no team view: see
                :meth:`vehicle_knowledge` and :meth:`network`).
        """
        return self.world.knowledge(self.world_state)

    def vehicle_knowledge(self, agent: str) -> VehicleKnowledge:
        """What ``agent``'s vehicle knows now: its own state and belief (copies), never a teammate's
        or the target; what it learns of the others comes over :meth:`network`."""
        self._check_agent_name(agent)
        return self.world.vehicle_knowledge(self.world_state, self._index[agent])

    def network(self) -> Network:
        """The links of this step for the planners' messages: under a limited ``comms.model`` those
        that carried this step's measurements (the same losses), else everyone to everyone."""
        events = self.last_events
        if events.heard is None or events.links is None:
            return Network.full(len(self.possible_agents))
        return Network(events.heard, events.links, self.config.comms.relay)

    @property
    def last_events(self) -> StepEvents:
        """The :class:`~tracking_env.world.StepEvents` of the last reset or step."""
        return self._views()[1]

    # ------------------------------------------------------------------ rendering
    def render(self, mode: str | None = None) -> np.ndarray | None:
        """The current frame: (H, W, 3) uint8 for ``render_mode="rgb_array"``, None for "human"
        (drawn in the window) or without a render mode (with a warning).

        Args:
            mode: None, or the env's own ``render_mode`` (what RLlib's and Gymnasium-style callers
                pass); the render mode is fixed at construction, so any other value raises.
        """
        if mode is not None and mode != self.render_mode:
            raise ValueError(
                f"render(mode={mode!r}) is not allowed: this env was built with render_mode="
                f"{self.render_mode!r}, so pass None or {self.render_mode!r} (the mode is chosen at construction)"
            )
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or 'human'"
            )
            return None
        if self._batch is None:
            raise RuntimeError("call reset() before render()")
        return self._make_renderer().render(*self._views())

    def _make_renderer(self) -> Any:
        """The renderer, built (and pygame imported) on first use; after close() a new one
        starts its trails at the current state."""
        if self._renderer is None:
            from tracking_env.render import Renderer

            self._renderer = Renderer(self.world, self.render_mode)
            if self._batch is not None:
                self._renderer.reset(*self._views())
        return self._renderer

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def comms_infos(batch: Batch, events: BatchEvents, dt_s: float) -> dict[str, np.ndarray] | None:
    """The infos of a limited ``comms.model`` for every world, None under ``"full"``: ``links`` and
    ``heard`` (B, N, N) bool ``[receiver, sender]``, ``heard_age_s`` (B, N, N) float64 the age of
    the receiver's last message from the sender (s; +inf: none yet), ``groups`` (B, N) int64
    each vehicle's connected group (its smallest agent index), ``messages`` and ``message_bytes``
    (B,) int64 this step's measurement messages and their bytes."""
    if events.links is None or events.heard is None or batch.heard_step is None:
        return None
    age = (batch.step[:, None, None] - batch.heard_step) * dt_s
    return {
        "links": events.links.copy(),
        "heard": events.heard.copy(),
        "heard_age_s": np.where(batch.heard_step < 0, np.inf, age).astype(np.float64),
        "groups": groups(events.links),
        "messages": np.asarray(events.messages, dtype=np.int64).copy(),
        "message_bytes": np.asarray(events.message_bytes, dtype=np.int64).copy(),
    }


def _seed_sequence(seed: Any) -> np.random.SeedSequence:
    """The root seed sequence of ``reset(seed=...)``: an int >= 0 (numpy integers too) or a
    :class:`numpy.random.SeedSequence`; anything else is a ValueError saying what a seed may be."""
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, numbers.Integral) and not isinstance(seed, (bool, np.bool_)) and seed >= 0:
        return np.random.SeedSequence(int(seed))
    raise ValueError(
        f"seed={short_repr(seed)} is not allowed: expected None, an integer >= 0 or a numpy.random.SeedSequence"
    )


def _parse_starts(
    options: Mapping[str, Any] | None, agents: list[str], half_extent_m: tuple[float, float]
) -> dict[str, tuple[float, ...]]:
    """``options["starts"]`` as {agent: (north, east[, heading_deg])} of finite floats inside
    the half-open area ``[-h_n, h_n) x [-h_e, h_e)`` (m) the grid covers; a ValueError naming
    the agent and the value otherwise."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"options must be a dict, got {type(options).__name__}")
    starts = options.get("starts")
    if starts is None:
        return {}
    if not isinstance(starts, Mapping):
        raise ValueError(
            f"options['starts'] must map agent names to (north, east[, heading_deg]), got {short_repr(starts)}"
        )
    parsed = {}
    for agent, pose in starts.items():
        if agent not in agents:
            raise ValueError(f"options['starts'] names unknown agent {agent!r}: the agents are {agents}")
        values = list(pose.ravel()) if isinstance(pose, np.ndarray) else pose
        ok = isinstance(values, (tuple, list)) and len(values) in (2, 3)
        ok = ok and all(
            isinstance(v, numbers.Real)
            and not isinstance(v, (bool, np.bool_))
            # An int is compared, not converted: one beyond float's range must not overflow.
            and (abs(v) <= 1e300 if isinstance(v, numbers.Integral) else math.isfinite(v))
            for v in values
        )
        if not ok:
            raise ValueError(
                f"start of {agent!r} must be (north, east) or (north, east, heading_deg) in finite "
                f"numbers (m, m, deg), got {short_repr(pose)}"
            )
        hn, he = half_extent_m
        if not (-hn <= values[0] < hn and -he <= values[1] < he):
            raise ValueError(
                f"start of {agent!r} {short_repr(pose)} lies outside the grid's area: north must be in "
                f"[{-hn}, {hn}) and east in [{-he}, {he}) m"
            )
        parsed[agent] = tuple(float(v) for v in values)
    return parsed


def _check_starts_possible(world: World) -> None:
    """At construction, refuse what would only fail at ``reset()``: a fixed start of the config
    in a building (the area was checked by the config), or random UGV starts on a map where
    no point keeps ``ugv.clearance_m`` from every building outside walled-in courtyards.

    Raises:
        ScenarioError: naming the field and the value.
    """
    config = world.config
    for kind, rows in (("uav", config.uav_starts), ("ugv", config.ugv_starts)):
        for row in rows:
            world.vehicle_state(kind, *row)
    if config.n_ugv == 0 or (config.ugv_starts and config.n_ugv == len(config.ugv_starts)):
        return
    city = world.city
    union = city.footprint_union()
    if union is None:
        return
    hn, he = city.grid.half_extent_m
    # The points farther than the clearance from every footprint, less the courtyards.
    reach = union.buffer(config.ugv.clearance_m) if config.ugv.clearance_m > 0 else union
    filled = shapely.union_all(shapely.polygons(shapely.get_exterior_ring(shapely.get_parts(union))))
    room = shapely.box(-hn, -he, hn, he).difference(shapely.union(reach, filled))
    if room.area < _MIN_START_ROOM * 4 * hn * he:
        raise ScenarioError(
            f"ugv.clearance_m={config.ugv.clearance_m} leaves no room for random UGV starts: "
            f"{room.area:.1f} m² of the {4 * hn * he:.0f} m² area keeps that distance from every "
            f"building outside courtyards (at least {_MIN_START_ROOM:.1%} is needed); lower "
            "ugv.clearance_m or give ugv_starts"
        )


#: The integer types an action may have on the fast path of the checks (Python's, and numpy's
#: as ``Discrete.sample`` returns them); other integers go through :meth:`UrbanTrackingEnv.check_action`.
_PLAIN_INTEGERS = frozenset(
    {int, np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64}
)

#: Smallest share of the area where random UGV starts may lie: below it the rejection sampler
#: (100 batches of 64 uniform draws) could miss it.
_MIN_START_ROOM = 1e-3
