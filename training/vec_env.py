"""A stable-baselines3 ``VecEnv`` over copies of a PettingZoo ``ParallelEnv``, one slot per agent.

:class:`MultiAgentVecEnv` runs K copies of a parallel env (e.g. :class:`tracking_env.UrbanTrackingEnv`)
and exposes every agent of every copy as one SB3 environment slot: ``num_envs = K x n_agents``,
slot ``k * n_agents + i`` is agent ``possible_agents[i]`` of copy ``k``. One network drives every
slot (parameter sharing); the agents tell themselves apart by their observation (the tracking
env puts the agent type in ``vector``).

Semantics, as SB3's own ``DummyVecEnv`` / ``SubprocVecEnv``:

- ``step`` returns stacked observations (a dict of ``(num_envs, ...)`` arrays for a ``Dict``
  space), rewards ``(num_envs,)`` float32, dones ``(num_envs,)`` bool and one info dict per
  slot: a copy of the env's info for that agent, plus ``TimeLimit.truncated`` (True on the last
  step of a truncated episode, False otherwise, also on termination).
- When a copy's episode ends (every agent terminated or truncated), each of its slots gets
  ``terminal_observation`` (that agent's last observation) in its info, the copy is reset and
  the returned observation is the new episode's first one. The team must end together: an env
  that drops agents one by one is refused with an error.
- ``seed(seed)`` gives copy k the seed ``seed + k`` for its next reset and returns the K seeds;
  later automatic resets continue each copy's own seeded stream, so equal seeds give equal
  rollouts. ``set_options`` takes one dict for every copy or a list of K dicts.
- ``action_masks()`` is the ``(num_envs, n_actions)`` bool mask of the latest observations
  (their ``action_mask`` entry), what sb3-contrib's ``MaskablePPO`` asks for through
  ``env_method("action_masks")``.
- ``get_attr``, ``env_method``, ``set_attr`` and ``env_is_wrapped`` take slot indices and act on
  the copies that hold them: ``get_attr`` and ``env_is_wrapped`` answer per slot, ``env_method``
  calls each distinct copy once and returns its result for each of its slots, ``set_attr``
  sets the attribute once per distinct copy.
- Batched worlds: when every copy is a plain :class:`tracking_env.UrbanTrackingEnv` without a
  render mode, all of ``observation="dict"`` or all of ``"image"`` (and ``subprocess`` is off), the copies of one config are stepped as the worlds of
  one :class:`tracking_env.VectorTrackingEnv` (copy k is world k of its config's batch): one
  kernel call per step instead of K Python envs, with rollouts bit for bit those of the copies
  (same seeds, same infos). The copies are still built and answer ``get_attr``, ``set_attr``
  and ``env_method``: before each such call the copies concerned take their world's current
  state from the batch, so ``env_method("state")`` or ``get_attr("world_state")`` see the
  running episode. Stepping stays with the batch: an attribute set on a copy does not reach it.
  ``batched=False`` steps the copies themselves.
- ``subprocess=True`` steps each copy in its own process (``multiprocessing`` pipes, like SB3's
  ``SubprocVecEnv`` but one process per copy rather than per slot); the rollouts are identical
  to in-process stepping.

Why not SuperSuit's ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1``: on the library
versions this project uses (stable-baselines3 2.x, gymnasium 1.x, PettingZoo 1.24+), its SB3
glue has no ``seed()`` method, so ``PPO(..., seed=s)`` crashes when it seeds the env; it never
sets ``TimeLimit.truncated``, so SB3 treats every time-limit truncation as a true end and stops
bootstrapping the value there; and it exposes no action masks, so ``MaskablePPO`` refuses it.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from copy import deepcopy
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    CloudpickleWrapper,
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

#: Observation key holding an agent's legal actions (1 legal, 0 not).
MASK_KEY = "action_mask"
#: Per-slot methods the vector env itself serves: ``env_method(name)`` returns row ``slot`` of
#: ``self.name()`` for each slot (what sb3-contrib's ``get_action_masks`` calls).
SLOT_METHODS = ("action_masks",)
#: Seconds a worker is given to answer while it is being closed, and then to exit.
_CLOSE_TIMEOUT_S = 10.0

EnvFactory = Callable[[], ParallelEnv]
#: What a copy's step returns: stacked observations, rewards (n_agents,), dones (n_agents,),
#: one info per agent, and the reset infos when the copy was reset (else None).
CopyStep = tuple["StackedObs", np.ndarray, np.ndarray, list[dict[str, Any]], list[dict[str, Any]] | None]
#: One copy's observations: observation key -> ``(n_agents, *shape)`` array.
StackedObs = dict[str, np.ndarray]


class _Copy:
    """One copy of the parallel env, stepped with automatic reset; answers per agent slot."""

    def __init__(self, env: ParallelEnv) -> None:
        self.env = env
        self.agents = list(env.possible_agents)
        self.keys = list(_shared_space(env).spaces)

    def spec(self) -> tuple[list[str], spaces.Dict, spaces.Space]:
        """Agents and the shared observation and action spaces."""
        return self.agents, _shared_space(self.env), _shared_action_space(self.env)

    def reset(
        self, seed: int | None, options: Mapping[str, Any] | None
    ) -> tuple[StackedObs, list[dict[str, Any]]]:
        """Reset the copy; the stacked observations and each agent's reset info."""
        observations, infos = self.env.reset(seed=seed, options=dict(options) if options else None)
        return self._stack(observations), [dict(infos.get(agent, {})) for agent in self.agents]

    def step(
        self, actions: np.ndarray
    ) -> tuple[StackedObs, np.ndarray, np.ndarray, list[dict[str, Any]], list[dict[str, Any]] | None]:
        """Step with one action per agent ``(n_agents,)``; reset when the episode ends.

        Returns the stacked observations (of the new episode after a reset), rewards
        ``(n_agents,)`` float32, dones ``(n_agents,)`` bool, one info per agent, and the reset
        infos when the copy was reset (else None).
        """
        observations, rewards, terminations, truncations, infos = self.env.step(
            {agent: int(a) for agent, a in zip(self.agents, actions, strict=True)}
        )
        stacked = self._stack(observations)
        slot_infos = []
        dones = np.zeros(len(self.agents), dtype=bool)
        for i, agent in enumerate(self.agents):
            terminated, truncated = bool(terminations.get(agent, False)), bool(truncations.get(agent, False))
            dones[i] = terminated or truncated
            info = dict(infos.get(agent, {}))
            info["TimeLimit.truncated"] = truncated and not terminated
            slot_infos.append(info)
        reward_row = np.array([rewards.get(agent, 0.0) for agent in self.agents], dtype=np.float32)
        if not dones.any():
            return stacked, reward_row, dones, slot_infos, None
        if not dones.all() or self.env.agents:
            ended = [a for a, d in zip(self.agents, dones, strict=True) if d]
            raise RuntimeError(
                f"agents {ended} ended while {self.env.agents} go on: MultiAgentVecEnv needs every agent "
                "of a copy to terminate or truncate at the same step"
            )
        for i, info in enumerate(slot_infos):
            info["terminal_observation"] = {key: stacked[key][i] for key in self.keys}
        new_obs, reset_infos = self.reset(None, None)
        return new_obs, reward_row, dones, slot_infos, reset_infos

    def _stack(self, observations: Mapping[str, Mapping[str, np.ndarray]]) -> StackedObs:
        missing = [agent for agent in self.agents if agent not in observations]
        if missing:
            raise RuntimeError(f"the env returned no observation for agent(s) {missing}")
        return {key: np.stack([observations[agent][key] for agent in self.agents]) for key in self.keys}

    def get_attr(self, name: str) -> Any:
        return getattr(self.env, name)

    def set_attr(self, name: str, value: Any) -> None:
        setattr(self.env, name, value)

    def env_method(self, name: str, args: tuple, kwargs: dict[str, Any]) -> Any:
        return getattr(self.env, name)(*args, **kwargs)

    def is_wrapped(self, wrapper_class: type) -> bool:
        env: Any = self.env
        while True:
            if isinstance(env, wrapper_class):
                return True
            inner = getattr(env, "env", None)
            if inner is None or inner is env:
                return False
            env = inner

    def render(self) -> Any:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


class _Worlds:
    """The copies ``copies`` of one tracking config, stepped as the worlds of one vector env.

    Copy ``copies[j]`` is world j; a world whose episode ends is reset at once
    (:meth:`~tracking_env.VectorTrackingEnv.reset_worlds`), as :class:`_Copy` resets its env.
    """

    def __init__(self, config: Any, copies: Sequence[int], observation: str = "dict") -> None:
        from tracking_env.vector import VectorTrackingEnv

        self.copies = list(copies)
        self.venv = VectorTrackingEnv(num_envs=len(self.copies), config=config, observation=observation)
        self.agents = list(self.venv.possible_agents)

    def sync(self, copies: Sequence[_Copy]) -> None:
        """Give each copy of this group (all of them, in order) its world's current state."""
        if self.venv.started:
            for j, k in enumerate(self.copies):
                self.venv.copy_world_into(j, copies[k].env)

    def reset(
        self, seeds: Sequence[int | None], options: Sequence[Mapping[str, Any] | None]
    ) -> list[tuple[StackedObs, list[dict[str, Any]]]]:
        """Reset every world (copy seeds and options); per copy its stacked observations and infos."""
        from tracking_env.env import _parse_starts

        half_extent = self.venv.world.city.grid.half_extent_m
        starts = [_parse_starts(dict(o) if o else None, self.agents, half_extent) for o in options]
        obs, infos = self.venv.reset_each(list(seeds), starts)
        return [(self._stack(obs, j), self._slot_infos(infos, j)) for j in range(len(self.copies))]

    def step(self, rows: np.ndarray) -> list[CopyStep]:
        """Step every world with ``rows`` (copies, n_agents); per copy what :meth:`_Copy.step` returns."""
        obs, rewards, terminations, truncations, infos = self.venv.step(rows)
        dones = terminations | truncations
        ended = dones.any(axis=1)
        if (ended & ~dones.all(axis=1)).any():
            raise RuntimeError(
                "MultiAgentVecEnv needs every agent of a copy to terminate or truncate at the same step"
            )
        results = []
        for j in range(len(self.copies)):
            slot_infos = self._slot_infos(infos, j)
            for info, terminated, truncated in zip(
                slot_infos, terminations[j].tolist(), truncations[j].tolist(), strict=True
            ):
                info["TimeLimit.truncated"] = truncated and not terminated
            results.append([self._stack(obs, j), rewards[j], dones[j], slot_infos, None])
        if ended.any():
            done = np.flatnonzero(ended)
            new_obs, new_infos = self.venv.reset_worlds(done)
            for j in done.tolist():
                last = results[j][0]
                for i, info in enumerate(results[j][3]):
                    info["terminal_observation"] = {key: last[key][i] for key in last}
                results[j][0] = self._stack(new_obs, j)
                results[j][4] = self._slot_infos(new_infos, j)
        return [tuple(r) for r in results]  # type: ignore[misc]

    @staticmethod
    def _stack(obs: Mapping[str, np.ndarray], j: int) -> StackedObs:
        return {key: value[j] for key, value in obs.items()}

    def _slot_infos(self, infos: Mapping[str, np.ndarray], j: int) -> list[dict[str, Any]]:
        per_agent = self.venv.agent_infos(infos, j)
        return [per_agent[agent] for agent in self.agents]


def _batchable(copies: Sequence[_Copy]) -> bool:
    """Whether every copy is a plain tracking env without a render mode, all of one Dict
    observation format ("dict" or "image", which the vector env batches; SB3 slots need a Dict)."""
    from tracking_env.env import UrbanTrackingEnv

    formats = {getattr(copy.env, "observation_format", None) for copy in copies}
    return (
        len(formats) == 1
        and formats <= {"dict", "image"}
        and all(type(copy.env) is UrbanTrackingEnv and copy.env.render_mode is None for copy in copies)
    )


def _shared_space(env: ParallelEnv) -> spaces.Dict:
    """The observation space every agent shares; an error naming the odd one out otherwise."""
    agents = list(env.possible_agents)
    if not agents:
        raise ValueError("the env has no agents")
    first = env.observation_space(agents[0])
    for agent in agents[1:]:
        if env.observation_space(agent) != first:
            raise ValueError(
                f"the agents' observation spaces differ ({agents[0]}: {first}, {agent}: "
                f"{env.observation_space(agent)}): one network cannot serve them all; give every agent the "
                "same space (for the tracking env: the same action count, e.g. 5 roll angles and "
                "ugv.connectivity=4)"
            )
    if not isinstance(first, spaces.Dict):
        raise ValueError(
            f"the SB3 slots take a Dict observation space, got {first}: build the tracking env with "
            'observation="dict" (or "image"); its default, "flat", is one Box for the MARL libraries'
        )
    return first


def _shared_action_space(env: ParallelEnv) -> spaces.Space:
    agents = list(env.possible_agents)
    first = env.action_space(agents[0])
    for agent in agents[1:]:
        if env.action_space(agent) != first:
            raise ValueError(
                f"the agents' action spaces differ ({agents[0]}: {first}, {agent}: {env.action_space(agent)})"
            )
    return first


def _worker(remote: Any, parent_remote: Any, env_fn: CloudpickleWrapper) -> None:
    """Serve one copy in a subprocess: ``(command, data)`` in, ``(ok, result)`` out.

    The worker ignores Ctrl-C (the parent stops it: the terminal signals the whole process group)
    and ends quietly when the parent's end of the pipe is gone.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent_remote.close()
    copy = None
    while True:
        try:
            command, data = remote.recv()
        except (EOFError, OSError):
            break
        try:
            if copy is None:
                copy = _Copy(env_fn.var())
            if command == "close":
                copy.close()
                remote.send((True, None))
                break
            answer = (True, getattr(copy, command)(*data))
        except Exception as err:
            missing_attribute = isinstance(err, AttributeError)
            message = str(err) if missing_attribute else repr(err)
            answer = (False, (missing_attribute, message, traceback.format_exc()))
        try:
            remote.send(answer)
        except OSError:  # the parent is gone
            break
    remote.close()


class _Remote:
    """The parent's end of one copy's worker process."""

    def __init__(self, ctx: Any, env_fn: EnvFactory) -> None:
        self.pipe, work_end = ctx.Pipe()
        self.process = ctx.Process(
            target=_worker,
            args=(work_end, self.pipe, CloudpickleWrapper(env_fn)),
            daemon=True,
        )
        self.process.start()
        work_end.close()

    def send(self, command: str, *data: Any) -> None:
        self.pipe.send((command, data))

    def recv(self) -> tuple[bool, Any]:
        """The worker's raw answer ``(ok, payload)``; see :func:`_unwrap`."""
        try:
            return self.pipe.recv()
        except (EOFError, ConnectionError):
            return False, (
                False,
                f"the env copy's worker process (pid {self.process.pid}) exited without answering; with "
                "the 'spawn' or 'forkserver' start method the script that builds the MultiAgentVecEnv must be "
                "importable (guard it with `if __name__ == '__main__':`)",
                "",
            )

    def call(self, command: str, *data: Any) -> Any:
        self.send(command, *data)
        return _unwrap([self.recv()])[0]

    def shut_down(self, waiting: bool) -> None:
        """Close the copy and end the worker; a worker already gone (stopped with the parent's
        process group by Ctrl-C, or crashed) is only reaped. ``waiting``: a step was sent whose
        answer is still to be read."""
        try:
            if waiting and self.pipe.poll(_CLOSE_TIMEOUT_S):
                self.pipe.recv()
            if self.process.is_alive():
                self.pipe.send(("close", ()))
                if self.pipe.poll(_CLOSE_TIMEOUT_S):
                    self.pipe.recv()
        except (EOFError, OSError):
            pass
        self.process.join(timeout=_CLOSE_TIMEOUT_S)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()
        self.pipe.close()


def _unwrap(answers: Sequence[tuple[bool, Any]]) -> list[Any]:
    """The payloads of the workers' answers, or the first failure raised once all were read.

    A missing attribute is raised as ``AttributeError`` (SB3's ``has_attr`` relies on it),
    anything else as ``RuntimeError`` with the worker's traceback.
    """
    for ok, payload in answers:
        if not ok:
            missing_attribute, message, trace = payload
            if missing_attribute:
                raise AttributeError(message)
            raise RuntimeError(f"an env copy's worker process failed: {message}\n{trace}")
    return [payload for _, payload in answers]


class MultiAgentVecEnv(VecEnv):
    """K copies of a PettingZoo parallel env as one SB3 ``VecEnv`` of ``K x n_agents`` slots.

    Args:
        env_fns: K zero-argument factories, one per copy (they may build different scenarios as
            long as the agents, observation space and action space agree).
        subprocess: step each copy in its own worker process.
        batched: step the tracking env's copies as batched worlds (see the module docstring):
            None (default) whenever they allow it, False never.
        start_method: ``multiprocessing`` start method of the workers (default: "forkserver"
            where available, else "spawn", as SB3's ``SubprocVecEnv``).

    Raises:
        ValueError: no factory, agents whose observation or action spaces differ, or copies that
            disagree on agents or spaces.
    """

    def __init__(
        self,
        env_fns: Sequence[EnvFactory],
        subprocess: bool = False,
        start_method: str | None = None,
        batched: bool | None = None,
    ) -> None:
        if not env_fns:
            raise ValueError("env_fns is empty: give at least one env factory")
        self.n_copies = len(env_fns)
        self.subprocess = subprocess
        self.closed = False
        self._waiting = False
        self._actions: np.ndarray | None = None
        self._copies: list[_Copy] = []
        self._remotes: list[_Remote] = []
        self._worlds: list[_Worlds] = []
        if subprocess:
            if start_method is None:
                start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
            ctx = mp.get_context(start_method)
            self._remotes = [_Remote(ctx, fn) for fn in env_fns]
            try:
                specs = [remote.call("spec") for remote in self._remotes]
            except BaseException:
                self.close()
                raise
        else:
            self._copies = [_Copy(fn()) for fn in env_fns]
            specs = [copy.spec() for copy in self._copies]
        agents, observation_space, action_space = specs[0]
        for k, spec in enumerate(specs[1:], start=1):
            if spec[0] != agents or spec[1] != observation_space or spec[2] != action_space:
                self.close()
                raise ValueError(
                    f"env copy {k} has agents {spec[0]} and spaces {spec[1]}, {spec[2]}, unlike copy 0 "
                    f"({agents}, {observation_space}, {action_space}): every copy must agree"
                )
        if not isinstance(action_space, spaces.Discrete):
            self.close()
            raise ValueError(f"expected a Discrete action space, got {action_space}")
        #: Agent names of every copy, in slot order within a copy.
        self.agents: list[str] = list(agents)
        self.n_agents = len(agents)
        self.num_envs = self.n_copies * self.n_agents
        super().__init__(self.num_envs, observation_space, action_space)
        self._seeds = [None] * self.n_copies
        self._options = [{} for _ in range(self.n_copies)]
        self.keys = list(observation_space.spaces)
        self._masks = np.ones((self.num_envs, int(action_space.n)), dtype=bool)
        if not subprocess and batched is not False and _batchable(self._copies):
            groups: list[tuple[Any, list[int]]] = []
            for k, copy in enumerate(self._copies):
                for config, members in groups:
                    if config == copy.env.config:
                        members.append(k)
                        break
                else:
                    groups.append((copy.env.config, [k]))
            observation = self._copies[0].env.observation_format
            self._worlds = [_Worlds(config, members, observation) for config, members in groups]

    # ------------------------------------------------------------------ slots and copies
    def slot_agent(self, slot: int) -> tuple[int, str]:
        """(copy index, agent name) of a slot."""
        return slot // self.n_agents, self.agents[slot % self.n_agents]

    def _slots(self, indices: VecEnvIndices) -> list[int]:
        slots = [int(i) for i in self._get_indices(indices)]
        bad = [i for i in slots if not 0 <= i < self.num_envs]
        if bad:
            raise IndexError(f"slot indices {bad} out of range: there are {self.num_envs} slots")
        return slots

    def _distinct_copies(self, slots: Iterable[int]) -> list[int]:
        return list(dict.fromkeys(slot // self.n_agents for slot in slots))

    def _call(self, copies: Sequence[int], command: str, *data: Any) -> list[Any]:
        """Run ``command`` on the given copies (in parallel in subprocess mode); results in order."""
        if self.subprocess:
            for k in copies:
                self._remotes[k].send(command, *data)
            return _unwrap([self._remotes[k].recv() for k in copies])
        for group in self._worlds:
            group.sync(self._copies)
        return [getattr(self._copies[k], command)(*data) for k in copies]

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> VecEnvObs:
        """Reset every copy (with the seeds and options set since the last reset) and stack."""
        copies = range(self.n_copies)
        if self.subprocess:
            for k in copies:
                self._remotes[k].send("reset", self._seeds[k], self._options[k])
            results = _unwrap([self._remotes[k].recv() for k in copies])
        elif self._worlds:
            results = [None] * self.n_copies
            for group in self._worlds:
                answers = group.reset(
                    [self._seeds[k] for k in group.copies], [self._options[k] for k in group.copies]
                )
                for k, answer in zip(group.copies, answers, strict=True):
                    results[k] = answer
        else:
            results = [self._copies[k].reset(self._seeds[k], self._options[k]) for k in copies]
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [info for _, infos in results for info in infos]
        return self._gather([obs for obs, _ in results])

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"expected actions of shape ({self.num_envs},), got {actions.shape}")
        rows = actions.reshape(self.n_copies, self.n_agents)
        if self.subprocess:
            for remote, row in zip(self._remotes, rows, strict=True):
                remote.send("step", row)
        else:
            self._actions = rows
        self._waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        if self.subprocess:
            results = _unwrap([remote.recv() for remote in self._remotes])
        elif self._worlds:
            assert self._actions is not None
            results = [None] * self.n_copies
            for group in self._worlds:
                for k, answer in zip(group.copies, group.step(self._actions[group.copies]), strict=True):
                    results[k] = answer
            self._actions = None
        else:
            assert self._actions is not None
            results = [copy.step(row) for copy, row in zip(self._copies, self._actions, strict=True)]
            self._actions = None
        self._waiting = False
        infos: list[dict[str, Any]] = []
        for k, (_, _, _, copy_infos, reset_infos) in enumerate(results):
            infos.extend(copy_infos)
            if reset_infos is not None:
                start = k * self.n_agents
                self.reset_infos[start : start + self.n_agents] = reset_infos
        obs = self._gather([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        return obs, rewards, dones, infos

    def _gather(self, per_copy: Sequence[StackedObs]) -> dict[str, np.ndarray]:
        obs = {key: np.concatenate([o[key] for o in per_copy]) for key in self.keys}
        if MASK_KEY in obs:
            self._masks = obs[MASK_KEY].reshape(self.num_envs, -1).astype(bool)
        return obs

    def action_masks(self) -> np.ndarray:
        """``(num_envs, n_actions)`` bool: the legal actions of every slot's latest observation.

        All True when the observations carry no ``action_mask``.
        """
        return self._masks.copy()

    def seed(self, seed: int | None = None) -> list[int]:
        """Seed the copies' next reset: copy k gets ``seed + k`` (a random base when None).

        Returns:
            The K per-copy seeds.
        """
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._seeds = [seed + k for k in range(self.n_copies)]
        return list(self._seeds)

    def _reset_seeds(self) -> None:
        self._seeds = [None] * self.n_copies

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """Options of the copies' next reset: one dict for all, or a list of K dicts (per copy)."""
        if options is None:
            options = {}
        if isinstance(options, dict):
            self._options = [deepcopy(options) for _ in range(self.n_copies)]
        else:
            if len(options) != self.n_copies:
                raise ValueError(f"expected {self.n_copies} option dicts (one per copy), got {len(options)}")
            self._options = deepcopy(list(options))

    def _reset_options(self) -> None:
        self._options = [{} for _ in range(self.n_copies)]

    def close(self) -> None:
        if self.closed:
            return
        if self.subprocess:
            for remote in self._remotes:
                remote.shut_down(self._waiting)
            self._waiting = False
        else:
            for copy in self._copies:
                copy.close()
        self.closed = True

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One rgb frame per copy (``render_mode="rgb_array"``)."""
        return self._call(range(self.n_copies), "render")

    # ------------------------------------------------------------------ attributes
    def has_attr(self, attr_name: str) -> bool:
        if attr_name in SLOT_METHODS:
            return True
        return super().has_attr(attr_name)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of the copy holding each slot (one entry per slot)."""
        slots = self._slots(indices)
        if attr_name in SLOT_METHODS:
            return [getattr(self, attr_name)] * len(slots)
        copies = self._distinct_copies(slots)
        values = dict(zip(copies, self._call(copies, "get_attr", attr_name), strict=True))
        return [values[slot // self.n_agents] for slot in slots]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the attribute on every copy that holds one of the slots (once per copy)."""
        self._call(self._distinct_copies(self._slots(indices)), "set_attr", attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call a method once per distinct copy of the slots; each slot gets its copy's result.

        ``action_masks`` is answered per slot by :meth:`action_masks`.
        """
        slots = self._slots(indices)
        if method_name in SLOT_METHODS:
            per_slot = getattr(self, method_name)(*method_args, **method_kwargs)
            return [per_slot[slot] for slot in slots]
        copies = self._distinct_copies(slots)
        results = self._call(copies, "env_method", method_name, method_args, method_kwargs)
        values = dict(zip(copies, results, strict=True))
        return [values[slot // self.n_agents] for slot in slots]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """Per slot: whether its copy's env is, or wraps (through ``.env``), a ``wrapper_class``."""
        slots = self._slots(indices)
        copies = self._distinct_copies(slots)
        values = dict(zip(copies, self._call(copies, "is_wrapped", wrapper_class), strict=True))
        return [values[slot // self.n_agents] for slot in slots]
